"""The service itself: where to look and whether everything runs."""

from __future__ import annotations

import time

from fastapi import APIRouter, Request
from rigsync.drivers.version import version

from ..api_models import Health, Index
from .deps import ManagerDep

router = APIRouter(tags=["service"])


@router.get("/", response_model=Index, summary="Where to look")
def index(request: Request, manager: ManagerDep) -> Index:
    base = str(request.base_url).rstrip("/")
    links = {"health": f"{base}/health", "rigs": f"{base}/rigs", "docs": f"{base}/docs"}
    for name in manager.rigs:
        links[f"{name}.scans"] = f"{base}/rigs/{name}/scans/latest"
        links[f"{name}.depth"] = f"{base}/rigs/{name}/depth/latest"
    return Index(service="rigsync", version=version(), links=links)


@router.get("/health", response_model=Health, summary="Service and rig states")
def health(manager: ManagerDep) -> Health:
    states = {name: rig.state for name, rig in manager.rigs.items()}
    ok = all(s == "running" for s in states.values())
    return Health(
        status="ok" if ok else "degraded",
        version=version(),
        uptime_s=time.monotonic() - manager.started_at,
        rigs=states,
    )
