"""A rig's config as a document: changes merged in, checked exactly as the
config file is, and written back to that file on request.

The service changes a running rig through the same models that load a config
file, so a value the file would refuse is refused over HTTP with the same
words (``cameras.exposure_ms: must be greater than 0, got -1``). With
``?persist=true`` the change is also written to the file the service was
started with: the file's own document is changed (only the keys that
changed, so defaults stay implicit), checked again as a whole file, and
written atomically (temporary file, fsync, rename) after its previous
content was kept as ``FILE.bak``. The file is edited as a round trip
(ruamel.yaml): its comments, key order, block or flow style, quoting and
indentation stay as they were; only the changed values differ.
"""

from __future__ import annotations

import copy
import io
import logging
import stat
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel
from rigsync.calibration.formats import atomic_write_text
from rigsync.drivers import yaml12
from rigsync.drivers.config import TriggerConfig
from ruamel.yaml import YAML
from ruamel.yaml.error import YAMLError as RoundTripError
from ruamel.yaml.util import load_yaml_guess_indent

from .config import ConfigError, ConfigIssue, SinkConfig, _RigBase, load_config, resolve_paths
from .config import validate_document as _validate_document

log = logging.getLogger(__name__)

_write_lock = threading.Lock()  # one writer of the config file at a time


@dataclass(frozen=True)
class Problem:
    """One reason a change was refused: ``field`` is the dotted path inside
    the rig (``cameras.exposure_ms``), ``message`` what was expected and got."""

    field: str
    message: str


class PersistError(Exception):
    """The change cannot be written to the config file (there is none, it no
    longer validates, it cannot be written): ``problems`` say why."""

    def __init__(self, problems: list[Problem]) -> None:
        self.problems = problems
        super().__init__("; ".join(f"{p.field}: {p.message}" for p in problems))


def rig_document(rig: _RigBase) -> dict[str, Any]:
    """The rig's config as the JSON document it was given as (only the keys
    that were set; defaults stay implicit, as they would in the file)."""
    return rig.model_dump(mode="json", exclude_unset=True)


def block_base(rig: _RigBase, block: str) -> dict[str, Any]:
    """The keys a ``block`` the rig's document leaves out must be given once
    it is written, to keep what the rig has: those where an empty mapping
    would give something else. A sim rig's implicit trigger is ``{port:
    sim://}``, but ``trigger: {rate_hz: 15}`` alone would get the trigger
    block's own default port (``auto``) and look for a board on its next
    start; a partial ``matcher:`` is filled from the kind's preset, as the
    implicit one is, so it needs nothing."""
    current = getattr(rig, block, None)
    doc = rig_document(rig)
    if current is None or block in doc:
        return {}
    probe, _ = validate_rig({**doc, block: {}}, None)
    have = current.model_dump(mode="json")
    if probe is None or getattr(probe, block, None) is None:
        return have  # an empty block is not even valid: write it whole
    empty = getattr(probe, block).model_dump(mode="json")
    return {k: v for k, v in have.items() if empty.get(k) != v}


def merged(
    doc: dict[str, Any], block: str, values: dict[str, Any], base: dict[str, Any]
) -> dict[str, Any]:
    """A copy of ``doc`` with ``values`` merged into its ``block`` mapping
    (``base`` where the document had none: see :func:`block_base`)."""
    out = copy.deepcopy(doc)
    current = out.get(block)
    out[block] = {**(current if isinstance(current, dict) else base), **values}
    return out


def _strip_rig(issue: ConfigIssue) -> Problem:
    path = issue.path
    for prefix in ("rigs[0].", "rigs[0]"):
        if path.startswith(prefix):
            path = path[len(prefix) :]
            break
    return Problem(path or "body", issue.message)


