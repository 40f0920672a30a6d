"""``kind: toy``: two free-running cameras of rigsync's simulated world at a
baseline of the config's choosing, paired on host time.

A family is a config model (its ``kind`` literal, its ``cameras`` block, its
per-kind knowledge as class variables) and a ``build`` that turns a validated
config into :class:`~rigsync.drivers.families.RigParts`, opening nothing."""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field
from rigsync.drivers.config import RigFields
from rigsync.drivers.families import CalibrationSource, RigParts
from rigsync.drivers.sim import SimCamera, SimConfig, SimWorld


class ToyCameras(BaseModel):
    model_config = ConfigDict(extra="forbid")

    width: Annotated[int, Field(ge=64, le=2048)] = 640
    height: Annotated[int, Field(ge=64, le=2048)] = 400
    fps: Annotated[float, Field(gt=0.0, le=60.0)] = 10.0
    baseline_m: Annotated[float, Field(gt=0.0, le=2.0)] = 0.12


class ToyFields(RigFields):
    """What a ``kind: toy`` rig adds to the common fields."""

    kind: Literal["toy"]
    cameras: ToyCameras = Field(default_factory=ToyCameras)
    # per-kind knowledge: the matcher a partial matcher: block starts from
    # (a preset of rigsync's, or values of the family's own) and the ROI
    MATCHER_PRESET: ClassVar[Any] = {"algorithm": "sgbm", "num_disparities": 48, "block_size": 7}
    DEFAULT_ROI: ClassVar[bool] = False


class ToyFamily:
    kinds = ("toy",)
    config_models: ClassVar = {"toy": ToyFields}

    def build(self, config: Any) -> RigParts:
        name, cams = config.name, config.cameras
        world = SimWorld.create(
            name, SimConfig(baseline_m=cams.baseline_m), cams.width, cams.height
        )
        size = (cams.width, cams.height)
        common = dict(channel=name, fps=cams.fps, free_run=True)
        return RigParts(
            name=name,
            kind="toy",
            pairing="free_run",
            calibration=(
                CalibrationSource.file(config.calibration, size)
                if config.calibration is not None
                else CalibrationSource.exact(world.geometry, size, "exact (toy world)")
            ),
            left=SimCamera(f"{name}.left", side="left", **common),
            right=SimCamera(f"{name}.right", side="right", **common),
            nominal_latency_ms={"left": 5.0, "right": 5.0},
            pairing_params={"fps": cams.fps},
            cleanup=lambda: SimWorld.remove(name, world),
        )
