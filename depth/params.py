"""Parameter models of the depth stage: the ``matcher:`` and ``scan:`` blocks of
a rig config. Defaults are the UAV rig's (the source documents' values);
each check says what was expected and what it got."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator

from .prefilter import Prefilter


def uav_roi(width: int, height: int) -> tuple[int, int, int, int]:
    """The UAV rig's ROI, Rect(0, 120, 752, 240) at 752x480: the middle half of the rows."""
    return 0, height // 4, width, height // 2


def single_threaded(algorithm: str | None, mode: str | None) -> bool:
    """OpenCV runs StereoSGBM modes sgbm and hh in one thread (3way, hh4 and
    StereoBM have their own parallel loops, whose results depend on the
    image height)."""
    return algorithm == "sgbm" and mode in ("sgbm", "hh")


def error_message(err: Mapping[str, Any]) -> str:
    """One pydantic error as rigsync words it: what was expected, and what came."""
    kind, msg, value = err["type"], err["msg"], err.get("input")
    if kind == "value_error":  # rigsync's own checks say both already
        return msg.removeprefix("Value error, ")
    if kind == "extra_forbidden":
        return "unknown key"
    if kind == "missing":
        return "required key missing"
    if kind in ("too_short", "too_long"):  # pydantic says "after validation"
        ctx = err.get("ctx") or {}
        n = ctx.get("min_length") if kind == "too_short" else ctx.get("max_length")
        most = "least" if kind == "too_short" else "most"
        items = "item" if n == 1 else "items"
        got = len(value) if isinstance(value, list | tuple | str | dict) else value
        return f"must have at {most} {n} {items}, got {got}: {value!r}"
    text = msg.replace("Input should be", "must be").replace("String should", "must")
    text = text.replace("List should", "must").replace("Tuple should", "must")
    text = text[0].lower() + text[1:] if text else text
    return f"{text}, got {value!r}"


def _in_open_interval(value: float, lo: float, hi: float) -> float:
    if not lo < value < hi:
        raise ValueError(f"must be in ({lo:g}, {hi:g}), got {value:g}")
    return value