def validate_rig(
    doc: Any, base_dir: Path | None = None, confine_to: Path | None = None
) -> tuple[_RigBase | None, list[Problem]]:
    """Check one rig's document as the config file's loader checks a rig
    (strict types, the kind's model, cross-field checks, files that exist
    relative to ``base_dir``; without it no file is read); returns the rig
    with its paths made absolute, or the problems with paths inside the rig
    (``matcher.block_size``). ``confine_to``: a file a validator reads (a
    replay's recordings, a glob's matches) must lie inside that folder."""
    config, issues = _validate_document({"rigs": [doc]}, None, base_dir, confine_to)
    if issues or config is None:
        return None, [_strip_rig(i) for i in issues]
    if base_dir is not None:
        resolve_paths(config, base_dir)
    return config.rigs[0], []


# -- files named over HTTP ---------------------------------------------------------------

DEVICE_ROOT = Path("/dev")  # camera nodes, serial ports and ptys: devices, not files


@dataclass(frozen=True)
class NamedFile:
    """A file or device a rig's config names: where it is in the rig
    (``loc``), the model and attribute holding it, and what was given."""

    loc: tuple[str | int, ...]
    owner: Any  # the model holding it, or the list (a replay's files)
    attr: str | int
    value: str
    device: bool  # a device node (or a file to replay), not only a file


def named_files(model: BaseModel, loc: tuple[str | int, ...] = ()) -> Iterator[NamedFile]:
    """Every file path in a validated rig: each field typed as a path
    (``calibration``, ``range_curve``, ``cameras.param_file``,
    ``cameras.factory_calibration_dir``, ...), each camera ``device`` (a
    ``/dev`` node, or a video file to replay), the trigger's ``port`` and each
    sink option that names a file (:func:`sink_file_option`: an mcap sink's
    ``path``, a plugin's ``log_file``)."""
    if isinstance(model, SinkConfig):
        for key, value in (model.model_extra or {}).items():
            if isinstance(value, str) and sink_file_option(key):
                yield NamedFile((*loc, key), model, key, value, device=False)
    for name in type(model).model_fields:
        value = getattr(model, name)
        here = (*loc, name)
        if isinstance(value, BaseModel):
            yield from named_files(value, here)
        elif isinstance(value, list | tuple):
            for i, item in enumerate(value):
                if isinstance(item, BaseModel):
                    yield from named_files(item, (*here, i))
        elif isinstance(value, Path):
            yield NamedFile(here, model, name, str(value), device=False)
        elif name == "file" and isinstance(value, str):  # a replay's recording (or a glob)
            yield NamedFile(here, model, name, value, device=False)
        elif name == "file" and isinstance(value, list):
            for i, item in enumerate(value):
                if isinstance(item, str):
                    yield NamedFile((*here, i), value, i, item, device=False)
        elif isinstance(value, str) and (
            (name == "device") or (name == "port" and isinstance(model, TriggerConfig))
        ):
            yield NamedFile(here, model, name, value, device=True)


def sink_file_option(key: str) -> bool:
    """Whether a sink option is taken to name a file or folder: ``path``,
    ``file``, ``dir``, ``folder``, or a name ending in ``_path``, ``_file``,
    ``_dir`` or ``_folder``. Sinks check their own options; this is what the
    service holds inside its data folder for a rig given over HTTP."""
    words = ("path", "file", "dir", "folder")
    return key in words or key.endswith(tuple(f"_{w}" for w in words))


def _dotted(loc: tuple[str | int, ...]) -> str:
    text = ""
    for part in loc:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text


def _device_path(named: NamedFile) -> str | None:
    """The path a device field names, or None where it names no path (``auto``,
    a camera index, a ``sim://`` or network URL)."""
    value = named.value
    if named.attr == "port":
        scheme, sep, rest = value.partition("://")
        if sep:
            return rest if scheme in ("serial", "file") else None
        return None if value == "auto" else value
    return None if value == "auto" or value.isdigit() else value


