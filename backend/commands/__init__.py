"""One module per ``imucap`` subcommand; each has ``add_parser(subparsers)``.

A command's ``run(args)`` returns the exit status. Heavy imports happen inside ``run``
so that ``imucap --help`` stays fast.
"""
