"""``rigsync udev install``: the udev rules that let a normal user reach the rig's
devices, installed and made live.

The rules (``udev/99-rigsync.rules``) are written with ``GROUP="plugdev"``; the
installer puts the chosen group in their place, checks the result with
:func:`parse_rules` (a parser for the part of the udev rule language the file
uses, which refuses anything else, so a typo is caught here rather than by
udevd logging it and ignoring the rule), writes the file atomically (a
half-written rules file would be read by udevd on the next event) and asks udev
to reload its rules and replay the add events of the devices already plugged in.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import typer
from rigsync.calibration.formats import atomic_write_bytes

from .console import fail, line

RULES_NAME = "99-rigsync.rules"
DEFAULT_GROUP = "plugdev"
DEFAULT_RULES_DIR = Path("/etc/udev/rules.d")
COMMANDS = (["udevadm", "control", "--reload-rules"], ["udevadm", "trigger"])

# -- the rule language, the part the rules file uses -----------------------------------

MATCH = ("==", "!=")
#: key -> (operators it takes, whether it takes {attribute})
KEYS: dict[str, tuple[tuple[str, ...], bool]] = {
    "ACTION": (MATCH, False),
    "SUBSYSTEM": (MATCH, False),
    "SUBSYSTEMS": (MATCH, False),
    "KERNEL": (MATCH, False),
    "KERNELS": (MATCH, False),
    "DRIVERS": (MATCH, False),
    "ATTR": (MATCH, True),
    "ATTRS": (MATCH, True),
    "ENV": ((*MATCH, "=", "+="), True),
    "MODE": (("=", ":="), False),
    "GROUP": (("=", ":="), False),
    "OWNER": (("=", ":="), False),
    "SYMLINK": (("=", "+=", "-=", ":="), False),
    "TAG": (("=", "+=", "-="), False),
    "GOTO": (("=",), False),
    "LABEL": (("=",), False),
}

_TOKEN = re.compile(
    r'\s*(?P<key>[A-Za-z_]+)(?:\{(?P<attr>[^{}"]+)\})?\s*'
    r'(?P<op>==|!=|\+=|-=|:=|=)\s*"(?P<value>[^"]*)"\s*(?P<sep>,)?'
)


class UdevSyntaxError(ValueError):
    """A rules file line that is not in the language :func:`parse_rules` knows."""


@dataclass(frozen=True)
class Token:
    key: str
    attr: str | None
    op: str
    value: str

    @property
    def is_match(self) -> bool:
        return self.op in MATCH


@dataclass(frozen=True)
class Rule:
    line: int  # the line the rule starts on
    tokens: tuple[Token, ...]

    def get(self, key: str, attr: str | None = None) -> list[Token]:
        return [t for t in self.tokens if t.key == key and (attr is None or t.attr == attr)]


def parse_rules(text: str, source: str = RULES_NAME) -> list[Rule]:
    """The rules of a udev rules file: comments and blank lines skipped, lines
    ending in a backslash joined, each rule ``KEY[{attr}]OP"value"`` pairs
    separated by commas. Unknown keys, operators a key does not take, a missing
    or unexpected ``{attr}``, a bad MODE and a GOTO without its LABEL raise
    :class:`UdevSyntaxError` naming ``source:line``."""
    rules: list[Rule] = []
    pending, start = "", 0
    for no, raw in enumerate(text.splitlines(), 1):
        if not pending and raw.strip().startswith("#"):
            continue
        if raw.endswith("\\"):
            pending, start = pending + raw[:-1] + " ", start or no
            continue
        body, first = pending + raw, start or no
        pending, start = "", 0
        if body.strip():
            rules.append(_parse_rule(body, first, source))
    if pending:
        raise UdevSyntaxError(f"{source}:{start}: the last line ends in a backslash")
    labels = {t.value for r in rules for t in r.get("LABEL")}
    for r in rules:
        for t in r.get("GOTO"):
            if t.value not in labels:
                raise UdevSyntaxError(f"{source}:{r.line}: GOTO={t.value!r} has no LABEL")
    return rules


def _parse_rule(body: str, no: int, source: str) -> Rule:
    tokens, pos, text = [], 0, body.rstrip()
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None:
            raise UdevSyntaxError(
                f'{source}:{no}: expected KEY=="value" (or =, !=, +=, -=, :=) at '
                f"{text[pos:].strip()[:40]!r}"
            )
        key, attr, op, value = m["key"], m["attr"], m["op"], m["value"]
        if key not in KEYS:
            raise UdevSyntaxError(f"{source}:{no}: unknown key {key!r}; known: {', '.join(KEYS)}")
        ops, takes_attr = KEYS[key]
        if op not in ops:
            raise UdevSyntaxError(
                f"{source}:{no}: {key} does not take {op!r}; it takes {' '.join(ops)}"
            )
        if takes_attr != (attr is not None):
            want = "needs" if takes_attr else "takes no"
            raise UdevSyntaxError(f"{source}:{no}: {key} {want} {{attribute}}")
        if key == "MODE" and not re.fullmatch(r"0?[0-7]{3}", value):
            raise UdevSyntaxError(f"{source}:{no}: MODE={value!r} is not an octal mode like 0660")
        tokens.append(Token(key, attr, op, value))
        pos = m.end()
        if m["sep"] is None and pos < len(text):
            raise UdevSyntaxError(f"{source}:{no}: expected a comma at {text[pos:][:40]!r}")
    if text.endswith(","):
        raise UdevSyntaxError(f"{source}:{no}: the rule ends in a comma")
    return Rule(no, tuple(tokens))


# -- the rules for one group -------------------------------------------------------------


def rules_source() -> Path:
    """The rules file as shipped: package data when installed as ``rigsync.udev``,
    else the ``udev/`` folder of a source checkout."""
    try:
        from importlib.resources import files

        packaged = files("rigsync.udev") / RULES_NAME
        if packaged.is_file():
            return Path(str(packaged))
    except (ModuleNotFoundError, TypeError):
        pass
    return Path(__file__).resolve().parents[1] / "udev" / RULES_NAME


_GROUP_NAME = re.compile(r"[a-z_][a-z0-9_-]{0,31}")


def rules_for_group(group: str, text: str | None = None) -> str:
    """The rules with every ``GROUP="plugdev"`` set to ``group``, checked."""
    if not _GROUP_NAME.fullmatch(group):
        raise ValueError(
            f"--group {group!r} is not a group name (lower-case letters, digits, _ and -, "
            "starting with a letter or _, at most 32)"
        )
    if text is None:
        path = rules_source()
        text = path.read_text(encoding="utf-8")
    out = text.replace(f'GROUP="{DEFAULT_GROUP}"', f'GROUP="{group}"')
    if group != DEFAULT_GROUP:
        out = f"# installed by `rigsync udev install --group {group}`: the group is {group}\n" + out
    groups = {t.value for r in parse_rules(out) for t in r.get("GROUP")}
    if groups != {group}:
        raise ValueError(f"the rules grant {sorted(groups)} after substitution, expected {group}")
    return out


def write_atomically(path: Path, text: str, mode: int = 0o644) -> None:
    """udevd sees the old rules or the new ones, never half a file; the rules
    are world-readable (0644) whatever the installing user's umask."""
    atomic_write_bytes(path, text.encode("utf-8"), mode=mode)


