"""Changing rigs: start, stop, add and remove them, change camera, trigger,
matcher, scan and obstacle settings while they run, and replace or solve
their calibration. Every route here needs the service's token.

A change is checked by the config file's own models (:mod:`..persist`), so
it is refused with the words the file would get, and applied live: camera
and trigger settings through the devices, matcher/scan/obstacle parameters
and calibrations from the next pair on, without restarting the rig.
``?persist=true`` also writes the change to the config file the service was
started with (``FILE.bak`` keeps the previous content).
"""

from __future__ import annotations

import logging
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Body, HTTPException, Query, Request
from fastapi.responses import Response
from pydantic import BaseModel, ConfigDict, Field
from rigsync.calibration.board import BoardSpec, detect
from rigsync.calibration.geometry import check_geometry
from rigsync.calibration.guide import Coverage
from rigsync.calibration.io import CalibrationFileError, load_any, save_calibration
from rigsync.calibration.stereo import ViewPair
from rigsync.calibration.stereo import calibrate as run_calibration
from rigsync.depth.odometry import quaternion_xyzw
from rigsync.rig import control
from rigsync.rig.control import CameraPatch, Refused, TriggerPatch
from rigsync.rig.managed import ManagedRig, SettingRefused
from rigsync.rig.manager import RigManager
from rigsync.rig.odometry import checked_matrix, rotation_from_quaternion
from rigsync.rig.persist import (
    PersistError,
    Problem,
    block_base,
    check_persistable,
    persist_added,
    persist_block,
    persist_key,
    persist_removed,
    validate_posted_rig,
)

from ..auth import RequireToken, read_limited
from ..limits import upload
from .data import odometry_of
from .deps import TEXT, ManagerDep, RigDep, errors, ok_body

log = logging.getLogger(__name__)

router = APIRouter(tags=["manage"])


# -- models ---------------------------------------------------------------------------


ERRORS = errors(401, 404, 409, 422, 503)
"""What a live setting may be refused with (409: not now, or not persisted;
503: the device failed to take it)."""
START_STOP = errors(401, 404, 422)
SETTINGS = errors(401, 404, 409, 422)

Persist = Annotated[
    bool,
    Query(description="also write the change to the config file the service was started with"),
]


class RigState(BaseModel):
    name: str
    state: str = Field(description="starting | running | degraded | stopped | failed")
    reason: str | None = None


class Removed(BaseModel):
    name: str
    removed: bool


class CameraValues(BaseModel):
    exposure_ms: float | None
    gain: float | None
    auto_gain: bool | None
    fps: float | None


class CameraSettings(BaseModel):
    rig: str
    cameras: dict[str, CameraValues] = Field(description="by side, as the cameras report them")


class TriggerSettings(BaseModel):
    rig: str
    rate_hz: float | None = None
    width_us: float | None = None
    running: bool | None = None


class BlockSettings(BaseModel):
    rig: str
    settings: dict[str, Any] = Field(description="the block's effective values")


class BoardRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    board: str = Field("9x6", description="inner corners COLSxROWS")
    square_m: float = Field(0.06, gt=0.0, le=1.0, description="square size in metres")


class ViewsResult(BaseModel):
    rig: str
    kept: bool = Field(description="the newest pair became a view")
    reason: str | None = Field(None, description="why it did not")
    seq: int | None = None
    views: int = Field(description="views kept so far")
    missing: list[str] = Field(description="image regions the board has not reached yet")
    hint: str | None = None


class SolveRequest(BoardRequest):
    model: Literal["auto", "constrained_same_focal", "constrained", "plumb_bob", "rational"] = (
        "plumb_bob"
    )
    apply: bool = Field(True, description="use the solved calibration from the next pair on")


class SolveResult(BaseModel):
    rig: str
    applied: bool
    report: dict[str, Any]


class CalibrationStored(BaseModel):
    rig: str
    image_size: tuple[int, int]
    baseline_m: float
    stored: str = Field(description="where the calibration was written")


# -- helpers --------------------------------------------------------------------------


def refuse(status: int, problems: list[Problem]) -> HTTPException:
    return HTTPException(status, [{"field": p.field, "message": p.message} for p in problems])


def refused(exc: SettingRefused, block: str | None = None) -> HTTPException:
    why = control.refused_setting(exc, block)
    return refuse(why.status, why.problems)


