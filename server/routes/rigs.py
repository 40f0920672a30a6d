"""The rigs: their states, and one rig's health, sync counters and timing."""

from __future__ import annotations

from fastapi import APIRouter
from rigsync.depth.pipeline import Pipeline
from rigsync.rig.books import pairing_books
from rigsync.rig.managed import ManagedRig
from rigsync.rig.remote import RemoteRig

from ..api_models import RigDetail, RigSummary
from .deps import ManagerDep, RigDep, errors

router = APIRouter(prefix="/rigs", tags=["rigs"])


def summary(rig: ManagedRig) -> dict[str, object]:
    snapshot = rig.agent_snapshot() if isinstance(rig, RemoteRig) else None
    return {
        "name": rig.name,
        "kind": rig.config.kind,
        "state": rig.state,
        "reason": rig.reason,
        "pairs": snapshot["pairing"]["pairs"] if snapshot else pairing_books(rig).pairs,
        "fps": rig.output_fps(),
        "error": rig.error,
    }


def calibration(rig: ManagedRig) -> dict[str, object]:
    pipeline = rig.pipeline
    if not isinstance(pipeline, Pipeline) or pipeline.rectifier is None:
        return {}  # no pipeline yet, or one without intrinsics (a panoramic pair)
    r = pipeline.rect
    return {
        "fx_px": r.fx,
        "fy_px": r.fy,
        "cx_px": r.cx,
        "cy_px": r.cy,
        "baseline_m": r.baseline_m,
        "source": rig.calibration_source(),
    }


@router.get("", response_model=list[RigSummary], summary="All rigs")
def list_rigs(manager: ManagerDep) -> list[dict[str, object]]:
    return [summary(rig) for rig in manager.rigs.values()]


@router.get(
    "/{rig}",
    response_model=RigDetail,
    responses=errors(404, 422),
    summary="One rig: health, sync, timing",
)
def rig_detail(rig: RigDep) -> dict[str, object]:
    latest = rig.latest
    return {
        **summary(rig),
        "image_size": rig.config.image_size,
        "roi": rig.config.roi,
        "calibration": calibration(rig),
        "health": rig.runtime.snapshot() if rig.runtime is not None else None,
        "latency_ms": rig.latency_summary(),
        "stage_ms": rig.stage_summary(),
        "last_seq": latest.seq if latest else None,
        "last_age_s": latest.age_s() if latest else None,
        "valid_fraction": latest.result.valid_fraction if latest else None,
        "blind": rig.blind,
        "rectification_error_px": (
            rig.rectification.error_px if rig.rectification is not None else None
        ),
        "autorect": rig.autorect_status(),
        "odometry": rig.odometry_status(),
        "sinks": rig.sink_status(),
    }
