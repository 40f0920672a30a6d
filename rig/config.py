"""Rig configuration files: YAML holding a list of rigs, validated by pydantic.

Every value is checked and unknown keys are refused. Types are strict: a
number is a YAML number (``"5"`` and ``true`` are not), a whole-number field
takes a YAML integer (``5``, not ``5.0``; a float field takes either), a
true/false field takes ``true`` or ``false``, and no number may be ``.inf`` or
``.nan`` (``null`` says "none" or "no limit" where a field allows it). YAML's own
traps are refused too: a key given twice in one mapping (with both lines), an
alias inside the node it names, a file that is not text. Problems come back as
:class:`ConfigIssue` records with the dotted path, the line in the file and a
message that names what was expected and what was found, e.g.
``rigs.yaml:7: rigs[0].matcher.block_size: must be odd, got 4``.

Defaults depend on the rig kind (the DESIGN table): a ``matcher:`` block
given in part is completed from its kind's defaults, not from another kind's.
"""

from __future__ import annotations

import json
import math
import re
import stat
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, Union, cast

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    create_model,
    field_validator,
)
from rigsync.depth.obstacles import ObstacleParams
from rigsync.depth.params import (
    MatcherParams,
    ScanParams,
    error_message,
    matcher_preset,
    uav_roi,
)
from rigsync.drivers import yaml12
from rigsync.drivers.config import RigFields, TriggerConfig
from rigsync.drivers.families import config_models

Roi = tuple[int, int, int, int]


class ObstaclesConfig(ObstacleParams):
    """Obstacle detection from the point cloud (the underwater rig's): off by
    default, since clustering costs a few hundred milliseconds a frame; when on
    it runs beside the pipeline on the newest result, never holding it up."""

    enabled: bool = False
    udp: str | None = None  # "host:port": one JSON datagram per processed result

    @field_validator("udp")
    @classmethod
    def _udp(cls, v: str | None) -> str | None:
        if v is None:
            return v
        host, sep, port = v.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"must be host:port, got {v!r}")
        return v


class OdometryConfig(BaseModel):
    """Visual odometry of the rig's rectified pairs (``GET /rigs/{rig}/odometry/latest``,
    the WebSocket topic ``odometry``): off by default, since it costs tens of
    milliseconds a pair and the full rectified views. When on it runs in a thread
    of its own on the newest pair, skipping (and counting) the pairs it cannot
    keep up with, never slowing the rig.

    ``estimator``: ``pnp`` (solvePnPRansac and a refinement, the default: least
    drift per millisecond on the benchmark), ``ome6`` (Nelder-Mead on all six
    degrees of freedom) or ``ome3`` (translation only, the rotation from an IMU
    through ``PUT /rigs/{rig}/odometry/rotation``). ``features``: ``orb`` or
    ``sift``. ``frame``: the poses' default frame, ``optical`` (the first left
    camera's: x right, y down, z forward) or ``body`` (REP 103: x forward,
    y left, z up). ``every_n_pairs``: track every n-th published pair only."""

    model_config = ConfigDict(extra="forbid")

    enabled: bool = False
    estimator: Literal["pnp", "ome6", "ome3"] = "pnp"
    features: Literal["orb", "sift"] = "orb"
    frame: Literal["optical", "body"] = "optical"
    every_n_pairs: Annotated[int, Field(ge=1, le=1000)] = 1


class AutorectConfig(BaseModel):
    """Automatic re-rectification of a running rig: when the live row error of
    feature matches (``rectification_error_px``) exceeds ``apply_above_px``,
    a corrected rotation of the right camera is fitted to the newest pair and
    its maps swapped in between two pairs (logged, counted, and the figures
    before and after shown in ``/rigs/{rig}``)."""

    model_config = ConfigDict(extra="forbid")

    apply_above_px: Annotated[float, Field(gt=0.0, le=50.0)] = 0.5
    check_s: Annotated[float, Field(ge=0.5, le=3600.0)] = 10.0  # how often the rows are checked