def manager_of(request: Request) -> RigManager:
    return request.app.state.manager


def config_path(request: Request) -> Path | None:
    """The config file the service was started with: the app's
    ``config_path`` (set by ``rigsync serve --config``), else the manager's."""
    given = getattr(request.app.state, "config_path", None)
    if given is not None:
        return Path(given)
    return manager_of(request).config_path


def base_dir(request: Request) -> Path:
    """Relative file names in a rig given over HTTP are relative to the config file."""
    path = config_path(request)
    return path.parent if path is not None else Path.cwd()


def data_root(request: Request) -> Path:
    """The folder a rig added over HTTP may name files in: the service's
    ``data_dir`` (relative to the config file's folder), else that folder."""
    given = manager_of(request).config.service.data_dir
    if given is None:
        return base_dir(request)
    return given if given.is_absolute() else base_dir(request) / given


def checked(rig: ManagedRig, block: str, values: dict[str, Any], request: Request) -> Any:
    """The rig's config with ``values`` merged into ``block``, checked as the file is."""
    try:
        return control.checked(rig, block, values, base_dir(request))
    except Refused as exc:
        raise refuse(exc.status, exc.problems) from None


def persisted(request: Request, write: Any, *args: Any) -> None:
    try:
        write(config_path(request), *args)
    except PersistError as exc:
        raise refuse(409, exc.problems) from None


def precheck(request: Request, persist: bool) -> None:
    if persist:
        try:
            check_persistable(config_path(request))
        except PersistError as exc:
            raise refuse(409, exc.problems) from None


def state_of(rig: ManagedRig) -> dict[str, Any]:
    return {"name": rig.name, "state": rig.state, "reason": rig.reason}


# -- start, stop, add, remove ---------------------------------------------------------


@router.post(
    "/rigs/{rig}/start", response_model=RigState, responses=START_STOP, summary="Start a rig"
)
def start(_: RequireToken, rig: RigDep) -> dict[str, Any]:
    """Starts a stopped (or failed) rig; a started rig is left as it is."""
    rig.start()
    return state_of(rig)


@router.post(
    "/rigs/{rig}/stop", response_model=RigState, responses=START_STOP, summary="Stop a rig"
)
def stop(_: RequireToken, rig: RigDep) -> dict[str, Any]:
    rig.stop()
    return state_of(rig)


@router.post(
    "/rigs",
    response_model=RigState,
    status_code=201,
    responses=errors(
        401,
        409,
        422,
        e409="a rig of that name runs, or persist=true with no config file to write",
        e422="the rig's config refused as the config file's would be, or a file it names "
        "lies outside the service's data folder (service.data_dir)",
    ),
    summary="Add a rig from one rig's config (as in the config file's rigs list)",
)
def add_rig(
    request: Request,
    manager: ManagerDep,
    _: RequireToken,
    body: Annotated[dict[str, Any], Body(examples=[{"kind": "sim", "name": "bench"}])],
    persist: Persist = False,
) -> dict[str, Any]:
    precheck(request, persist)
    path = config_path(request)
    new, problems, doc = validate_posted_rig(
        body, data_root(request), path.parent if path is not None else None
    )
    if problems:
        raise refuse(422, problems)
    assert new is not None
    if new.name in manager.rigs:
        raise refuse(
            409,
            [Problem("name", f"must be unique, got {new.name!r} (a rig of that name runs)")],
        )
    if persist:
        persisted(request, persist_added, doc)
    try:
        rig = manager.add(new)
    except KeyError:  # added by another request since the check
        raise refuse(409, [Problem("name", f"must be unique, got {new.name!r}")]) from None
    return state_of(rig)


@router.delete(
    "/rigs/{rig}", response_model=Removed, responses=SETTINGS, summary="Stop and remove a rig"
)
def remove_rig(
    request: Request, _: RequireToken, rig: RigDep, manager: ManagerDep, persist: Persist = False
) -> dict[str, Any]:
    precheck(request, persist)
    if persist:
        persisted(request, persist_removed, rig.name)
    try:
        manager.remove(rig.name)
    except KeyError:
        raise HTTPException(404, f"no rig named {rig.name!r}") from None
    return {"name": rig.name, "removed": True}


# -- live settings --------------------------------------------------------------------


