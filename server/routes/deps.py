"""What the routes share: finding the rig named in the path, its newest result,
and the headers that say which pair a response comes from.

The dependencies are ``async``: they only look things up, and a plain ``def``
dependency costs a hop through the thread pool on every request."""

from __future__ import annotations

from typing import Annotated

import cv2
import numpy as np
from fastapi import Depends, HTTPException, Path, Request
from fastapi.responses import Response

from ..manager import Latest, ManagedRig, RigManager


async def get_manager(request: Request) -> RigManager:
    return request.app.state.manager


ManagerDep = Annotated[RigManager, Depends(get_manager)]


async def get_rig(
    manager: ManagerDep, rig: Annotated[str, Path(description="rig name")]
) -> ManagedRig:
    """The rig named in the path, or 404 naming the rigs there are."""
    found = manager.get(rig)
    if found is None:
        names = ", ".join(manager.rigs) or "none"
        raise HTTPException(404, f"no rig named {rig!r} (rigs: {names})")
    return found


RigDep = Annotated[ManagedRig, Depends(get_rig)]


async def need_latest(rig: RigDep) -> Latest:
    """The rig's newest result, or 503 (retry shortly) while it has none."""
    latest = rig.latest
    if latest is None:
        raise HTTPException(
            503,
            f"rig {rig.name!r} has no processed pair yet (state: {rig.state})",
            headers={"Retry-After": "1"},
        )
    return latest


LatestDep = Annotated[Latest, Depends(need_latest)]


def pair_headers(latest: Latest, rig: ManagedRig) -> dict[str, str]:
    """The trigger sequence and stamp of the pair, and how old it is."""
    return {
        "X-Rigsync-Seq": str(latest.seq),
        "X-Rigsync-Stamp-Ns": str(latest.stamp_ns),
        "X-Rigsync-Age-Ms": f"{latest.age_s() * 1e3:.1f}",
        "X-Rigsync-Stale": "true" if rig.is_stale(latest) else "false",
        "Cache-Control": "no-store",
    }


def png(image: np.ndarray, latest: Latest, rig: ManagedRig) -> Response:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise HTTPException(500, "PNG encoding failed")
    return Response(buf.tobytes(), media_type="image/png", headers=pair_headers(latest, rig))