class SinkConfig(BaseModel):
    """One output of the rig's results (``sinks: [{kind: NAME, ...}]``):
    ``kind`` names a sink factory (entry-point group ``rigsync.sinks``, or a
    built-in one: ``udp``); every other key but ``name`` and ``queue_size``
    goes to the factory as its options, checked by the sink itself."""

    model_config = ConfigDict(extra="allow")

    kind: Annotated[str, Field(min_length=1)]
    #: how ``GET /rigs/{rig}`` calls it (default: the kind, numbered when repeated)
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$", max_length=64)] | None = None
    #: results it may fall behind before it loses the oldest
    queue_size: Annotated[int, Field(ge=1, le=100_000)] = 64

    @field_validator("kind")
    @classmethod
    def _installed(cls, v: str) -> str:
        from .sinks import sink_kinds

        kinds = sink_kinds()
        if v not in kinds:
            raise ValueError(
                f"no sink kind {v!r} is installed (kinds: {', '.join(kinds)}; a package adds one "
                "with an entry point of group rigsync.sinks)"
            )
        return v

    def options(self) -> dict[str, Any]:
        """What the factory gets: every key but ``kind``, ``name`` and ``queue_size``."""
        return dict(self.model_extra or {})


class _RigBase(RigFields):
    """The fields every rig config has; a kind's model is its family's
    :class:`RigFields` subclass over this (which wins where both say)."""

    # every kind overrides ``kind`` and ``cameras``; declaring them here first
    # puts them first in validation order, so the checks below can see cameras
    kind: str
    name: Annotated[str, Field(pattern=r"^[a-z0-9-]+$", max_length=64)]
    cameras: Any = None
    calibration: Path | None = None
    range_curve: Path | None = None  # a fitted disparity -> range curve instead of f·B/d
    trigger: TriggerConfig | None = None
    matcher: MatcherParams = Field(default=None, validate_default=True)
    roi: Roi | None = Field(default=None, validate_default=True)
    scan: ScanParams = Field(default_factory=ScanParams)
    obstacles: ObstaclesConfig = Field(default_factory=ObstaclesConfig)
    autorect: AutorectConfig | None = None  # off: the row error is only measured
    odometry: OdometryConfig = Field(default_factory=OdometryConfig)
    sinks: list[SinkConfig] = Field(default_factory=list)

    @property
    def image_size(self) -> tuple[int, int]:
        """One view as the pipeline gets it: the cameras' own ``image_size``
        where their model says (a panoramic pair's band), else width x height."""
        cams = self.cameras
        size = getattr(cams, "image_size", None)
        return tuple(size) if size is not None else (cams.width, cams.height)

    @field_validator("matcher", mode="before")
    @classmethod
    def _matcher_preset(cls, v: Any, info: ValidationInfo) -> Any:
        """A partial ``matcher:`` block merged over the defaults of the kind's
        preset (its family's ``MATCHER_PRESET``, or the matcher's own)."""
        if v is not None and not isinstance(v, dict):
            return v
        return {**preset_values(getattr(cls, "MATCHER_PRESET", None)), **(v or {})}

    @field_validator("roi", mode="after")
    @classmethod
    def _roi_inside(cls, v: Roi | None, info: ValidationInfo) -> Roi | None:
        cams = info.data.get("cameras")
        if cams is None:
            return v
        if v is None:
            return None  # the whole image (UAV kinds get their default after validation)
        size = getattr(cams, "image_size", None)  # what the pipeline gets (a replay's size)
        w, h = size if size is not None else (cams.width, cams.height)
        x, y, rw, rh = v
        if rw <= 0 or rh <= 0 or x < 0 or y < 0 or x + rw > w or y + rh > h:
            raise ValueError(f"must lie inside the {w}x{h} image as [x, y, w, h], got {list(v)}")
        return v

    @field_validator("matcher", mode="after")
    @classmethod
    def _matcher_fits(cls, v: MatcherParams, info: ValidationInfo) -> MatcherParams:
        """The disparity range must leave part of the image to match: a range as
        wide as the image matches nothing, and a far wider one takes OpenCV
        minutes and gigabytes per pair."""
        cams = info.data.get("cameras")
        if cams is None or v is None:
            return v
        size = getattr(cams, "image_size", None)
        width = size[0] if size is not None else cams.width
        top = v.min_disparity + v.num_disparities
        if top >= width:
            raise ValueError(
                f"num_disparities: min_disparity + num_disparities ({top}) must be below the "
                f"image width ({width} px), got {v.num_disparities}"
            )
        return v

    @field_validator("trigger", mode="after")
    @classmethod
    def _trigger_rate(cls, v: TriggerConfig | None, info: ValidationInfo) -> TriggerConfig | None:
        cams = info.data.get("cameras")
        fps = getattr(cams, "fps", None)
        if v is not None and fps is not None and v.rate_hz > fps:
            raise ValueError(
                f"rate_hz must not exceed the cameras' fps ({fps:g}), got {v.rate_hz:g}"
            )
        return v

    def model_post_init(self, context: Any) -> None:
        if self.DEFAULT_ROI and "roi" not in self.model_fields_set:
            object.__setattr__(self, "roi", uav_roi(*self.image_size))


