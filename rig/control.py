"""Live changes to a rig, checked one way whatever asks for them: the HTTP
``PATCH`` routes and a ROS 2 ``/<ns>/set`` request (:mod:`rigsync.rig.ros2_sink`).

A change names a block of the rig's config (``camera``, ``trigger``,
``matcher``, ``scan``) and the keys to set; the rig's document with those
keys merged in is checked as the config file's loader checks a rig (strict
types, ranges, cross-field checks), and only then applied, from the next
pair on. A refusal names each field (``matcher.block_size``) with what was
expected.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from .persist import Problem, block_base, merged, rig_document, validate_rig

if TYPE_CHECKING:
    from .managed import ManagedRig


class CameraPatch(BaseModel):
    """Camera settings to change; a setting left out stays as it is."""

    model_config = ConfigDict(extra="forbid", strict=True)

    exposure_ms: float | None = Field(None, description="exposure in milliseconds")
    gain: float | None = Field(None, description="hardware gain (0..100 on uEye-like cameras)")
    auto_gain: bool | None = Field(None, description="the camera's own gain control")
    fps: float | None = Field(None, description="frame rate (cameras that can change it live)")
    side: Literal["left", "right", "both"] = "both"


class TriggerPatch(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    rate_hz: float | None = Field(None, description="pulses per second")
    width_us: float | None = Field(None, description="pulse width in microseconds")
    running: bool | None = Field(None, description="false holds the trigger; true resumes it")


class Refused(Exception):
    """A change not made: ``status`` as HTTP would answer (409: cannot now,
    422: a value that is wrong, 503: the device failed), the problems by field."""

    def __init__(self, status: int, problems: list[Problem]) -> None:
        self.status = status
        self.problems = problems
        super().__init__("; ".join(f"{p.field}: {p.message}" for p in problems))


def given(patch: BaseModel, block: str, exclude: set[str] | None = None) -> dict[str, Any]:
    """The settings a patch names; a null is refused (leaving a key out keeps
    its value; null would not say what to set)."""
    values = patch.model_dump(exclude_unset=True, exclude=exclude)
    nulls = [k for k, v in values.items() if v is None]
    if nulls:
        raise Refused(422, [Problem(f"{block}.{k}", "must be a value, got null") for k in nulls])
    return values


def checked(rig: ManagedRig, block: str, values: dict[str, Any], base_dir: Path | None) -> Any:
    """The rig's config with ``values`` merged into ``block``, checked as the file is."""
    doc = merged(rig_document(rig.config), block, values, block_base(rig.config, block))
    new, problems = validate_rig(doc, base_dir)
    if problems:
        raise Refused(422, problems)
    return new


Patch = TypeVar("Patch", bound=BaseModel)


def parsed(model: type[Patch], block: str, values: Any) -> Patch:
    """``values`` as a patch model, or :class:`Refused` naming each field."""
    try:
        return model.model_validate(values)
    except ValidationError as exc:
        raise Refused(
            422,
            [
                Problem(
                    ".".join([block, *map(str, e["loc"])]), e["msg"].removeprefix("Value error, ")
                )
                for e in exc.errors()
            ],
        ) from None


def refused_setting(exc: Exception, block: str | None) -> Refused:
    """A :class:`~rigsync.rig.managed.SettingRefused` as a refusal of ``block``."""
    field = str(getattr(exc, "field", ""))
    if block and field not in ("side", "persist"):
        field = f"{block}.{field}"
    message = str(getattr(exc, "message", exc))
    return Refused(int(getattr(exc, "status", 422)), [Problem(field, message)])


BLOCKS = ("camera", "trigger", "matcher", "scan")
ACTIONS = ("start", "stop")


def apply_request(rig: ManagedRig, request: dict[str, Any]) -> dict[str, Any]:
    """Apply one request, ``{"action": "start" | "stop"}`` or ``{BLOCK: {key:
    value, ...}}`` (``camera`` may hold ``side``), and answer ``{"ok": true,
    "state", "settings"}`` or ``{"ok": false, "error", "problems": [{"field",
    "message"}]}``. Nothing is written to the config file."""
    try:
        _apply(rig, request)
    except Refused as exc:
        return {
            "ok": False,
            "error": str(exc),
            "problems": [{"field": p.field, "message": p.message} for p in exc.problems],
        }
    return {"ok": True, "state": rig.state, "settings": rig.settings()}


def _apply(rig: ManagedRig, request: dict[str, Any]) -> None:
    from .managed import SettingRefused

    asked = [k for k in request if k != "id"]
    if len(asked) != 1 or asked[0] not in (*BLOCKS, "action"):
        raise Refused(
            422,
            [
                Problem(
                    "request",
                    "expected one of action, "
                    + ", ".join(BLOCKS)
                    + f"; got {', '.join(asked) or 'nothing'}",
                )
            ],
        )
    (key,) = asked
    value = request[key]
    if key == "action":
        if value not in ACTIONS:
            raise Refused(422, [Problem("action", f"expected start or stop, got {value!r}")])
        if value == "start":
            rig.start()
            if rig.error:
                raise Refused(409, [Problem("action", rig.error)])
        else:
            rig.stop()
        return
    if not isinstance(value, dict):
        raise Refused(422, [Problem(key, f"expected a mapping of settings, got {value!r}")])
    try:
        if key == "camera":
            patch = parsed(CameraPatch, "cameras", value)
            values = given(patch, "cameras", exclude={"side"})
            new = checked(rig, "cameras", values, None)
            rig.apply_camera(values, patch.side, new)
        elif key == "trigger":
            if rig.config.trigger is None:
                raise Refused(409, [Problem("trigger", f"rig {rig.name!r} has no trigger")])
            values = given(parsed(TriggerPatch, "trigger", value), "trigger")
            settings = {k: v for k, v in values.items() if k != "running"}
            rig.apply_trigger(values, checked(rig, "trigger", settings, None))
        else:
            rig.set_block(key, checked(rig, key, value, None))
    except SettingRefused as exc:
        raise refused_setting(exc, "cameras" if key == "camera" else key) from None