def given(patch: BaseModel, block: str, exclude: set[str] | None = None) -> dict[str, Any]:
    """The settings a patch names; a null is refused (:func:`rigsync.rig.control.given`)."""
    try:
        return control.given(patch, block, exclude)
    except Refused as exc:
        raise refuse(exc.status, exc.problems) from None


def applied(
    request: Request,
    rig: ManagedRig,
    block: str,
    settings: dict[str, Any],
    persist: bool,
    apply: Callable[[], None],
) -> None:
    """Apply a live change to the devices (a refusal names the setting inside
    ``block``), then, on request, write ``settings`` to the config file."""
    base = block_base(rig.config, block)  # before the change makes the block explicit
    try:
        apply()
    except SettingRefused as exc:
        raise refused(exc, block) from None
    if persist and settings:
        persisted(request, persist_block, rig.name, block, settings, base)


def no_trigger(rig: ManagedRig) -> HTTPException:
    return refuse(409, [Problem("trigger", f"rig {rig.name!r} has no trigger")])


def camera_settings(rig: ManagedRig) -> dict[str, Any]:
    return {"rig": rig.name, "cameras": rig.camera_settings()}


def trigger_settings(rig: ManagedRig) -> dict[str, Any]:
    return {"rig": rig.name, **rig.trigger_settings()}


@router.get(
    "/rigs/{rig}/camera",
    response_model=CameraSettings,
    responses=errors(404, 422),
    summary="The cameras' settings as they report them (a read: no token where reading is open)",
)
def get_camera(rig: RigDep) -> dict[str, Any]:
    return camera_settings(rig)


@router.patch(
    "/rigs/{rig}/camera",
    response_model=CameraSettings,
    responses=ERRORS,
    summary="Change exposure, gain, auto gain or frame rate, live",
)
def patch_camera(
    request: Request, _: RequireToken, rig: RigDep, patch: CameraPatch, persist: Persist = False
) -> dict[str, Any]:
    values = given(patch, "cameras", exclude={"side"})
    if persist and patch.side != "both":
        raise refuse(
            409,
            [
                Problem(
                    "side",
                    "the config holds one setting for both cameras; expected both with "
                    f"persist=true, got {patch.side!r}",
                )
            ],
        )
    precheck(request, persist)
    new = checked(rig, "cameras", values, request)
    applied(
        request, rig, "cameras", values, persist, lambda: rig.apply_camera(values, patch.side, new)
    )
    return camera_settings(rig)


@router.get(
    "/rigs/{rig}/trigger",
    response_model=TriggerSettings,
    responses=errors(404, 409, 422),
    summary="The trigger's rate, pulse width and whether it runs",
)
def get_trigger(rig: RigDep) -> dict[str, Any]:
    if rig.config.trigger is None:
        raise no_trigger(rig)
    return trigger_settings(rig)


@router.patch(
    "/rigs/{rig}/trigger",
    response_model=TriggerSettings,
    responses=ERRORS,
    summary="Change the trigger's rate or pulse width, or hold and resume it, live",
)
def patch_trigger(
    request: Request, _: RequireToken, rig: RigDep, patch: TriggerPatch, persist: Persist = False
) -> dict[str, Any]:
    values = given(patch, "trigger")
    precheck(request, persist)
    settings = {k: v for k, v in values.items() if k != "running"}  # running is no config key
    if rig.config.trigger is None:
        raise no_trigger(rig)
    new = checked(rig, "trigger", settings, request)
    applied(request, rig, "trigger", settings, persist, lambda: rig.apply_trigger(values, new))
    return trigger_settings(rig)


BLOCKS = {  # block: (summary, an example body)
    "matcher": ("Change matcher parameters, from the next pair on", {"num_disparities": 96}),
    "scan": ("Change laser scan parameters, from the next pair on", {"range_max": 20.0}),
    "obstacles": ("Change obstacle detection, from the next pair on", {"min_samples": 12}),
    "odometry": (
        "Turn visual odometry on or off, or change its estimator (the pose starts again at zero)",
        {"enabled": True, "estimator": "pnp"},
    ),
}
"""The config blocks changed as a whole mapping, each by ``PATCH /rigs/{rig}/BLOCK``."""