def _compose(kind: str, fields: type[RigFields]) -> type[_RigBase]:
    """The rig-config model of ``kind``: its family's fields over the common ones."""
    name = "".join(part.title() for part in kind.split("_")) + "Rig"
    model = create_model(name, __base__=(fields, _RigBase), __module__=__name__)
    return cast(type[_RigBase], model)


_composed: dict[tuple[tuple[str, type], ...], tuple[dict[str, type[_RigBase]], type]] = {}


def _models() -> tuple[dict[str, type[_RigBase]], type[BaseModel]]:
    """The rig models by kind and the whole file's model, built from the
    family registry (so a family from another package brings its config)
    and rebuilt only when the registered families change."""
    fields = config_models()
    key = tuple(fields.items())
    if key not in _composed:
        by_kind = {kind: _compose(kind, model) for kind, model in fields.items()}
        # a union of the kinds registered now: a type made at run time, which
        # no static checker can follow
        rig_config = Annotated[Union[tuple(by_kind.values())], Field(discriminator="kind")]  # type: ignore[valid-type]  # noqa: UP007
        config_file = create_model(
            "ConfigFile",
            __base__=ConfigFile,
            __module__=__name__,
            rigs=(Annotated[list[rig_config], Field(min_length=1)], ...),  # type: ignore[valid-type, arg-type]
        )
        _composed[key] = (by_kind, config_file)
    return _composed[key]


def preset_values(preset: str | Mapping[str, Any] | None) -> dict[str, Any]:
    """The matcher values a family's ``MATCHER_PRESET`` stands for."""
    if preset is None:
        return {}
    if isinstance(preset, str):
        return matcher_preset(preset)
    return dict(preset)


def kind_matcher_defaults(kind: str) -> dict[str, Any]:
    """The ``matcher:`` values a rig of ``kind`` starts from (its family's preset);
    ``ValueError`` naming the kinds there are for one nobody registered."""
    try:
        model = rig_model(kind)
    except KeyError:
        raise ValueError(
            f"rig kind {kind!r} has no family (kinds: {', '.join(rig_kinds())})"
        ) from None
    return preset_values(model.MATCHER_PRESET)


def rig_kinds() -> tuple[str, ...]:
    """The rig kinds a config may name (those some family builds or plans)."""
    return tuple(_models()[0])


def rig_model(kind: str) -> type[_RigBase]:
    """The config model of one rig kind (``KeyError`` for a kind nobody registered)."""
    return _models()[0][kind]


_ORIGIN = re.compile(
    r"^https?://[A-Za-z0-9.-]+(:[0-9]{1,5})?$|^https?://\[[0-9A-Fa-f:.]+\](:[0-9]{1,5})?$"
)