def confine_files(
    rig: BaseModel, root: Path
) -> tuple[list[Problem], list[tuple[tuple[str | int, ...], str]]]:
    """Hold the files a rig names inside ``root``: a relative path is taken
    inside it, an absolute one must lie in it, and neither may leave it by
    ``..`` or a symlink (paths are compared once resolved). Device fields may
    also name nodes under ``/dev``. The rig's paths become the resolved ones;
    returns the problems, and each changed field's location with its new value.

    For rigs given over HTTP: the config file is the operator's and may name
    files anywhere, but a body may come from anyone holding the token, who
    must not point the service at the host's files (``calibration:
    /etc/shadow`` would be read, and its parse error sent back)."""
    real_root = root.resolve()
    problems: list[Problem] = []
    changed: list[tuple[tuple[str | int, ...], str]] = []
    for named in list(named_files(rig)):
        text = _device_path(named) if named.device else named.value
        if text is None:
            continue
        field = _dotted(named.loc)
        if "\x00" in text:  # no file has one; Path.resolve() would raise
            problems.append(Problem(field, f"must be a path without NUL bytes, got {text!r}"))
            continue
        given = Path(text)
        if named.device and given.is_absolute():
            node = given.resolve()
            if _is_device_node(node):  # a camera node, a serial port or a pty
                if node != given and not _in_dev(given):
                    # a link from elsewhere (/tmp) could be turned after the check: keep
                    # what was checked; udev's links (/dev/serial/by-id/...) stay as given
                    _set(named, str(node), changed)
                continue
        resolved = _inside(given, real_root)
        if resolved is None:
            where = "a device under /dev or " if named.device else ""
            problems.append(Problem(field, _outside(where, named.value)))
            continue
        _set(named, str(resolved), changed)
    return problems, changed


def confine_path(text: str, root: Path, field: str) -> tuple[Path | None, Problem | None]:
    """One file named over HTTP, held inside ``root`` as :func:`confine_files`
    holds a rig's: the resolved path, or the problem."""
    if "\x00" in text or not text:
        return None, Problem(field, f"must be a path without NUL bytes, got {text!r}")
    real_root = root.resolve()
    resolved = _inside(Path(text), real_root)
    if resolved is None or resolved == real_root:
        return None, Problem(field, _outside("", text))
    return resolved, None


def _inside(given: Path, real_root: Path) -> Path | None:
    """``given`` resolved (relative to ``real_root``), if it lies inside it."""
    resolved = (given if given.is_absolute() else real_root / given).resolve()
    return resolved if resolved.is_relative_to(real_root) else None


def _outside(where: str, value: str) -> str:
    return (
        f"must name {where}a file inside the service's data folder (service.data_dir, "
        "else the config file's folder; a relative path, without '..' or a symlink "
        f"leading out of it), got {value!r}"
    )


#: folders under /dev where anyone may create ordinary files and links
_WRITABLE_DEV = (DEVICE_ROOT / "shm", DEVICE_ROOT / "mqueue")


def _in_dev(path: Path) -> bool:
    """Under /dev and outside its world-writable folders: only root and udev
    make or change what is there."""
    if not path.is_relative_to(DEVICE_ROOT):
        return False
    return not any(path.is_relative_to(w) for w in _WRITABLE_DEV)


def _is_device_node(path: Path) -> bool:
    """A character device under /dev (a camera, a serial port, a pty), or
    a name there that nothing has yet (a camera not plugged in): not a block
    device (a disk) and nothing in /dev's world-writable folders."""
    if not _in_dev(path):
        return False
    try:
        return stat.S_ISCHR(path.stat().st_mode)
    except FileNotFoundError:
        return True  # only udev can make it; until then the rig waits for it
    except OSError:
        return False


def _set(named: NamedFile, resolved: str, changed: list[tuple[tuple[str | int, ...], str]]) -> None:
    """Give the field its resolved path (a ``serial://`` port keeps its scheme)."""
    attr = named.attr
    held = named.owner[attr] if isinstance(attr, int) else getattr(named.owner, attr)
    new: Any = Path(resolved) if isinstance(held, Path) else resolved
    if named.device and named.attr == "port" and "://" in named.value:
        new = f"{named.value.partition('://')[0]}://{resolved}"
    extra = getattr(named.owner, "__pydantic_extra__", None)
    if isinstance(named.owner, list) and isinstance(named.attr, int):  # one of a list of files
        named.owner[named.attr] = new
    elif extra is not None and named.attr in extra:  # a sink's option
        extra[named.attr] = new
    else:
        object.__setattr__(named.owner, str(named.attr), new)
    changed.append((named.loc, str(new)))


