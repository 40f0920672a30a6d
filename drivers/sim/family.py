"""The sim rig family: a simulated world, its cameras and (mostly) a trigger.

What ``rigsync serve`` runs with no hardware: two uEye-like cameras on the
sim channel named after the rig, exposed by the simulated trigger on
``sim://<rig>`` and paired by trigger sequence, as the uEye pair is;
``sim.sync`` gives the other shapes a rig can have (see :class:`SimFamily`). The
calibration is the file the config names or, by default, the world's exact
geometry, so depth can be checked against the known scene. With
``sim.motion`` the rig moves along a scripted path through a room; its
ground truth stays on the world (``SimWorld.get(name).true_pose_of(seq)``),
out of the parts the rig runs on.
"""

from __future__ import annotations

from typing import Any, ClassVar

from ..base import DeviceConfigError, Trigger, TriggerPulse
from ..clock import REAL, Clock
from ..families import (
    CalibrationSource,
    RigParts,
    open_camera,
    open_configured_trigger,
    open_trigger,
    register_family,
)
from .config import SimRigFields
from .devices import SimCamera, SimStereoCamera, SimWorld, _Job

EXACT = "exact (simulated rig)"


class SimFamily:
    """Builds ``kind: sim`` rigs from a config with ``name``, ``cameras``
    (the shared camera settings), ``trigger``, ``sim`` and ``calibration``.

    ``sim.sync`` chooses the rig's shape: ``trigger`` (two cameras, the
    trigger's pulses paired by sequence), ``frame_counter`` (the trigger
    fires both cameras, pairing by their frame numbers), ``free_run`` (two
    cameras on their own timers, no trigger; the ``trigger`` block is not
    needed) or ``side_by_side`` (one device, both views in one frame)."""

    kinds = ("sim",)
    config_models: ClassVar = {"sim": SimRigFields}

    def build(self, config: Any, clock: Clock = REAL) -> RigParts:
        """The parts of a sim rig, its world on ``clock`` (simulated time in tests)."""
        name = config.name
        cams = config.cameras
        sync = config.sim.sync
        trigger_cfg = config.trigger
        trigger = None
        if sync != "free_run":
            if trigger_cfg is None:
                raise DeviceConfigError(
                    name,
                    f"trigger: a sim rig with sim.sync {sync!r} needs its simulated trigger "
                    "(sim://), got none",
                )
            port = trigger_cfg.port
            channel = port.split("://", 1)[1] if port.startswith("sim://") else None
            if channel not in (None, "", name):
                raise DeviceConfigError(
                    name,
                    f"trigger.port: a sim trigger must be this rig's channel (sim://{name}), "
                    f"got {port!r}",
                )
        size = (cams.width, cams.height)
        world = SimWorld.create(name, config.sim, *size, clock=clock)
        common = dict(channel=name, fps=cams.fps, exposure_ms=cams.exposure_ms, gain=cams.gain)
        if sync != "free_run":
            try:
                trigger = self._trigger(name, trigger_cfg, world)
            except BaseException:
                SimWorld.remove(name, world)  # nothing else holds it yet
                raise
        if config.calibration is not None:
            calibration = CalibrationSource.file(config.calibration, size)
        else:
            calibration = CalibrationSource.exact(world.geometry, size, EXACT)
        latency = cams.exposure_ms + SimCamera.READOUT_MS + SimCamera.TRANSFER_MS
        parts: dict[str, Any] = dict(
            name=name,
            kind="sim",
            pairing=sync,
            calibration=calibration,
            trigger=trigger,
            cleanup=lambda: SimWorld.remove(name, world),
            clock=clock,
        )
        if sync == "side_by_side":
            stereo = SimStereoCamera(f"{name}.stereo", auto_gain=cams.auto_gain, **common)
            return RigParts(**parts, stereo=stereo, nominal_latency_ms={"stereo": latency})
        free = {"free_run": True} if sync == "free_run" else {}
        left = open_camera(
            "sim", f"{name}.left", side="left", auto_gain=cams.auto_gain, **common, **free
        )
        right = open_camera("sim", f"{name}.right", side="right", auto_gain=False, **common, **free)
        rate = trigger.rate_hz if trigger is not None else cams.fps
        params = {"fps": rate} if sync in ("frame_counter", "free_run") else {}
        return RigParts(
            **parts,
            left=left,
            right=right,
            nominal_latency_ms={"left": latency, "right": latency},
            pairing_params=params,
        )

    @staticmethod
    def _trigger(name: str, cfg: Any, world: SimWorld) -> Trigger:
        """The simulated trigger on the rig's channel, or a real trigger (a
        board on a serial port, the firmware in simavr) whose reported pulses
        expose the simulated cameras."""
        if cfg.port.startswith("sim://"):
            return open_trigger(f"sim://{name}", rate_hz=cfg.rate_hz, width_us=cfg.width_us)
        trigger = open_configured_trigger(cfg)
        add_listener = getattr(trigger, "add_listener", None)
        if add_listener is None:
            raise DeviceConfigError(
                name,
                f"trigger.port: {cfg.port!r} ({type(trigger).__name__}) reports no pulses as "
                "they happen, so it cannot expose the simulated cameras",
            )
        add_listener(PulseExposer(world, trigger))
        return trigger


class PulseExposer:
    """Exposes a sim world's cameras once for every pulse a real trigger reports.

    The pulse's sequence number is the trigger number burnt into the images,
    its host time the exposure's start; scene time advances a period per
    pulse from the first one (a board reset that restarts the count restarts
    the scene's clock too, never running it backwards). The sim's
    ``trigger_silent`` fault is the real trigger's to produce here."""

    def __init__(self, world: SimWorld, trigger: Trigger) -> None:
        self.world = world
        self.trigger = trigger
        self._origin: tuple[int, float] | None = None  # (seq, scene time) of the reference
        self._last_seq: int | None = None

    def __call__(self, pulse: TriggerPulse) -> None:
        rate = self.trigger.rate_hz
        if self._origin is None or self._last_seq is None or pulse.seq <= self._last_seq:
            start = 0.0 if self._last_seq is None else self.world.scene_t + 1.0 / rate
            self._origin = (pulse.seq, start)
        self._last_seq = pulse.seq
        seq0, t0 = self._origin
        self.world.fire(_Job(pulse.seq, pulse.host_ts_ns, t0 + (pulse.seq - seq0) / rate))


FAMILY = SimFamily()
register_family(FAMILY)