class FoxgloveConfig(BaseModel):
    """``service.foxglove``: a Foxglove WebSocket server beside the HTTP one,
    carrying every rig's channels (docs/foxglove.md)."""

    model_config = ConfigDict(extra="forbid")

    port: Annotated[int, Field(ge=0, le=65535)] = 8765  # 0: any free port
    host: str = "127.0.0.1"  # as the service: this machine only, unless said
    images: Literal["jpeg", "raw"] = "jpeg"  # foxglove.CompressedImage, or RawImage
    jpeg_quality: Annotated[int, Field(ge=1, le=100)] = 80
    depth: Literal["raw", "colour"] = "raw"  # 32FC1 metres, or a colour map
    backlog: Annotated[int, Field(ge=8, le=65536)] = 256  # messages kept for a slow client


class ServiceConfig(BaseModel):
    """The service's own settings (``service:`` beside ``rigs:``): who may
    change and read rigs, which web pages may call it, how big an upload may
    be. Secure by default: no token here means ``RIGSYNC_TOKEN`` or a
    generated one, read-only routes open, no cross-origin callers."""

    model_config = ConfigDict(extra="forbid")

    # a fixed token (else RIGSYNC_TOKEN, else generated at first start)
    token: str | None = None
    read_only_open: bool = True  # false: reading needs the token too
    # web origins allowed to call the service from a browser (CORS), e.g. http://localhost:3000
    cors_origins: list[str] = Field(default_factory=list)
    max_upload_bytes: Annotated[int, Field(gt=0, le=1 << 30)] = 16 << 20  # calibration uploads
    max_body_bytes: Annotated[int, Field(gt=0, le=1 << 30)] = 1 << 20  # every other body (JSON)
    # a body that stops arriving is answered 408 after this long without a byte
    body_timeout_s: Annotated[float, Field(gt=0, le=3600)] = 10.0
    # where files named by a rig added over HTTP (POST /rigs: calibration, range_curve,
    # replay videos, parameter files) must lie; relative to the config file's folder.
    # None: the config file's folder. The config file itself may name files anywhere.
    data_dir: Path | None = None
    # a Foxglove WebSocket server (rigsync serve --foxglove-port sets one too)
    foxglove: FoxgloveConfig | None = None

    @field_validator("token")
    @classmethod
    def _token(cls, v: str | None) -> str | None:
        """Checked without echoing it: a config error must not print a secret."""
        if v is not None and (not 16 <= len(v) <= 512 or any(c.isspace() for c in v)):
            raise ValueError(
                f"must be 16 to 512 characters with no spaces, got {len(v)} characters"
            )
        return v

    @field_validator("cors_origins")
    @classmethod
    def _origins(cls, v: list[str]) -> list[str]:
        for origin in v:
            if origin != "*" and not _ORIGIN.match(origin):
                raise ValueError(
                    f"each must be an origin such as http://host:port (no path) or *, "
                    f"got {origin!r}"
                )
        return v


class ConfigFile(BaseModel):
    """A config file: its ``rigs``, each the model of its ``kind``, and the
    ``service`` settings. Validate files with :func:`load_config` /
    :func:`validate_document`, which use the registry's models; build one in
    code as ``ConfigFile(rigs=[...])``."""

    model_config = ConfigDict(extra="forbid")

    rigs: Annotated[list[_RigBase], Field(min_length=1)]
    service: ServiceConfig = Field(default_factory=ServiceConfig)

    @classmethod
    def validating_model(cls) -> type[BaseModel]:
        return _models()[1]


RigConfig = _RigBase


def default_config() -> ConfigFile:
    """What ``rigsync serve`` runs without ``--config``: one sim rig named ``sim``."""
    return ConfigFile(rigs=[rig_model("sim")(name="sim", kind="sim")])


# -- loading, with positions ---------------------------------------------------------


