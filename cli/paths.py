"""The commands' file arguments, checked before any work: one line each.

A command that fits, sweeps or records for seconds and only then finds that it
cannot write its output has wasted the work and ended in a traceback; one that
reads a folder, a FIFO or ``/dev/zero`` as a file reads forever or fails deep
inside a parser.  Each file option takes one of these as its ``callback``, so
typer checks it as it parses the command line: an input must be a regular,
readable file of bounded size; an output file must have a folder to go in that
can be written, and must not be a folder or a special file itself; an output
folder must be one, or be creatable.  Nothing is left behind: whether a folder
takes files is found by making one there and removing it.
"""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path

import typer

from .console import fail

#: what any file a command reads may weigh (configs, calibrations, CSVs)
MAX_INPUT_BYTES = 256 << 20


def _option(param: typer.CallbackParam) -> str:
    """The option as the user wrote it (``--points``), or the argument's name."""
    if param.param_type_name == "option" and param.opts:
        return max(param.opts, key=len)
    return (param.name or "FILE").upper()


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def input_problem(path: Path, max_bytes: int = MAX_INPUT_BYTES) -> str | None:
    """Why ``path`` cannot be read as a file, or None."""
    try:
        st = path.stat()
    except FileNotFoundError:
        return "no such file"
    except OSError as exc:
        return f"cannot read: {exc.strerror or exc}"
    if not stat.S_ISREG(st.st_mode):
        return f"is {_kind(st.st_mode)}, expected a file"
    if st.st_size > max_bytes:
        return f"is {st.st_size} bytes, expected at most {max_bytes}"
    if not os.access(path, os.R_OK):
        return "cannot read: permission denied"
    return None


def _unwritable(folder: Path) -> str | None:
    """Why no file can be made in ``folder``, found by making one (and removing
    it at once): permission bits say nothing for root, nor for a read-only or
    virtual file system such as /proc."""
    try:
        fd, name = tempfile.mkstemp(prefix=".rigsync-probe-", dir=folder)
    except OSError as exc:
        return f"cannot write: {folder}: {exc.strerror or exc}"
    os.close(fd)
    os.unlink(name)
    return None


def _nearest_existing(path: Path) -> Path:
    parent = path
    while not parent.exists() and parent.parent != parent:
        parent = parent.parent
    return parent


def output_problem(path: Path) -> str | None:
    """Why a file cannot be written at ``path``, or None."""
    if path.is_dir():
        return "is a folder, expected a file name"
    if path.exists() and not path.is_file():
        return f"is {_kind(path.stat().st_mode)}, expected a file"
    parent = path.parent
    if not parent.exists():
        return f"cannot write: folder {parent} does not exist"
    if not parent.is_dir():
        return f"cannot write: {parent} is not a folder"
    return _unwritable(parent)


def folder_problem(path: Path) -> str | None:
    """Why ``path`` cannot be (or become) a folder of outputs, or None."""
    if path.exists() and not path.is_dir():
        return "is a file, expected a folder (created if missing)"
    parent = _nearest_existing(path)
    if parent != path and not parent.is_dir():
        return f"{parent} is a file, expected a folder"
    return _unwritable(parent)


def input_file(param: typer.CallbackParam, value: Path | None) -> Path | None:
    """typer callback: a file to read."""
    if value is not None and (problem := input_problem(value)) is not None:
        raise fail(f"{_option(param)} {value}: {problem}")
    return value


def output_file(param: typer.CallbackParam, value: Path | None) -> Path | None:
    """typer callback: a file to write."""
    if value is not None and (problem := output_problem(value)) is not None:
        raise fail(f"{_option(param)} {value}: {problem}")
    return value


def output_folder(param: typer.CallbackParam, value: Path | None) -> Path | None:
    """typer callback: a folder to write into (created later, by the command)."""
    if value is not None and (problem := folder_problem(value)) is not None:
        raise fail(f"{_option(param)} {value}: {problem}")
    return value
