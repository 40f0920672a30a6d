"""What the ``rigsync`` commands print: plain lines that are never wrapped and never
read as markup.

Users grep command errors and scripts parse them and the ``--json`` output, so an
error is one line whatever the terminal width or the length of the path in it, and
user text (a file name such as ``[bold]x.png``) is printed as it is. Rich stays for
what is meant for eyes only: tables and progress bars.
"""

from __future__ import annotations

import json
import sys
from typing import Any

import typer
from rich.console import Console

#: a table piped to a file or another program is as wide as its columns need,
#: not cut at the 80 columns rich assumes without a terminal
PIPED_WIDTH = 1000


def table_console() -> Console:
    """The console tables go to on stdout: the terminal's width on a terminal,
    the table's own width when piped."""
    return Console() if sys.stdout.isatty() else Console(width=PIPED_WIDTH)


def fail(message: str) -> typer.Exit:
    """Say what is wrong on stderr; ``raise fail(...)`` exits with status 2."""
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(2)


def fail_lines(lines: list[str]) -> typer.Exit:
    """Several problems, one per line as they are (``FILE:LINE: path: message``);
    ``raise fail_lines(...)`` exits with status 2."""
    for text in lines:
        typer.echo(text, err=True)
    return typer.Exit(2)


def warn(message: str) -> None:
    typer.echo(f"warning: {message}", err=True)


def line(message: str, err: bool = False) -> None:
    """One plain line, on stdout or stderr."""
    typer.echo(message, err=err)


def print_json(doc: Any) -> None:
    """One JSON object on one line of stdout."""
    typer.echo(json.dumps(doc, default=str))