@dataclass(frozen=True)
class ConfigIssue:
    path: str  # rigs[0].matcher.block_size
    line: int | None
    message: str

    def format(self, filename: str) -> str:
        """``FILE:LINE: path: message`` on one line (a newline in a key is shown as \\n)."""
        where = f"{filename}:{self.line}" if self.line is not None else filename
        text = f"{where}: {self.path}: {self.message}" if self.path else f"{where}: {self.message}"
        return text.replace("\r", "\\r").replace("\n", "\\n")


class ConfigError(Exception):
    def __init__(self, filename: str, issues: list[ConfigIssue]) -> None:
        self.filename = filename
        self.issues = issues
        super().__init__("\n".join(i.format(filename) for i in issues))


MAX_VALUES = 100_000  # values a document may expand to through its aliases


def _positions(node: yaml.Node) -> tuple[dict[tuple[Any, ...], int], list[ConfigIssue]]:
    """Map every path in the document to its 1-based line (the key's line for
    mapping entries, the item's line for sequence items), and find what YAML
    allows but a config must not hold: a key given twice in one mapping (YAML
    loaders keep the last one silently), an alias inside the node it names
    (a structure that contains itself) and aliases that expand to more than
    :data:`MAX_VALUES` values."""
    out: dict[tuple[Any, ...], int] = {}
    issues: list[ConfigIssue] = []
    visits = 0
    on_path: set[int] = set()  # the nodes being walked, to catch a node inside itself
    reported: set[int] = set()  # duplicate keys already reported

    def walk(node: yaml.Node, path: tuple[Any, ...], merged: bool = False) -> bool:
        nonlocal visits
        visits += 1
        if visits > MAX_VALUES:
            return False
        if id(node) in on_path:
            issues.append(
                ConfigIssue(
                    _dotted(path),
                    out.get(path, node.start_mark.line + 1),
                    "an alias to a node that contains it (a structure that holds itself); "
                    "expected plain values",
                )
            )
            return True
        if not merged:
            out.setdefault(path, node.start_mark.line + 1)
        on_path.add(id(node))
        try:
            if isinstance(node, yaml.MappingNode):
                return walk_mapping(node, path, merged)
            if isinstance(node, yaml.SequenceNode):
                return all(walk(item, (*path, i)) for i, item in enumerate(node.value))
            return True
        finally:
            on_path.discard(id(node))

    def walk_mapping(node: yaml.MappingNode, path: tuple[Any, ...], merged: bool) -> bool:
        seen: dict[tuple[str, Any], int] = {}
        merges: list[yaml.Node] = []
        for key, value in node.value:
            if key.tag == "tag:yaml.org,2002:merge":  # ``<<: *base``: keys given here win
                merges += value.value if isinstance(value, yaml.SequenceNode) else [value]
                continue
            scalar = isinstance(key, yaml.ScalarNode)
            sub = (*path, key.value if scalar else "?")
            line = key.start_mark.line + 1
            ident = (key.tag, key.value) if scalar else ("", id(key))
            if ident in seen:
                if id(key) not in reported:  # an aliased mapping is walked once per use
                    reported.add(id(key))
                    issues.append(
                        ConfigIssue(
                            _dotted(sub),
                            line,
                            f"given twice, on lines {seen[ident]} and {line}; "
                            "expected each key once",
                        )
                    )
            else:
                seen[ident] = line
            if merged:
                out.setdefault(sub, line)
            else:
                out[sub] = line
            if not walk(value, sub, merged):
                return False
        return all(walk(source, path, merged=True) for source in merges)

    if not walk(node, ()):
        issues.append(
            ConfigIssue(
                "",
                1,
                f"the document's aliases expand to more than {MAX_VALUES} values; "
                "expected a rig config",
            )
        )
    return out, issues


def _dotted(loc: tuple[Any, ...]) -> str:
    text = ""
    for part in loc:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text