def block_settings(rig: ManagedRig, block: str) -> dict[str, Any]:
    """What ``GET`` and ``PATCH /rigs/{rig}/BLOCK`` answer: the block as the rig runs it."""
    return {"rig": rig.name, "settings": getattr(rig.config, block).model_dump(mode="json")}


def _block_route(block: str) -> Callable[..., dict[str, Any]]:
    """The ``PATCH`` handler of one config block: its keys merged into the
    rig's config, checked as the file is, applied from the next pair on."""

    body = Body(
        description="keys of the config's block, as in the file; others stay as they are",
        examples=[BLOCKS[block][1]],
    )

    def patch_block(
        request: Request,
        _: RequireToken,
        rig: RigDep,
        values: dict[str, Any],  # annotated below, with this block's body
        persist: Persist = False,
    ) -> dict[str, Any]:
        precheck(request, persist)
        if not values:  # nothing to change: the settings as they are, the rig untouched
            return block_settings(rig, block)
        base = block_base(rig.config, block)  # before the change
        new = checked(rig, block, values, request)
        rig.set_block(block, new)
        if persist:
            persisted(request, persist_block, rig.name, block, values, base)
        return block_settings(rig, block)

    # the annotation as an object: a string (this module's future import)
    # would be evaluated in the module's namespace, where ``body`` is not
    patch_block.__annotations__["values"] = Annotated[dict[str, Any], body]
    patch_block.__name__ = f"patch_{block}"
    return patch_block


def _block_reader(block: str) -> Callable[..., dict[str, Any]]:
    def get_block(rig: RigDep) -> dict[str, Any]:
        return block_settings(rig, block)

    get_block.__name__ = f"get_{block}"
    return get_block


for _block in ("matcher", "scan", "obstacles"):  # GET /rigs/{rig}/odometry is its status
    router.add_api_route(
        f"/rigs/{{rig}}/{_block}",
        _block_reader(_block),
        methods=["GET"],
        response_model=BlockSettings,
        responses=errors(404, 422),
        summary=f"The {_block} settings the rig runs with",
        name=f"get_{_block}",
    )

for _block, (_summary, _) in BLOCKS.items():
    router.add_api_route(
        f"/rigs/{{rig}}/{_block}",
        _block_route(_block),
        methods=["PATCH"],
        response_model=BlockSettings,
        responses=SETTINGS,
        summary=_summary,
        name=f"patch_{_block}",
    )


# -- calibration ----------------------------------------------------------------------

YAML_TYPE = "application/yaml"


def _current_calibration(rig: ManagedRig) -> Any:
    if rig.calibration is not None:
        return rig.calibration
    raise HTTPException(
        409, f"rig {rig.name!r} has no calibration loaded (state: {rig.state}); start it first"
    )


@router.get(
    "/rigs/{rig}/calibration",
    summary="The rig's calibration in rigsync's YAML (as rigsync calibration export writes it)",
    response_class=Response,
    responses={
        **ok_body("rigsync's calibration YAML", {YAML_TYPE: TEXT}),
        **errors(404, 409, 422, e409="the rig has no calibration loaded (start it first)"),
    },
)
def get_calibration(rig: RigDep) -> Response:
    calib = _current_calibration(rig)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "calibration.yaml"
        save_calibration(path, calib)
        text = path.read_text(encoding="utf-8")
    return Response(text, media_type=YAML_TYPE)


SUFFIXES = {"yaml": ".yaml", "yml": ".yml", "xml": ".xml", "conf": ".conf"}


def _stored_path(request: Request, rig: ManagedRig) -> Path:
    """Where an uploaded calibration is kept: beside the config file, else in
    the service's state folder (beside its token)."""
    path = config_path(request)
    if path is not None:
        folder = path.parent
    else:
        from ..auth import token_file

        folder = token_file().parent
    return folder / f"{rig.name}.calibration.yaml"


