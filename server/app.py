"""The HTTP service: rigs, their health, and their newest depth and scans."""

import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from importlib import metadata
from typing import Annotated, Literal

import cv2
import numpy as np
from fastapi import Depends, FastAPI, HTTPException, Path, Query, Request
from fastapi.responses import Response
from rigsync.depth.depth import to_millimetres

from .api_models import Health, RigDetail, RigSummary, Scans
from .config import ConfigFile, default_config
from .manager import Latest, ManagedRig, RigManager


def version() -> str:
    try:
        return metadata.version("rigsync")
    except metadata.PackageNotFoundError:
        return "0+unknown"


def get_rig(request: Request, rig: Annotated[str, Path(description="rig name")]) -> ManagedRig:
    """The rig named in the path, or 404 naming the rigs there are."""
    found = request.app.state.manager.get(rig)
    if found is None:
        names = ", ".join(request.app.state.manager.rigs) or "none"
        raise HTTPException(404, f"no rig named {rig!r} (rigs: {names})")
    return found


RigDep = Annotated[ManagedRig, Depends(get_rig)]


def create_app(config: ConfigFile | None = None) -> FastAPI:
    """The app for ``config`` (default: the built-in simulated rig); rigs start
    with the app and stop with it."""
    manager = RigManager(config or default_config())

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        manager.start()
        try:
            yield
        finally:
            manager.stop()

    app = FastAPI(
        title="rigsync",
        version=version(),
        summary="Stereo rigs in the loop: sync, depth and laser scans over HTTP.",
        lifespan=lifespan,
    )
    app.state.manager = manager

    def need_latest(rig: ManagedRig) -> Latest:
        latest = rig.latest
        if latest is None:
            raise HTTPException(
                503,
                f"rig {rig.name!r} has no processed pair yet (state: {rig.state})",
                headers={"Retry-After": "1"},
            )
        return latest

    def summary(rig: ManagedRig) -> dict[str, object]:
        pairs = rig.runtime.pairer.stats.pairs if rig.runtime is not None else 0
        return {
            "name": rig.name,
            "kind": rig.config.kind,
            "state": rig.state,
            "pairs": pairs,
            "fps": rig.output_fps(),
            "error": rig.error,
        }

    def png(image: np.ndarray, latest: Latest) -> Response:
        ok, buf = cv2.imencode(".png", image)
        if not ok:
            raise HTTPException(500, "PNG encoding failed")
        return Response(
            buf.tobytes(),
            media_type="image/png",
            headers={
                "X-Rigsync-Seq": str(latest.seq),
                "X-Rigsync-Stamp-Ns": str(latest.stamp_ns),
                "Cache-Control": "no-store",
            },
        )

    @app.get("/", summary="Where to look")
    def index(request: Request) -> dict[str, object]:
        base = str(request.base_url).rstrip("/")
        names = list(request.app.state.manager.rigs)
        links = {"health": f"{base}/health", "rigs": f"{base}/rigs", "docs": f"{base}/docs"}
        for name in names:
            links[f"{name}.scans"] = f"{base}/rigs/{name}/scans/latest"
            links[f"{name}.depth"] = f"{base}/rigs/{name}/depth/latest"
        return {"service": "rigsync", "version": version(), "links": links}

    @app.get("/health", response_model=Health, summary="Service and rig states")
    def health(request: Request) -> dict[str, object]:
        m: RigManager = request.app.state.manager
        states = {name: rig.state for name, rig in m.rigs.items()}
        ok = all(s == "running" for s in states.values())
        return {
            "status": "ok" if ok else "degraded",
            "version": version(),
            "uptime_s": time.monotonic() - m.started_at,
            "rigs": states,
        }

    @app.get("/rigs", response_model=list[RigSummary], summary="All rigs")
    def list_rigs(request: Request) -> list[dict[str, object]]:
        return [summary(rig) for rig in request.app.state.manager.rigs.values()]

    @app.get("/rigs/{rig}", response_model=RigDetail, summary="One rig: health, sync, timing")
    def rig_detail(rig: RigDep) -> dict[str, object]:
        latest = rig.latest
        calib: dict[str, object] = {}
        if rig.pipeline is not None and rig.pipeline.rectifier is not None:
            r = rig.pipeline.rect
            calib = {
                "fx_px": r.fx,
                "fy_px": r.fy,
                "cx_px": r.cx,
                "cy_px": r.cy,
                "baseline_m": r.baseline_m,
                "source": str(
                    rig.config.calibration
                    or rig.pipeline.rectifier.calibration.meta.get("source", "")
                ),
            }
        return {
            **summary(rig),
            "image_size": rig.config.image_size,
            "roi": rig.config.roi,
            "calibration": calib,
            "health": rig.runtime.snapshot() if rig.runtime is not None else None,
            "latency_ms": rig.latency_summary(),
            "stage_ms": rig.stage_summary(),
            "last_seq": latest.seq if latest else None,
            "valid_fraction": latest.result.valid_fraction if latest else None,
            "rectification_error_px": (
                rig.rectification.error_px if rig.rectification is not None else None
            ),
        }

    @app.get(
        "/rigs/{rig}/scans/latest",
        response_model=Scans,
        summary="Newest horizontal and vertical laser scans",
    )
    def scans(rig: RigDep) -> dict[str, object]:
        latest = need_latest(rig)
        return {
            "horizontal": latest.result.horizontal.to_dict(),
            "vertical": latest.result.vertical.to_dict(),
        }

    @app.get("/rigs/{rig}/obstacles/latest", summary="Obstacles and the avoidance hint")
    def obstacles(rig: RigDep) -> dict[str, object]:
        """With ``obstacles: {enabled: true}`` the rig's obstacle thread result
        (obstacles that persisted ``persist_frames`` pairs, stable ids);
        otherwise the newest pair is clustered on request, unfiltered."""
        report = rig.obstacles
        if report is None:
            report = rig.detect_obstacles(need_latest(rig))
        nearest = report.obstacles[0] if report.obstacles else None
        sec, nsec = divmod(report.stamp_ns, 1_000_000_000)
        return {
            "seq": report.seq,
            "stamp": {"sec": sec, "nanosec": nsec},
            "persisted": report.persisted,
            "nearest": None
            if nearest is None
            else {
                "range_m": nearest.range_m,
                "bearing_deg": nearest.bearing_deg,
                "elevation_deg": nearest.elevation_deg,
            },
            "obstacles": [o.to_dict() for o in report.obstacles],
            "avoidance": report.avoidance,
        }

    @app.get(
        "/rigs/{rig}/depth/latest",
        summary="Newest depth image: 16-bit PNG, millimetres, 0 = no data",
        response_class=Response,
        responses={200: {"content": {"image/png": {}}}},
    )
    def depth(rig: RigDep) -> Response:
        latest = need_latest(rig)
        return png(to_millimetres(latest.result.depth), latest)

    @app.get(
        "/rigs/{rig}/images/{side}/latest",
        summary="Newest camera image: 8-bit PNG",
        response_class=Response,
        responses={200: {"content": {"image/png": {}}}},
    )
    def image(
        rig: RigDep,
        side: Annotated[
            Literal["left", "right", "pair"],
            Path(description="left, right, or pair: both views of one trigger side by side"),
        ],
        rectified: Annotated[bool, Query(description="rectified instead of raw")] = False,
    ) -> Response:
        latest = need_latest(rig)
        if rectified:
            left, right = latest.result.rectified()
        else:
            left, right = latest.left_raw, latest.right_raw
        img = {"left": left, "right": right}.get(side)
        return png(np.hstack([left, right]) if img is None else img, latest)

    return app
