"""The ``sim:`` block of a rig config: the scene the simulated cameras see and
the faults they inject. Defaults describe the UAV rig's test scene."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated, Any, ClassVar, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from ..config import Mirroring, RigFields, SimCameras, TriggerConfig, Views

Probability = Annotated[float, Field(ge=0.0, le=1.0)]
Interval = tuple[float, float]


def _check_interval(name: str, value: Interval) -> None:
    if not value[0] < value[1]:
        raise ValueError(f"{name} must be [low, high] with low < high, got {list(value)}")


class BoxConfig(BaseModel):
    """An axis-aligned box in the left camera's optical frame (x right, y down,
    z forward); ``z`` is the distance of its front face."""

    model_config = ConfigDict(extra="forbid")

    x: Interval = (-0.9, 0.5)
    y: Interval = (-0.8, 0.8)
    z: Annotated[float, Field(gt=0.0)] = 4.0
    depth_m: Annotated[float, Field(gt=0.0)] = 0.6

    @model_validator(mode="after")
    def _extents(self) -> BoxConfig:
        _check_interval("x", self.x)
        _check_interval("y", self.y)
        return self


class MovingBoxConfig(BaseModel):
    """A box approaching the rig along -z at ``speed_mps`` from ``z_start`` to
    ``z_end``, then starting over."""

    model_config = ConfigDict(extra="forbid")

    x: Interval = (-0.3, 0.3)
    y: Interval = (-0.3, 0.3)
    depth_m: Annotated[float, Field(gt=0.0)] = 0.5
    z_start: Annotated[float, Field(gt=0.0)] = 20.0
    z_end: Annotated[float, Field(gt=0.0)] = 1.5
    speed_mps: Annotated[float, Field(gt=0.0)] = 2.0

    @model_validator(mode="after")
    def _extents(self) -> MovingBoxConfig:
        _check_interval("x", self.x)
        _check_interval("y", self.y)
        if not self.z_end < self.z_start:
            raise ValueError(
                f"z_end must be nearer than z_start, got z_start={self.z_start} z_end={self.z_end}"
            )
        return self


class BoardTargetConfig(BaseModel):
    """A chessboard held in front of the rig, moved to a new pose every
    ``hold_s`` seconds (for calibration from a running rig)."""

    model_config = ConfigDict(extra="forbid")

    cols: Annotated[int, Field(ge=3, le=40)] = 9
    rows: Annotated[int, Field(ge=3, le=40)] = 6
    square_m: Annotated[float, Field(gt=0.0, le=1.0)] = 0.06
    hold_s: Annotated[float, Field(gt=0.0)] = 1.0
    poses: Annotated[int, Field(ge=1, le=200)] = 24
    distance_m: Interval = (0.6, 1.4)

    @model_validator(mode="after")
    def _distance(self) -> BoardTargetConfig:
        _check_interval("distance_m", self.distance_m)
        return self


class MotionConfig(BaseModel):
    """The rig carried along a scripted path (``sim.motion``), for visual
    odometry measured against ground truth (:mod:`drivers.sim.motion`).

    The rig's world becomes a textured room around the path (walls, floor
    1.2 m below the cameras, ceiling 1.8 m above, pillars beside the path),
    and every exposure is rendered from the rig's pose at that exposure's
    scene time: the trigger's timing is unchanged, only what the cameras see
    moves. The room replaces the static scene, so ``box``,
    ``wall_distance_m``, ``ground``, ``ground_height_m``, ``moving_boxes`` and
    ``board`` are refused beside a ``motion`` block, and so is a
    ``supersample`` other than 1 (a moving camera is rendered with one ray
    per pixel). The true poses are the world's (``SimWorld.true_pose(t_s)``,
    ``SimWorld.true_pose_of(seq)``), for tests and benchmarks; nothing on
    the rig's data path carries them.

    Render cost: a moving view is ray-cast afresh for every exposure, about
    40 ms of CPU per pair (both views) at 752x480 and 10 ms at 376x240 on a
    two-core machine; the two cameras render in their own threads, so a
    752x480 rig keeps its 20 pairs/s there (19-20 measured with the machine
    otherwise busy). Where it cannot (a slower machine, a faster trigger,
    ``sync: side_by_side``, whose one device renders both views), use smaller
    cameras (``cameras: {width: 376, height: 240}``): while either camera is
    still a frame behind, both miss the pulse (counted in their
    ``missed_triggers``), so a slow render gives fewer pairs, never
    mispaired or one-sided ones. Free-running cameras (``sync: free_run``)
    share no pulse and each keep their own pace.

    Fields:

    - ``path``: ``straight`` (``length_m`` ahead), ``arc`` (``angle_deg``,
      positive to the right, on a circle of ``radius_m``, from the start) or
      ``turning`` (the odometry benchmark's ~10 m: 2.5 m straight, 60° right
      on a 2 m circle, 2 m straight, 60° left, 1.3 m straight).
    - ``speed_mps``: metres of path per second of scene time (at 20 pairs/s,
      0.5 m/s moves the rig 2.5 cm between pairs).
    - ``loop``: at the path's end, start over at its start (a jump, which an
      estimator sees as lost tracking); ``false`` stops the rig at the end.
    - ``length_m``: the straight path's length (``straight`` only).
    - ``radius_m``, ``angle_deg``: the arc's circle and turn (``arc`` only).
    - ``roll_deg``, ``pitch_deg``: amplitudes of a slow wobble (a hand-held
      or swimming rig), ``bob_m`` of a vertical bob; all zero at the start,
      periodic over ``wobble_period_m`` metres of path.

    The first pose is the world frame: the left camera's optical frame at
    scene time 0 (x right, y down, z forward), heading +z.
    """

    model_config = ConfigDict(extra="forbid")

    PATH_FIELDS: ClassVar[dict[str, tuple[str, ...]]] = {
        "length_m": ("straight",),
        "radius_m": ("arc",),
        "angle_deg": ("arc",),
    }

    path: Literal["straight", "arc", "turning"] = "turning"
    speed_mps: Annotated[float, Field(gt=0.0, le=5.0)] = 0.5
    loop: bool = True
    length_m: Annotated[float, Field(gt=0.0, le=100.0)] = 10.0
    radius_m: Annotated[float, Field(ge=0.5, le=50.0)] = 3.0
    angle_deg: Annotated[float, Field(ge=-360.0, le=360.0)] = 90.0
    roll_deg: Annotated[float, Field(ge=0.0, le=10.0)] = 2.0
    pitch_deg: Annotated[float, Field(ge=0.0, le=10.0)] = 1.5
    bob_m: Annotated[float, Field(ge=0.0, le=0.3)] = 0.03
    wobble_period_m: Annotated[float, Field(ge=0.5, le=100.0)] = 4.0

    @model_validator(mode="after")
    def _fields_of_the_path(self) -> MotionConfig:
        if self.angle_deg == 0.0:
            raise ValueError("angle_deg must turn the arc (nonzero, -360..360), got 0")
        for name, paths in self.PATH_FIELDS.items():
            if name in self.model_fields_set and self.path not in paths:
                raise ValueError(
                    f"{name} applies to path {' or '.join(paths)} only, got path {self.path!r}"
                )
        return self


class SimConfig(BaseModel):
    """Scene, optics and fault injection of the simulated rig."""

    model_config = ConfigDict(extra="forbid")

    seed: int = 0
    # optics
    baseline_m: Annotated[float, Field(gt=0.0, le=5.0)] = 0.2155
    hfov_deg: Annotated[float, Field(gt=0.0, lt=180.0)] = 84.0
    distortion: tuple[float, float, float, float, float] = (-0.06, 0.015, 0.0004, -0.0003, 0.0)
    right_rotation_deg: tuple[float, float, float] = (0.12, -0.15, 0.08)
    noise_std: Annotated[float, Field(ge=0.0, le=50.0)] = 1.5
    supersample: Annotated[int, Field(ge=1, le=4)] = 2
    # scene
    box: BoxConfig | None = Field(default_factory=BoxConfig)
    wall_distance_m: Annotated[float, Field(gt=0.0)] | None = 12.0
    ground: bool = False
    ground_height_m: Annotated[float, Field(gt=0.0)] = 0.8
    moving_boxes: list[MovingBoxConfig] = Field(default_factory=list)
    board: BoardTargetConfig | None = None
    # how the cameras are synchronised (and so how the rig pairs them):
    #   trigger        the sim trigger fires both cameras and reports its pulses
    #   frame_counter  the trigger fires both cameras, no pulses reach the pairing;
    #                  each camera numbers its frames from its own start value
    #   free_run       no trigger: each camera exposes on its own timer at the fps
    #   side_by_side   one device renders both views of each trigger into one frame
    sync: Literal["trigger", "frame_counter", "free_run", "side_by_side"] = "trigger"
    # fault injection
    drop_left: Probability = 0.0
    drop_right: Probability = 0.0
    skew_ms: Annotated[float, Field(ge=0.0, le=1000.0)] = 0.0
    skew_jitter_ms: Annotated[float, Field(ge=0.0, le=1000.0)] = 0.0
    stale_first_frame: bool = False
    gain_drift_per_s: Annotated[float, Field(ge=0.0, le=100.0)] = 0.0
    disconnect_left_at_s: Annotated[float, Field(ge=0.0)] | None = None
    disconnect_for_s: Annotated[float, Field(gt=0.0)] = 2.0
    cover_side: Literal["left", "right"] = "left"  # a lens covered: black frames, still streaming
    cover_at_s: Annotated[float, Field(ge=0.0)] | None = None
    cover_for_s: Annotated[float, Field(gt=0.0)] = 2.0
    # the trigger goes silent (a stalled generator, a cut trigger line): from this scene
    # time on, for that span, no camera is fired and no pulse is reported; then it resumes
    trigger_silent_at_s: Annotated[float, Field(ge=0.0)] | None = None
    trigger_silent_for_s: Annotated[float, Field(gt=0.0)] = 2.0
    # the rig carried along a scripted path through a room (see MotionConfig); None: it stands
    motion: MotionConfig | None = None

    # what the motion room replaces, refused beside it when given
    STATIC_SCENE: ClassVar[tuple[str, ...]] = (
        "box",
        "wall_distance_m",
        "ground",
        "ground_height_m",
        "moving_boxes",
        "board",
    )

    @model_validator(mode="after")
    def _motion_has_its_room(self) -> SimConfig:
        if self.motion is None:
            return self
        for name in self.STATIC_SCENE:
            if name in self.model_fields_set:
                raise ValueError(
                    f"{name}: a sim rig with motion sees the room around its path, not the "
                    f"static scene; remove {name} or motion, got {name}={getattr(self, name)!r}"
                )
        if "supersample" in self.model_fields_set and self.supersample != 1:
            raise ValueError(
                "supersample: a moving camera is rendered with one ray per pixel, so with "
                f"motion it must be 1, got {self.supersample}"
            )
        return self


class SimTriggerConfig(TriggerConfig):
    """A sim rig's trigger: the simulated one on the rig's channel unless a
    port is given, also when the block sets only a rate or a width."""

    port: str = "sim://"


class SimRigFields(RigFields):
    """What a ``kind: sim`` rig config holds beyond the common fields.

    The trigger is the simulated one on the rig's channel (``sim://``) by
    default; a serial port (``/dev/ttyACM0``, ``auto``, or the pty of the
    real firmware running in simavr) makes that trigger time the simulated
    cameras instead: they expose one image per pulse it reports."""

    kind: Literal["sim"]
    MATCHER_PRESET: ClassVar[str | Mapping[str, Any] | None] = "uav"
    cameras: SimCameras = Field(default_factory=SimCameras)
    trigger: SimTriggerConfig | None = Field(
        default_factory=SimTriggerConfig, validate_default=True
    )
    sim: SimConfig = Field(default_factory=SimConfig)
    DEFAULT_ROI: ClassVar[bool] = True

    def mirroring(self) -> Mirroring | None:
        return self.cameras.mirroring()

    def views(self) -> Views:
        return Views("side_by_side" if self.sim.sync == "side_by_side" else "pair")

    @model_validator(mode="after")
    def _has_trigger(self) -> Self:
        if self.trigger is None and self.sim.sync != "free_run":
            raise ValueError(
                f"trigger: a sim rig with sim.sync {self.sim.sync!r} is triggered (port: "
                "sim://, or a serial trigger board); only free_run runs without one, got null"
            )
        return self