@router.put(
    "/rigs/{rig}/calibration",
    response_model=CalibrationStored,
    responses={**errors(400, 413), **ERRORS},
    summary="Replace the rig's calibration; the rig switches maps between two pairs",
    openapi_extra={
        "requestBody": {
            "content": {"application/octet-stream": {}, YAML_TYPE: {}},
            "description": "one calibration file in any format rigsync reads "
            "(rigsync YAML, OpenCV FileStorage with M1..T, a ZED .conf)",
        }
    },
)
@upload
async def put_calibration(
    request: Request,
    _: RequireToken,
    rig: RigDep,
    format: Annotated[
        Literal["yaml", "yml", "xml", "conf"],
        Query(description="the file's type, by its usual extension"),
    ] = "yaml",
    persist: Persist = False,
) -> dict[str, Any]:
    precheck(request, persist)
    data = await read_limited(request)
    size = rig.config.image_size
    with tempfile.TemporaryDirectory() as tmp:
        upload = Path(tmp) / f"upload{SUFFIXES[format]}"
        upload.write_bytes(data)
        try:
            calib = load_any(upload, image_size=size)
        except CalibrationFileError as exc:
            where = f"calibration.{exc.key}" if exc.key else "calibration"
            message = str(exc).removeprefix(f"{exc.path}: ").removeprefix(f"{exc.key}: ")
            raise refuse(422, [Problem(where, message.replace(str(upload), "body"))]) from None
        except ValueError as exc:
            message = str(exc).replace(str(upload), "body")
            raise refuse(422, [Problem("calibration", message)]) from None
    if tuple(calib.image_size) != tuple(size):
        raise refuse(
            422,
            [
                Problem(
                    "calibration.image_size",
                    f"must be the rig's {size[0]}x{size[1]}, got "
                    f"{calib.image_size[0]}x{calib.image_size[1]}",
                )
            ],
        )
    stored = _stored_path(request, rig)
    try:
        stored.parent.mkdir(parents=True, exist_ok=True)
        save_calibration(stored, calib)  # atomic: temp file, fsync, rename
    except OSError as exc:
        raise refuse(503, [Problem("calibration", f"cannot store it: {exc}")]) from None
    rig.set_calibration(calib, uploaded=True)
    if persist:
        persisted(request, persist_key, rig.name, "calibration", stored.name)
    return {
        "rig": rig.name,
        "image_size": tuple(calib.image_size),
        "baseline_m": float(np.linalg.norm(calib.T)),
        "stored": str(stored),
    }


_views_lock = threading.Lock()


def _board(req: BoardRequest) -> BoardSpec:
    try:
        return BoardSpec.parse(req.board, req.square_m)
    except ValueError as exc:
        raise refuse(422, [Problem("board", str(exc))]) from None


def _coverage(rig: ManagedRig) -> Coverage:
    cover = Coverage(rig.config.image_size)
    for view in rig.calibration_views:
        cover.add(view.left)
    return cover


@router.post(
    "/rigs/{rig}/calibration/views",
    response_model=ViewsResult,
    responses=SETTINGS,
    summary="Keep the newest pair as a board view for guided calibration",
)
def add_view(_: RequireToken, rig: RigDep, req: BoardRequest | None = None) -> dict[str, Any]:
    req = req or BoardRequest()
    board = _board(req)
    latest = rig.latest
    if latest is None:
        raise refuse(409, [Problem("rig", f"rig {rig.name!r} has no pair yet ({rig.state})")])
    with _views_lock:
        cover = _coverage(rig)
        reason = None
        dl = detect(latest.left_raw, board)
        dr = detect(latest.right_raw, board) if dl.found else None
        if not dl.found:
            reason = f"left: no {req.board} board found"
        elif dr is None or not dr.found:
            reason = f"right: no {req.board} board found"
        elif dl.corners is None or dr.corners is None or not cover.add(dl.corners):
            reason = "too like a view already kept; move the board"
        else:
            rig.calibration_views.append(
                ViewPair(f"{rig.name}-seq{latest.seq}", dl.corners, dr.corners)
            )
        views = len(rig.calibration_views)
    return {
        "rig": rig.name,
        "kept": reason is None,
        "reason": reason,
        "seq": latest.seq,
        "views": views,
        "missing": cover.missing(),
        "hint": cover.hint() if cover.signatures else None,
    }


MIN_VIEWS = 6


