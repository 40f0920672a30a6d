"""The ``rigsync`` command and its subcommands (typer): ``rigsync.cli.main:app``."""