def validate_posted_rig(
    doc: Any, root: Path, file_dir: Path | None = None
) -> tuple[_RigBase | None, list[Problem], Any]:
    """Check a rig given over HTTP as :func:`validate_rig` does, with its files
    held inside ``root`` (:func:`confine_files`). Returns the rig (its paths
    resolved), the problems, and the document to write to the config file
    (in ``file_dir``): the body with each path as the rig uses it, relative
    to the file's folder where it lies inside it.

    The files' existence is checked only once they are known to be inside
    ``root``, so the answer never tells whether a file outside exists."""
    rig, problems = validate_rig(doc, None)
    if rig is None:
        return None, problems, doc
    problems, changed = confine_files(rig, root)
    if problems:
        return None, problems, doc
    rig, problems = validate_rig(_with_paths(doc, changed), root, confine_to=root)
    return rig, problems, _with_paths(doc, changed, relative_to=file_dir)


def _with_paths(
    doc: Any, changed: list[tuple[tuple[str | int, ...], str]], relative_to: Path | None = None
) -> Any:
    """A copy of ``doc`` with the changed paths, relative to ``relative_to``
    where they lie inside it."""
    out = copy.deepcopy(doc)
    folder = relative_to.resolve() if relative_to is not None else None
    for loc, value in changed:
        target: Any = out
        for part in loc[:-1]:
            if isinstance(target, list) and isinstance(part, int) and part < len(target):
                target = target[part]  # an item of a list (a sink)
            else:
                target = target.get(part) if isinstance(target, dict) else None
            if target is None:
                break
        if not isinstance(target, dict) or loc[-1] not in target:
            continue  # a default of the model, not given in the document
        scheme, sep, rest = value.rpartition("://")
        path = Path(rest)
        if folder is not None and path.is_relative_to(folder):
            rest = str(path.relative_to(folder))
        target[loc[-1]] = f"{scheme}{sep}{rest}"
    return out


# -- writing the file back ---------------------------------------------------------------


def no_file_problem() -> PersistError:
    return PersistError(
        [
            Problem(
                "persist",
                "the service was started without a config file (rigsync serve --config FILE), "
                "so there is no file to write; expected persist=false",
            )
        ]
    )


def _rig_entry(data: dict[str, Any], name: str, path: Path) -> dict[str, Any]:
    for entry in data.get("rigs") or []:
        if isinstance(entry, dict) and entry.get("name") == name:
            return entry
    raise PersistError([Problem("persist", f"{path} holds no rig named {name!r}")])


def update_file(path: Path | None, change: Callable[[dict[str, Any]], None]) -> Path:
    """Apply ``change`` to the config file's document and write it back:
    the result must load as a config file, the previous content goes to
    ``FILE.bak``, and both writes are atomic. Returns the backup's path."""
    if path is None:
        raise no_file_problem()
    with _write_lock:
        try:
            before = path.read_text(encoding="utf-8")
            data, indent, dash_offset = load_yaml_guess_indent(before, yaml=_round_trip())
            mapping_indent = _mapping_indent(before) or indent
        except (OSError, RoundTripError, UnicodeDecodeError) as exc:
            raise PersistError(
                [Problem("persist", f"{path}: cannot read it back: {exc}")]
            ) from None
        if not isinstance(data, dict):
            raise PersistError([Problem("persist", f"{path}: expected a mapping with 'rigs'")])
        change(data)
        text = _round_trip_text(
            data, mapping_indent, indent, dash_offset, keep_newline=before.endswith("\n")
        )
        try:  # checked as the next start reads it
            issues = _validate_document(yaml12.safe_load(text), None, path.parent)[1]
        except yaml.YAMLError as exc:
            issues = [ConfigIssue("persist", None, f"the rewritten file does not read: {exc}")]
        if issues:
            raise PersistError([Problem(i.path or "persist", i.message) for i in issues])
        backup = path.with_name(path.name + ".bak")
        try:
            atomic_write_text(backup, before)
            atomic_write_text(path, text)
        except OSError as exc:
            raise PersistError(
                [Problem("persist", f"{path}: cannot write: {exc.strerror or exc}")]
            ) from None
    try:  # what was written must be what the next start reads
        load_config(path)
    except ConfigError as exc:  # not expected: the document was checked above
        log.error("config %s no longer loads after a persisted change: %s", path, exc)
        raise PersistError([Problem("persist", str(exc))]) from None
    log.info("config %s: written back (previous content in %s)", path, backup)
    return backup