@router.post(
    "/rigs/{rig}/calibration/solve",
    response_model=SolveResult,
    responses=ERRORS,
    summary="Solve a stereo calibration from the kept views",
)
def solve(
    request: Request, _: RequireToken, rig: RigDep, req: SolveRequest, persist: Persist = False
) -> dict[str, Any]:
    precheck(request, persist)
    board = _board(req)
    views = list(rig.calibration_views)
    if len(views) < MIN_VIEWS:
        raise refuse(
            422,
            [
                Problem(
                    "views",
                    f"expected at least {MIN_VIEWS} kept views (POST /rigs/{rig.name}"
                    f"/calibration/views), got {len(views)}",
                )
            ],
        )
    try:
        calib, report = run_calibration(
            views, board, rig.config.image_size, model=req.model, pairs_found=len(views)
        )
        check_geometry(calib)  # before it is stored, or the rig's is replaced
    except ValueError as exc:
        raise refuse(422, [Problem("views", str(exc))]) from None
    if req.apply:
        stored = _stored_path(request, rig)
        try:
            stored.parent.mkdir(parents=True, exist_ok=True)
            save_calibration(stored, calib)
        except OSError as exc:
            raise refuse(503, [Problem("calibration", f"cannot store it: {exc}")]) from None
        rig.set_calibration(calib, uploaded=True)
        if persist:
            persisted(request, persist_key, rig.name, "calibration", stored.name)
    return {"rig": rig.name, "applied": req.apply, "report": _plain(report.as_dict())}


def _plain(value: Any) -> Any:
    """JSON values: numpy numbers as Python's, NaN and infinities as null."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value if value is None or isinstance(value, str | int | float | bool) else str(value)


# -- odometry -------------------------------------------------------------------------


class RotationInput(BaseModel):
    """The left camera's orientation relative to its first pose, as an IMU
    gives it (in the first left camera's optical frame): a unit ``quaternion``
    ``[x, y, z, w]`` or a 3x3 rotation ``matrix`` (rows), not both."""

    model_config = ConfigDict(extra="forbid")

    quaternion: list[float] | None = Field(None, description="[x, y, z, w], norm 1 within 1e-3")
    matrix: list[list[float]] | None = Field(None, description="3 rows of 3, orthonormal, det +1")


class RotationTaken(BaseModel):
    rig: str
    estimator: str
    used: bool = Field(description="whether the rig's estimator uses it (ome3 only)")
    quaternion: list[float] = Field(description="what was taken, [x, y, z, w]")
    rotations: int = Field(description="rotations received since the odometry started")


class OdometryReset(BaseModel):
    rig: str
    manual_resets: int
    processed: int


ODOMETRY_ERRORS = errors(
    401, 404, 409, 422, e409="the rig runs no odometry (odometry.enabled: false)"
)


@router.post(
    "/rigs/{rig}/odometry/reset",
    response_model=OdometryReset,
    responses=ODOMETRY_ERRORS,
    summary="Start the odometry again: the next tracked pair is the new origin",
)
def odometry_reset(_: RequireToken, rig: RigDep) -> dict[str, Any]:
    worker = odometry_of(rig)
    worker.reset()
    return {"rig": rig.name, "manual_resets": worker.manual_resets, "processed": worker.processed}


@router.put(
    "/rigs/{rig}/odometry/rotation",
    response_model=RotationTaken,
    responses=ODOMETRY_ERRORS,
    summary="The rotation input (an IMU's): used by the ome3 estimator from the next pair on",
)
def odometry_rotation(
    _: RequireToken,
    rig: RigDep,
    body: Annotated[RotationInput, Body(examples=[{"quaternion": [0.0, 0.0, 0.0, 1.0]}])],
) -> dict[str, Any]:
    """The orientation is held until the next one comes: each tracked pair
    uses the newest given, so an IMU should send one per pair or faster."""
    given = [k for k in ("quaternion", "matrix") if getattr(body, k) is not None]
    if len(given) != 1:
        raise refuse(
            422,
            [
                Problem(
                    "quaternion",
                    "expected exactly one of quaternion [x, y, z, w] or matrix (3x3), "
                    f"got {' and '.join(given) or 'neither'}",
                )
            ],
        )
    try:
        if body.quaternion is not None:
            R = rotation_from_quaternion(body.quaternion)
        else:
            R = checked_matrix(body.matrix)
    except ValueError as exc:
        name, _sep, message = str(exc).partition(": ")
        raise refuse(422, [Problem(name, message)]) from None
    worker = odometry_of(rig)
    worker.set_rotation(R)
    return {
        "rig": rig.name,
        "estimator": worker.config.estimator,
        "used": worker.config.estimator == "ome3",
        "quaternion": [float(v) for v in quaternion_xyzw(R)],
        "rotations": worker.rotations,
    }
