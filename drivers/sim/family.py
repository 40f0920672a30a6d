"""The sim rig family: a simulated world, two triggered cameras and a trigger.

What ``rigsync serve`` runs with no hardware: two uEye-like cameras on the
sim channel named after the rig, exposed by the simulated trigger on
``sim://<rig>`` and paired by trigger sequence, as the uEye pair is. The
calibration is the file the config names or, by default, the world's exact
geometry, so depth can be checked against the known scene.
"""

from __future__ import annotations

from typing import Any

from ..base import DeviceConfigError
from ..families import CalibrationSource, RigParts, register_family
from ..registry import open_camera, open_trigger
from .devices import SimCamera, SimWorld

EXACT = "exact (simulated rig)"


class SimFamily:
    """Builds ``kind: sim`` rigs from a config with ``name``, ``cameras``
    (the shared camera settings), ``trigger``, ``sim`` and ``calibration``."""

    kinds = ("sim",)

    def build(self, config: Any) -> RigParts:
        name = config.name
        cams = config.cameras
        trigger_cfg = config.trigger
        if trigger_cfg is None:
            raise DeviceConfigError(
                name, "trigger: a sim rig needs its simulated trigger (sim://), got none"
            )
        channel = trigger_cfg.port.split("://", 1)[1] if "://" in trigger_cfg.port else None
        if not trigger_cfg.port.startswith("sim://") or channel not in ("", name):
            raise DeviceConfigError(
                name,
                f"trigger.port: must be sim:// (this rig's channel, sim://{name}), "
                f"got {trigger_cfg.port!r}",
            )
        size = (cams.width, cams.height)
        world = SimWorld.create(name, config.sim, *size)
        common = dict(channel=name, fps=cams.fps, exposure_ms=cams.exposure_ms, gain=cams.gain)
        left = open_camera("sim", f"{name}.left", side="left", auto_gain=cams.auto_gain, **common)
        right = open_camera("sim", f"{name}.right", side="right", auto_gain=False, **common)
        trigger = open_trigger(
            f"sim://{name}", rate_hz=trigger_cfg.rate_hz, width_us=trigger_cfg.width_us
        )
        if config.calibration is not None:
            calibration = CalibrationSource.file(config.calibration, size)
        else:
            calibration = CalibrationSource.exact(world.geometry, size, EXACT)
        latency = cams.exposure_ms + SimCamera.READOUT_MS + SimCamera.TRANSFER_MS
        return RigParts(
            name=name,
            kind="sim",
            pairing="trigger",
            calibration=calibration,
            nominal_latency_ms={"left": latency, "right": latency},
            left=left,
            right=right,
            trigger=trigger,
            cleanup=lambda: SimWorld.remove(name, world),
        )


FAMILY = SimFamily()
register_family(FAMILY)