def _allowed_keys(data: Any, loc: tuple[Any, ...]) -> list[str] | None:
    """The keys the model at ``loc`` (a mapping's path) accepts, walking the
    models alongside the document (a rig's model depends on its ``kind``)."""
    model: Any = ConfigFile
    node = data
    for part in loc:
        if isinstance(part, int):
            node = node[part] if isinstance(node, list) and part < len(node) else None
            if model == "rigs":
                kind = node.get("kind") if isinstance(node, dict) else None
                model = _models()[0].get(kind) if isinstance(kind, str) else None
            continue  # a list of models: the item has the list's model
        field = model.model_fields.get(part) if model is not None else None
        if field is None:
            return None
        model = "rigs" if model is ConfigFile and part == "rigs" else _model_of(field.annotation)
        node = node.get(part) if isinstance(node, dict) else None
    if isinstance(model, type) and issubclass(model, BaseModel):
        return list(model.model_fields)
    return None


def _model_of(annotation: Any) -> Any:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()):
        found = _model_of(arg)
        if found is not None:
            return found
    return None


_EXPECTED = {  # strict types, worded for a YAML file
    "int_type": "a whole number",
    "int_from_float": "a whole number",
    "float_type": "a number",
    "bool_type": "true or false",
    "model_type": "a mapping",
    "dict_type": "a mapping",
    "list_type": "a list",
    "tuple_type": "a list",
}


def _message(err: Mapping[str, Any], data: Any, loc: tuple[Any, ...]) -> str:
    kind = err["type"]
    if kind == "extra_forbidden":
        allowed = _allowed_keys(data, loc[:-1])
        return f"unknown key; expected one of: {', '.join(allowed)}" if allowed else "unknown key"
    if kind == "union_tag_invalid":
        return f"must be one of {', '.join(rig_kinds())}, got {err['ctx']['tag']!r}"
    if kind == "union_tag_not_found":
        return f"required key 'kind' missing (one of {', '.join(rig_kinds())})"
    expected = _EXPECTED.get(kind)
    if expected is not None:
        return f"must be {expected}, got {err.get('input')!r}"
    return error_message(err)


def _strip_tags(loc: tuple[Any, ...]) -> tuple[Any, ...]:
    """Drop the discriminator tag pydantic puts after a rig's index."""
    out: list[Any] = []
    for i, part in enumerate(loc):
        if part in rig_kinds() and i >= 2 and loc[i - 2] == "rigs":
            continue
        out.append(part)
    return tuple(out)


def _plain_values(data: Any) -> tuple[Any, list[tuple[tuple[Any, ...], str]]]:
    """The document as JSON values, and the values a config must not hold:
    infinities and NaN (every number in a rig config is a finite quantity; "no
    limit" is ``null``) and what YAML reads as dates or bytes. Each refused value
    becomes ``null`` in the copy, so it is reported once, as itself."""
    refused: list[tuple[tuple[Any, ...], str]] = []

    def plain(value: Any, loc: tuple[Any, ...]) -> Any:
        if isinstance(value, dict):
            out = {}
            for k, v in value.items():
                key = k if isinstance(k, str) else str(k)
                out[key] = plain(v, (*loc, key))
            return out
        if isinstance(value, list):
            return [plain(v, (*loc, i)) for i, v in enumerate(value)]
        if isinstance(value, float) and not math.isfinite(value):
            refused.append((loc, f"must be a finite number, got {value!r}"))
            return None
        if value is None or isinstance(value, str | int | float):
            return value
        kind = type(value).__name__  # a date, a timestamp, !!binary bytes, a !!set
        refused.append((loc, f"YAML reads {value} as a {kind}; quote it to give text"))
        return None

    return plain(data, ()), refused


