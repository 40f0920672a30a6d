"""Rig configuration files: YAML holding a list of rigs, validated by pydantic.

Every value is checked and unknown keys are refused. Problems come back as
:class:`ConfigIssue` records with the dotted path, the line in the file and a
message that names what was expected and what was found, e.g.
``rigs.yaml:7: rigs[0].matcher.block_size: must be odd, got 4``.

Defaults depend on the rig kind (the DESIGN table): a ``matcher:`` block
given in part is completed from its kind's defaults, not from another kind's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
)
from rigsync.depth.obstacles import ObstacleParams
from rigsync.depth.params import (
    PANORAMIC_MATCHER,
    UAV_MATCHER,
    ZED_MATCHER,
    MatcherParams,
    ScanParams,
    error_message,
    uav_roi,
)
from rigsync.drivers.config import (
    PanoramicCameras,
    SimCameras,
    TriggerConfig,
    UEyePairCameras,
    UvcPairCameras,
    ZedCameras,
)
from rigsync.drivers.sim.config import SimConfig

RIG_KINDS = ("ueye_pair", "zed", "panoramic_pair", "uvc_pair", "sim")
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


class _RigBase(BaseModel):
    model_config = ConfigDict(extra="forbid")

    MATCHER_DEFAULTS: ClassVar[dict[str, Any]] = UAV_MATCHER
    DEFAULT_ROI: ClassVar[bool] = False  # UAV rigs: the middle half of the rows

    # every kind overrides ``kind`` and ``cameras``; declaring them here first
    # puts them first in validation order, so the checks below can see cameras
    kind: str
    name: Annotated[str, Field(pattern=r"^[a-z0-9-]+$", max_length=64)]
    cameras: Any = None
    calibration: Path | None = None
    range_curve: Path | None = None  # a fitted disparity -> range curve instead of f·B/d
    trigger: TriggerConfig | None = None
    matcher: MatcherParams = Field(default=None, validate_default=True)  # type: ignore[assignment]
    roi: Roi | None = Field(default=None, validate_default=True)
    scan: ScanParams = Field(default_factory=ScanParams)
    obstacles: ObstaclesConfig = Field(default_factory=ObstaclesConfig)

    @property
    def image_size(self) -> tuple[int, int]:
        cams = self.cameras  # type: ignore[attr-defined]
        return cams.width, cams.height

    @field_validator("matcher", mode="before")
    @classmethod
    def _matcher_defaults(cls, v: Any) -> Any:
        if v is None:
            return dict(cls.MATCHER_DEFAULTS)
        if isinstance(v, dict):
            return {**cls.MATCHER_DEFAULTS, **v}
        return v

    @field_validator("roi", mode="after")
    @classmethod
    def _roi_inside(cls, v: Roi | None, info: ValidationInfo) -> Roi | None:
        cams = info.data.get("cameras")
        if cams is None:
            return v
        if v is None:
            return None  # the whole image (UAV kinds get their default after validation)
        w, h = cams.width, cams.height
        x, y, rw, rh = v
        if rw <= 0 or rh <= 0 or x < 0 or y < 0 or x + rw > w or y + rh > h:
            raise ValueError(f"must lie inside the {w}x{h} image as [x, y, w, h], got {list(v)}")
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


class UEyePairRig(_RigBase):
    kind: Literal["ueye_pair"]
    cameras: UEyePairCameras = Field(default_factory=UEyePairCameras)
    DEFAULT_ROI: ClassVar[bool] = True


class SimRig(_RigBase):
    kind: Literal["sim"]
    cameras: SimCameras = Field(default_factory=SimCameras)
    trigger: TriggerConfig | None = Field(
        default_factory=lambda: TriggerConfig(port="sim://"), validate_default=True
    )
    sim: SimConfig = Field(default_factory=SimConfig)
    DEFAULT_ROI: ClassVar[bool] = True

    @field_validator("trigger", mode="after")
    @classmethod
    def _sim_trigger(cls, v: TriggerConfig | None) -> TriggerConfig:
        if v is None or not v.port.startswith("sim://"):
            got = "null" if v is None else repr(v.port)
            raise ValueError(
                f"a sim rig is triggered by its simulated trigger (port: sim://), got {got}"
            )
        return v


class ZedRig(_RigBase):
    kind: Literal["zed"]
    cameras: ZedCameras = Field(default_factory=ZedCameras)
    MATCHER_DEFAULTS: ClassVar[dict[str, Any]] = ZED_MATCHER


class UvcPairRig(_RigBase):
    kind: Literal["uvc_pair"]
    cameras: UvcPairCameras


class PanoramicPairRig(_RigBase):
    kind: Literal["panoramic_pair"]
    cameras: PanoramicCameras
    MATCHER_DEFAULTS: ClassVar[dict[str, Any]] = PANORAMIC_MATCHER


RigConfig = Annotated[
    UEyePairRig | SimRig | ZedRig | UvcPairRig | PanoramicPairRig, Field(discriminator="kind")
]


class ConfigFile(BaseModel):
    model_config = ConfigDict(extra="forbid")

    rigs: Annotated[list[RigConfig], Field(min_length=1)]


def default_config() -> ConfigFile:
    """What ``rigsync serve`` runs without ``--config``: one sim rig named ``sim``."""
    return ConfigFile(rigs=[SimRig(name="sim", kind="sim")])


# -- loading, with positions ---------------------------------------------------------


@dataclass(frozen=True)
class ConfigIssue:
    path: str  # rigs[0].matcher.block_size
    line: int | None
    message: str

    def format(self, filename: str) -> str:
        where = f"{filename}:{self.line}" if self.line is not None else filename
        return f"{where}: {self.path}: {self.message}" if self.path else f"{where}: {self.message}"


class ConfigError(Exception):
    def __init__(self, filename: str, issues: list[ConfigIssue]) -> None:
        self.filename = filename
        self.issues = issues
        super().__init__("\n".join(i.format(filename) for i in issues))


def _positions(node: yaml.Node, path: tuple[Any, ...] = (), out: dict | None = None) -> dict:
    """Map every path in the document to its 1-based line: the key's line for
    mapping entries, the item's line for sequence items."""
    out = {} if out is None else out
    out.setdefault(path, node.start_mark.line + 1)
    if isinstance(node, yaml.MappingNode):
        for key, value in node.value:
            sub = (*path, key.value)
            out[sub] = key.start_mark.line + 1
            _positions(value, sub, out)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _positions(item, (*path, i), out)
    return out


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
                model = _RIG_BY_KIND.get(node.get("kind") if isinstance(node, dict) else None)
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


