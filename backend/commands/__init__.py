"""One module per ``imucap`` subcommand; each has ``add_parser(subparsers)``.

A command's ``run(args)`` returns the exit status and raises :class:`errors.CliError` for bad
input; :mod:`options` declares the options several commands share. Heavy imports happen
inside ``run`` so that ``imucap --help`` stays fast.
"""