def validate_document(
    data: Any,
    positions: dict | None = None,
    base_dir: Path | None = None,
    confine_to: Path | None = None,
) -> tuple[ConfigFile | None, list[ConfigIssue]]:
    """Validate a parsed document; returns the config or every problem in it.

    The validators see ``base_dir`` (where relative files are, None: files are
    not to be read yet, a rig given over HTTP before its paths are held in
    the data folder) and ``confine_to`` (the folder every file a validator
    reads must lie in) as their context."""
    positions = positions or {}

    def line(loc: tuple[Any, ...]) -> int | None:
        for n in range(len(loc), -1, -1):
            if loc[:n] in positions:
                return positions[loc[:n]]
        return None

    plain, refused = _plain_values(data)
    issues = [ConfigIssue(_dotted(loc), line(loc), message) for loc, message in refused]
    config: ConfigFile | None = None
    try:
        # strict: "5" is not a number, true is not 1, 5.0 is not an integer; JSON
        # mode, so a YAML list still gives a tuple and a string a path
        model = ConfigFile.validating_model()
        checked: Any = model.model_validate_json(
            json.dumps(plain, allow_nan=False),
            strict=True,
            context={"base_dir": base_dir, "confine_to": confine_to},
        )
        config = ConfigFile.model_construct(rigs=checked.rigs, service=checked.service)
    except ValidationError as exc:
        for err in exc.errors():
            loc = _strip_tags(tuple(err["loc"]))
            if any(loc[: len(r)] == r for r, _ in refused):
                continue  # reported above, as the value it was
            if err["type"] in ("union_tag_invalid", "union_tag_not_found"):
                loc = (*loc, "kind")
            issues.append(ConfigIssue(_dotted(loc), line(loc), _message(err, data, loc)))
    issues += _cross_rig_issues(data, line, base_dir)
    issues.sort(key=lambda i: (i.line or 0, i.path))
    return (None if issues else config), issues


def _cross_rig_issues(data: Any, line: Any, base_dir: Path | None) -> list[ConfigIssue]:
    """Checks that span rigs or reach outside the document: unique names,
    calibration files that exist. Run on the raw document, so they are
    reported beside every other problem."""
    rigs = data.get("rigs") if isinstance(data, dict) else None
    if not isinstance(rigs, list):
        return []
    issues: list[ConfigIssue] = []
    seen: dict[str, int] = {}
    for i, rig in enumerate(rigs):
        if not isinstance(rig, dict):
            continue
        name = rig.get("name")
        if isinstance(name, str):
            if name in seen:
                loc: tuple[Any, ...] = ("rigs", i, "name")
                issues.append(
                    ConfigIssue(
                        _dotted(loc),
                        line(loc),
                        f"must be unique, got {name!r} (also rigs[{seen[name]}])",
                    )
                )
            seen.setdefault(name, i)
        for key in ("calibration", "range_curve"):
            value = rig.get(key)
            if isinstance(value, str) and base_dir is not None and not (base_dir / value).is_file():
                loc = ("rigs", i, key)
                issues.append(
                    ConfigIssue(_dotted(loc), line(loc), f"file not found, got {value!r}")
                )
    return issues


def resolve_paths(config: ConfigFile, base_dir: Path) -> None:
    """Make the file paths in ``config`` absolute, relative to the config file."""
    for rig in config.rigs:
        if rig.calibration is not None and not rig.calibration.is_absolute():
            rig.calibration = base_dir / rig.calibration
        if rig.range_curve is not None and not rig.range_curve.is_absolute():
            rig.range_curve = base_dir / rig.range_curve
        zenoh_config = getattr(rig, "zenoh_config", None)  # a remote rig's Zenoh file
        if isinstance(zenoh_config, Path) and not zenoh_config.is_absolute():
            rig.zenoh_config = base_dir / zenoh_config  # type: ignore[attr-defined]


MAX_CONFIG_BYTES = 16 << 20  # a rig config is kilobytes; anything this large is not one


def _read_text(path: Path) -> str:
    """The file's text; a file that is not UTF-8 text (an image, a binary) is
    refused with the line and offset of the first byte that is not."""
    name = str(path)
    try:
        st = path.stat()
        if not stat.S_ISREG(st.st_mode):  # a FIFO or /dev/zero would be read forever
            what = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file"
            raise ConfigError(
                name, [ConfigIssue("", None, f"is {what}, expected a YAML rig config")]
            )
        if st.st_size > MAX_CONFIG_BYTES:
            raise ConfigError(
                name,
                [
                    ConfigIssue(
                        "", None, f"is {st.st_size} bytes, expected at most {MAX_CONFIG_BYTES}"
                    )
                ],
            )
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(
            name, [ConfigIssue("", None, f"cannot read: {exc.strerror or exc}")]
        ) from None
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise ConfigError(
            name,
            [
                ConfigIssue(
                    "",
                    line,
                    f"not a UTF-8 text file (byte 0x{raw[exc.start]:02x} at offset {exc.start}); "
                    "expected a YAML rig config",
                )
            ],
        ) from None