_RIG_BY_KIND: dict[Any, type[_RigBase]] = {
    "ueye_pair": UEyePairRig,
    "sim": SimRig,
    "zed": ZedRig,
    "uvc_pair": UvcPairRig,
    "panoramic_pair": PanoramicPairRig,
}


def _message(err: dict[str, Any], data: Any, loc: tuple[Any, ...]) -> str:
    kind = err["type"]
    if kind == "extra_forbidden":
        allowed = _allowed_keys(data, loc[:-1])
        return f"unknown key; expected one of: {', '.join(allowed)}" if allowed else "unknown key"
    if kind == "union_tag_invalid":
        return f"must be one of {', '.join(RIG_KINDS)}, got {err['ctx']['tag']!r}"
    if kind == "union_tag_not_found":
        return f"required key 'kind' missing (one of {', '.join(RIG_KINDS)})"
    return error_message(err)


def _strip_tags(loc: tuple[Any, ...]) -> tuple[Any, ...]:
    """Drop the discriminator tag pydantic puts after a rig's index."""
    out: list[Any] = []
    for i, part in enumerate(loc):
        if part in RIG_KINDS and i >= 2 and loc[i - 2] == "rigs":
            continue
        out.append(part)
    return tuple(out)


def validate_document(
    data: Any, positions: dict | None = None, base_dir: Path | None = None
) -> tuple[ConfigFile | None, list[ConfigIssue]]:
    """Validate a parsed document; returns the config or every problem in it."""
    positions = positions or {}

    def line(loc: tuple[Any, ...]) -> int | None:
        for n in range(len(loc), -1, -1):
            if loc[:n] in positions:
                return positions[loc[:n]]
        return None

    issues: list[ConfigIssue] = []
    config: ConfigFile | None = None
    try:
        config = ConfigFile.model_validate(data)
    except ValidationError as exc:
        for err in exc.errors():
            loc = _strip_tags(tuple(err["loc"]))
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


def load_config(path: Path | str) -> ConfigFile:
    """Read and validate a config file; :class:`ConfigError` lists every problem."""
    path = Path(path)
    name = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(name, [ConfigIssue("", None, f"cannot read: {exc.strerror}")]) from None
    try:
        node = yaml.compose(text)
        data = yaml.safe_load(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        raise ConfigError(
            name, [ConfigIssue("", mark.line + 1 if mark else None, f"invalid YAML: {exc.problem}")]
        ) from None
    if node is None or data is None:
        raise ConfigError(name, [ConfigIssue("", 1, "empty file: expected a mapping with 'rigs'")])
    config, issues = validate_document(data, _positions(node), path.parent)
    if issues:
        raise ConfigError(name, issues)
    assert config is not None
    resolve_paths(config, path.parent)
    return config