class MatcherParams(BaseModel):
    """StereoSGBM / StereoBM parameters, OpenCV's names in snake case."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    algorithm: Literal["sgbm", "bm"] = "sgbm"
    mode: Literal["sgbm", "hh", "3way", "hh4"] = "sgbm"  # hh = full dynamic programming
    channels: Literal[1, 3] = 1  # cn in the P1/P2 defaults
    min_disparity: Annotated[int, Field(ge=-1024, le=1024)] = 3
    num_disparities: int = 64
    block_size: int = 5
    p1: Annotated[int, Field(ge=0)] | None = None  # None: 10·cn·block_size²
    p2: Annotated[int, Field(ge=0)] | None = Field(default=None, validate_default=True)
    disp12_max_diff: int = 1  # negative disables the left-right check
    pre_filter_cap: Annotated[int, Field(ge=1, le=255)] = 63
    uniqueness_ratio: Annotated[int, Field(ge=0, le=100)] = 10
    speckle_window_size: Annotated[int, Field(ge=0)] = 125
    speckle_range: Annotated[int, Field(ge=0)] = 1
    # the band OpenCV leaves blind at the left edge (min_disparity + num_disparities
    # columns): "pad" recovers it by matching on views padded on the left
    left_edge: Literal["pad", "none"] = "pad"
    # SGBM modes sgbm and hh run in one thread inside OpenCV: match the rows in
    # this many strips at once ("auto": one per core), each strip starting
    # strip_overlap rows early so the dynamic-programming paths settle first
    strips: int | Literal["auto"] = "auto"
    strip_overlap: Annotated[int, Field(ge=0, le=512)] = 48
    # widen / narrow num_disparities with the scene, in steps of 16 (see depth.adaptive)
    adaptive: bool = False
    adaptive_min: int = 16
    # StereoBM only
    pre_filter_type: Literal["xsobel", "normalized_response"] = "xsobel"
    pre_filter_size: Annotated[int, Field(ge=5, le=255)] = 9
    texture_threshold: Annotated[int, Field(ge=0)] = 10
    # every algorithm: a pixel without texture has no disparity. None (the default):
    # the noise-aware gate of depth.refine, a block whose grey-level spread is within
    # noise_factor of its own noise; a number: a fixed threshold on the spread of the
    # block (block_size, at least 3x3) instead, in grey levels (0 disables the gate)
    min_contrast: Annotated[float, Field(ge=0.0, le=255.0)] | None = None
    noise_factor: Annotated[float, Field(ge=1.0, le=10.0)] = 1.3
    # the right view's disparity (the mirrored pair matched again) must map each
    # pixel back within lr_tolerance px: a second match per pair, so a running rig
    # goes without unless its config says; rigsync depth's single pairs get it
    lr_check: bool = False
    lr_tolerance: Annotated[float, Field(gt=0.0, le=16.0)] = 1.0
    # row gaps of at most fill_gap px take the farther neighbour; the left edge's
    # out-of-view pixels take the first disparity for 2 * fill_gap px (0 disables)
    fill_gap: Annotated[int, Field(ge=0, le=256)] = 8
    # a pair is blind (no information: scans NaN, hint unknown) when a view's mean
    # local contrast is below blind_contrast or the share of matched pixels is below
    # blind_valid_fraction (0 disables each)
    blind_contrast: Annotated[float, Field(ge=0.0, le=255.0)] = 2.0
    blind_valid_fraction: Annotated[float, Field(ge=0.0, le=1.0)] = 0.05
    # applied to the rectified views just before matching (see depth.prefilter):
    # none, equalize, match_histogram (right to left), homomorphic
    prefilter: Prefilter = "none"

    @field_validator("num_disparities")
    @classmethod
    def _num_disparities(cls, v: int) -> int:
        if v <= 0:
            raise ValueError(f"must be > 0, got {v}")
        if v % 16:
            raise ValueError(f"must be divisible by 16, got {v}")
        return v

    @field_validator("strips", mode="before")
    @classmethod
    def _strips(cls, v: object, info: ValidationInfo) -> object:
        if v != "auto" and not (isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 64):
            raise ValueError(f"must be 'auto' or a whole number in 1..64, got {v!r}")
        algorithm, mode = info.data.get("algorithm"), info.data.get("mode")
        if v not in ("auto", 1) and not single_threaded(algorithm, mode):
            what = "StereoBM" if algorithm == "bm" else f"SGBM mode {mode}"
            raise ValueError(
                f"must be 'auto' or 1 for {what}, which OpenCV already runs on all cores; got {v}"
            )
        return v

    @field_validator("block_size")
    @classmethod
    def _block_size(cls, v: int, info: ValidationInfo) -> int:
        low = 5 if info.data.get("algorithm") == "bm" else 1  # StereoBM's SADWindowSize: 5..255
        if not low <= v <= 255:
            what = " for StereoBM" if low == 5 else ""
            raise ValueError(f"must be in {low}..255{what}, got {v}")
        if v % 2 == 0:
            raise ValueError(f"must be odd, got {v}")
        return v

    @field_validator("adaptive_min")
    @classmethod
    def _adaptive_min(cls, v: int, info: ValidationInfo) -> int:
        if v <= 0 or v % 16:
            raise ValueError(f"must be a positive multiple of 16, got {v}")
        top = info.data.get("num_disparities")
        if top is not None and v > top:
            raise ValueError(f"must not exceed num_disparities ({top}), got {v}")
        return v

    @field_validator("pre_filter_size")
    @classmethod
    def _pre_filter_size(cls, v: int) -> int:
        if v % 2 == 0:
            raise ValueError(f"must be odd, got {v}")
        return v

    @field_validator("p2")
    @classmethod
    def _p2_above_p1(cls, v: int | None, info: ValidationInfo) -> int | None:
        data = info.data
        if data.get("algorithm") != "sgbm" or "block_size" not in data or "channels" not in data:
            return v  # BM has no P1/P2; a bad block_size is reported on its own
        cn, bs = data["channels"], data["block_size"]
        p1 = data.get("p1")
        p1 = 10 * cn * bs * bs if p1 is None else p1
        p2 = 32 * cn * bs * bs if v is None else v
        if p2 <= p1:
            raise ValueError(f"must be greater than p1 ({p1}), got {p2}")
        return v

    @property
    def p1_value(self) -> int:
        return 10 * self.channels * self.block_size**2 if self.p1 is None else self.p1

    @property
    def p2_value(self) -> int:
        return 32 * self.channels * self.block_size**2 if self.p2 is None else self.p2

    @property
    def max_disparity(self) -> int:
        """The largest disparity searched (inclusive)."""
        return self.min_disparity + self.num_disparities - 1


class ScanParams(BaseModel):
    """How depth becomes the horizontal and vertical laser scans."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    num_lines_h: Annotated[int, Field(ge=1, le=1000)] = 11
    num_lines_v: Annotated[int, Field(ge=1, le=1000)] = 5
    range_min: Annotated[float, Field(gt=0.0)] = 1.5
    range_max: float = Field(default=30.0, validate_default=True)
    hor_angle_deg: float = 84.0
    ver_angle_deg: float = 32.0
    reducer: Literal["mode", "min", "median"] = "mode"
    mode_bin_m: Annotated[float, Field(gt=0.0, le=10.0)] = 0.05
    scan_time_s: Annotated[float, Field(ge=0.0)] = 0.05

    @field_validator("range_max")
    @classmethod
    def _range_order(cls, v: float, info: ValidationInfo) -> float:
        lo = info.data.get("range_min")
        if lo is not None and not v > lo:
            raise ValueError(f"must be greater than range_min ({lo:g}), got {v:g}")
        return v

    @field_validator("hor_angle_deg", "ver_angle_deg")
    @classmethod
    def _angle(cls, v: float) -> float:
        return _in_open_interval(v, 0.0, 180.0)