def _parse(name: str, text: str) -> tuple[yaml.Node | None, Any]:
    """The document's node tree (for lines) and its data, or the YAML error with its line."""

    def refuse(line: int | None, message: str) -> ConfigError:
        return ConfigError(name, [ConfigIssue("", line, " ".join(message.split()))])

    try:
        return yaml12.compose(text), yaml12.safe_load(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        raise refuse(mark.line + 1 if mark else None, f"invalid YAML: {exc.problem}") from None
    except yaml.reader.ReaderError as exc:  # a control character: not a text file
        line = text[: exc.position].count("\n") + 1
        raise refuse(
            line,
            f"not a YAML text file (character #x{exc.character:04x} at offset {exc.position}); "
            "expected a YAML rig config",
        ) from None
    except yaml.YAMLError as exc:
        raise refuse(None, f"invalid YAML: {exc}") from None
    except RecursionError:
        raise refuse(None, "invalid YAML: nested too deeply; expected a rig config") from None


def given_matcher_keys(path: Path | str, rig: str) -> set[str]:
    """The keys ``rig``'s own ``matcher:`` block in the file at ``path`` gives,
    without its kind's preset (which a validated config has merged in): what a
    user chose, for the commands whose defaults differ from a running rig's.
    The file is one :func:`load_config` has accepted."""
    _, data = _parse(str(path), _read_text(Path(path)))
    for entry in data.get("rigs") or []:
        if isinstance(entry, dict) and entry.get("name") == rig:
            block = entry.get("matcher")
            return set(block) if isinstance(block, dict) else set()
    return set()


def load_config(path: Path | str) -> ConfigFile:
    """Read and validate a config file; :class:`ConfigError` lists every problem."""
    path = Path(path)
    name = str(path)
    node, data = _parse(name, _read_text(path))
    if node is None or data is None:
        raise ConfigError(name, [ConfigIssue("", 1, "empty file: expected a mapping with 'rigs'")])
    try:
        positions, issues = _positions(node)
        if issues:  # the data would hold only one of two duplicate keys, or itself
            raise ConfigError(name, sorted(issues, key=lambda i: (i.line or 0, i.path)))
        config, issues = validate_document(data, positions, path.parent)
    except RecursionError:
        raise ConfigError(
            name, [ConfigIssue("", None, "nested too deeply; expected a rig config")]
        ) from None
    if issues:
        raise ConfigError(name, issues)
    assert config is not None
    resolve_paths(config, path.parent)
    return config


def calibration_issues(config: ConfigFile, path: Path | None = None) -> list[ConfigIssue]:
    """Each rig's calibration file (paths resolved) read as the rig will read it,
    at the cameras' size and through the one geometric check
    (``calibration.geometry``): what ``check-config`` adds to the document's
    own checks, so that a config it passes does not fail a rig at its start."""
    from rigsync.calibration.io import load_any

    positions: dict[tuple[Any, ...], int] = {}
    if path is not None:  # the file ``config`` was loaded from: for the lines
        node = yaml12.compose(_read_text(path))
        positions = _positions(node)[0] if node is not None else {}
    issues = []
    for i, rig in enumerate(config.rigs):
        if rig.calibration is None:
            continue
        try:
            load_any(rig.calibration, image_size=rig.image_size)
        except ValueError as exc:
            loc = ("rigs", i, "calibration")
            issues.append(ConfigIssue(_dotted(loc), positions.get(loc), str(exc)))
    return issues