def _round_trip() -> YAML:
    """ruamel.yaml's round trip, which keeps comments, key order, flow or block
    style and (told at load) quoting as they were."""
    rt = YAML()
    rt.preserve_quotes = True
    rt.width = 4096  # long lines are not wrapped anew
    return rt


def _mapping_indent(text: str) -> int | None:
    """How far the file indents a mapping inside a mapping (``scan:`` then
    ``range_max:``), which may differ from its sequences' indent (what
    ruamel.yaml guesses); None where it nests none."""
    previous: tuple[int, bool] | None = None  # (key column, key-only line)
    for raw in text.splitlines():
        content = raw.split(" #", 1)[0].rstrip()
        if not content.strip() or content.lstrip().startswith("#"):
            continue
        stripped = content.lstrip()
        column = len(content) - len(stripped)
        dash = stripped.startswith("- ")
        if previous is not None and previous[1] and not dash and column > previous[0]:
            return column - previous[0]
        key_column = column + (len(stripped) - len(stripped[1:].lstrip()) if dash else 0)
        previous = (key_column, content.endswith(":"))
    return None


def _round_trip_text(
    data: Any,
    mapping_indent: int | None,
    sequence_indent: int | None,
    dash_offset: int | None,
    keep_newline: bool,
) -> str:
    """The document as ruamel.yaml writes it back, indented as the file was."""
    rt = _round_trip()
    rt.indent(mapping=mapping_indent or 2, sequence=sequence_indent or 2, offset=dash_offset or 0)
    out = io.StringIO()
    rt.dump(data, out)
    text = out.getvalue()
    return text if keep_newline else text.rstrip("\n")


def persist_block(
    path: Path | None, rig: str, block: str, values: dict[str, Any], base: dict[str, Any]
) -> Path:
    """Write ``values`` into rig ``rig``'s ``block`` mapping of the file
    (``base`` first where the file has no such mapping: see :func:`block_base`)."""

    def change(data: dict[str, Any]) -> None:
        entry = _rig_entry(data, rig, path)  # type: ignore[arg-type]
        current = entry.get(block)
        if isinstance(current, dict):
            current.update(values)  # in place: the block keeps its comments and style
        else:
            entry[block] = {**base, **values}

    return update_file(path, change)


def persist_key(path: Path | None, rig: str, key: str, value: Any) -> Path:
    """Set one top-level key of rig ``rig`` in the file."""

    def change(data: dict[str, Any]) -> None:
        _rig_entry(data, rig, path)[key] = value  # type: ignore[arg-type]

    return update_file(path, change)


def persist_added(path: Path | None, doc: dict[str, Any]) -> Path:
    """Append a rig's document (as it was given) to the file's rigs."""

    def change(data: dict[str, Any]) -> None:
        rigs = data.get("rigs")
        data["rigs"] = [*(rigs if isinstance(rigs, list) else []), copy.deepcopy(doc)]

    return update_file(path, change)


def persist_removed(path: Path | None, rig: str) -> Path:
    """Remove rig ``rig`` from the file (a file keeps at least one rig)."""

    def change(data: dict[str, Any]) -> None:
        entry = _rig_entry(data, rig, path)  # type: ignore[arg-type]
        data["rigs"] = [r for r in data["rigs"] if r is not entry]

    return update_file(path, change)


def check_persistable(path: Path | None) -> None:
    """Refuse ``?persist=true`` before anything changes when there is no file."""
    if path is None:
        raise no_file_problem()