def _group_exists(group: str) -> bool:
    import grp

    try:
        grp.getgrnam(group)
    except KeyError:
        return False
    return True


# -- the command ------------------------------------------------------------------------

udev_app = typer.Typer(
    help="The udev rules that give a group access to the rig's devices.",
    no_args_is_help=True,
    add_completion=False,
    rich_markup_mode=None,
)


@udev_app.command()
def install(
    group: Annotated[
        str, typer.Option("--group", help="Group that may open the devices.")
    ] = DEFAULT_GROUP,
    rules_dir: Annotated[
        Path, typer.Option("--rules-dir", help="Where udev reads rules from.")
    ] = DEFAULT_RULES_DIR,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="Print the file and the commands; change nothing.")
    ] = False,
) -> None:
    """Install the rules (uEye cameras, ZEDs, capture cards, trigger boards) for a
    group and reload udev, so members of the group open the devices without root."""
    try:
        text = rules_for_group(group)
    except (OSError, ValueError) as exc:
        raise fail(str(exc)) from None
    target = rules_dir / RULES_NAME
    if dry_run:  # the file alone on stdout (it can be redirected), the rest on stderr
        line(f"would write {target} (mode 0644, {len(text.encode())} bytes):", err=True)
        typer.echo(text, nl=False)
        for cmd in COMMANDS:
            line(f"would run: {' '.join(cmd)}", err=True)
        if not _group_exists(group):
            line(f"note: group {group!r} does not exist on this host (groupadd {group})", err=True)
        return
    if os.geteuid() != 0:
        raise fail(
            f"udev install needs root (it writes {target} and reloads udev): "
            "run it with sudo, or with --dry-run to see what it would do"
        )
    if not _group_exists(group):
        raise fail(f"--group {group!r}: no such group on this host; create it (groupadd {group})")
    if not rules_dir.is_dir():
        raise fail(f"--rules-dir {rules_dir}: not a folder (is udev installed?)")
    udevadm = shutil.which("udevadm")
    if udevadm is None:
        raise fail("udevadm not found on PATH: is this a udev (systemd) system?")
    try:
        write_atomically(target, text)
    except OSError as exc:
        raise fail(f"could not write {target}: {exc}") from None
    line(f"wrote {target}")
    for cmd in COMMANDS:
        done = subprocess.run(
            [udevadm, *cmd[1:]], capture_output=True, text=True, timeout=120, check=False
        )
        if done.returncode != 0:
            why = (done.stderr or done.stdout).strip().splitlines()
            raise fail(
                f"{target} written, but `{' '.join(cmd)}` failed (exit {done.returncode})"
                + (f": {why[-1]}" if why else "")
            )
        line(f"ran: {' '.join(cmd)}")
    line(f"members of {group} can open the devices now (add a user: usermod -aG {group} USER)")


def register(app: typer.Typer) -> None:
    app.add_typer(udev_app, name="udev")