# The source rigs' matcher defaults (the DESIGN table): the one place they are
# written. Each holds only what differs from MatcherParams' own defaults or
# what the source documents state; validated here, at import.
_UAV = MatcherParams(
    algorithm="sgbm",
    mode="sgbm",
    min_disparity=3,
    num_disparities=64,
    block_size=5,
    p1=None,
    p2=None,
    disp12_max_diff=1,
    pre_filter_cap=63,
    uniqueness_ratio=10,
    speckle_window_size=125,
    speckle_range=1,
)
_ZED = MatcherParams(
    algorithm="bm",
    min_disparity=0,
    num_disparities=64,
    block_size=21,
    pre_filter_cap=31,
    uniqueness_ratio=15,
    speckle_window_size=100,
    speckle_range=4,
    disp12_max_diff=1,
)
_PANORAMIC = MatcherParams(
    algorithm="sgbm",
    mode="hh",
    min_disparity=-39,
    num_disparities=96,
    block_size=5,
    p1=432,
    p2=1728,
    uniqueness_ratio=10,
    speckle_window_size=100,
    speckle_range=2,
    disp12_max_diff=1,
    pre_filter_cap=63,
)
#: the source rigs' matchers by preset name; a rig family names the preset its
#: kinds start from (``RigFields.MATCHER_PRESET``), so no rig kind is named here
PRESETS: Mapping[str, MatcherParams] = MappingProxyType(
    {"uav": _UAV, "zed": _ZED, "panoramic": _PANORAMIC}
)


def matcher_preset(name: str) -> dict[str, Any]:
    """A fresh dict of the ``matcher:`` values of preset ``name`` (``uav``,
    ``zed``, ``panoramic``); a config's partial ``matcher:`` block is merged
    over it (``{**preset, **block}``) and validated as :class:`MatcherParams`."""
    try:
        params = PRESETS[name]
    except KeyError:
        known = ", ".join(PRESETS)
        raise ValueError(f"no matcher preset {name!r} (presets: {known})") from None
    return params.model_dump(exclude_unset=True)


# The three source rigs' matchers by name, for scripts and tests (copies:
# the values live in PRESETS alone).
UAV_MATCHER: dict[str, Any] = matcher_preset("uav")
ZED_MATCHER: dict[str, Any] = matcher_preset("zed")
PANORAMIC_MATCHER: dict[str, Any] = matcher_preset("panoramic")
