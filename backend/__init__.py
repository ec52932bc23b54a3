"""imucap server side: I/O, wire protocol, ingest, storage, the web app and the CLI."""

__version__ = "0.1.0"
