"""The one registry of device plugins: rig families, cameras and triggers.

Device families: each turns its rig config into the parts of a running rig.

A rig is a composition, not one shape: two triggered cameras (the uEye pair),
one device whose frames hold both views (a ZED), two free-running cameras
paired on host time (UVC, panoramic). A :class:`RigFamily` knows one or more
rig kinds and builds, from the validated config, the :class:`RigParts`: the
frame sources, the trigger or none, how to pair, the nominal latencies, and
where the calibration comes from. The server asks :func:`build_rig` and never
names a family, so adding one is its module, its config model and one
:func:`register_family` (in :data:`BUILTIN` here, or an entry point of group
``rigsync.families`` in another installed package, as python-can finds
interfaces).

Cameras and triggers have a table each, as python-can's ``can.Bus(interface=...)``
and pyserial's URL handlers do: a camera by driver name (:func:`open_camera`),
a trigger by its port's URL scheme (:func:`open_trigger`: ``sim://rig``,
``serial:///dev/ttyACM0`` or a plain device path, ``auto``). Built-in ones
are imported on first use; other packages add theirs with entry points of
groups ``rigsync.cameras`` and ``rigsync.triggers`` (name or scheme =
``module:factory``), or :func:`register_camera` / :func:`register_trigger`.
A name nobody registered raises :class:`~.base.NoDriverError` (a
``LookupError``), not ``DeviceNotFound``: no device was looked for.

A family does not load calibration files: ``drivers`` imports nothing above
it. It says where the calibration is (:class:`CalibrationSource`) and the
calibration side turns that into a ``StereoCalibration``.
"""

from __future__ import annotations

import importlib
import inspect
import logging
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Protocol, get_args, runtime_checkable

from .base import Camera, DeviceConfigError, NoDriverError, Trigger
from .clock import REAL, Clock
from .config import RigFields, TriggerConfig

if TYPE_CHECKING:
    from .sim.scene import StereoGeometry

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "rigsync.families"
CAMERA_GROUP = "rigsync.cameras"
TRIGGER_GROUP = "rigsync.triggers"

Pairing = Literal["trigger", "frame_counter", "free_run", "side_by_side"]
PAIRINGS: tuple[str, ...] = get_args(Pairing)

#: rig families that ship with rigsync, ``module:attribute`` (imported on first use)
BUILTIN: dict[str, str] = {
    "sim": "rigsync.drivers.sim.family:FAMILY",
    "ueye": "rigsync.drivers.ueye.family:FAMILY",
    "uvc": "rigsync.drivers.uvc:FAMILY",
    "zed": "rigsync.drivers.zed:FAMILY",
    "panoramic": "rigsync.drivers.panoramic:FAMILY",
    "replay": "rigsync.drivers.replay:FAMILY",
    "gige": "rigsync.drivers.gige.family:FAMILY",
    "remote": "rigsync.drivers.remote:FAMILY",
}


@dataclass(frozen=True)
class CalibrationSource:
    """Where a rig's stereo calibration comes from, for the calibration side
    to load: ``file`` (a calibration file, ``path``), ``factory`` (the
    device's own calibration: its ``serial`` to look up, or a ``path`` to the
    factory file) or ``geometry`` (the exact geometry of a simulated rig).
    ``image_size`` is (width, height) of one view; ``description`` says where
    the numbers came from, as ``GET /rigs/{rig}`` shows it."""

    kind: Literal["file", "factory", "geometry"]
    image_size: tuple[int, int]
    description: str
    path: Path | None = None
    serial: str | None = None
    geometry: StereoGeometry | None = None

    def __post_init__(self) -> None:
        needs = {
            "file": self.path is not None,
            "factory": self.path is not None or self.serial is not None,
            "geometry": self.geometry is not None,
        }
        if self.kind not in needs:
            raise ValueError(
                f"calibration source kind must be one of {', '.join(needs)}, got {self.kind!r}"
            )
        if not needs[self.kind]:
            what = {"file": "a path", "factory": "a serial or a path", "geometry": "a geometry"}
            raise ValueError(f"a {self.kind!r} calibration source needs {what[self.kind]}")

    @classmethod
    def file(cls, path: Path | str, image_size: tuple[int, int]) -> CalibrationSource:
        return cls("file", image_size, f"file {path}", path=Path(path))

    @classmethod
    def required_file(cls, config: Any, image_size: tuple[int, int]) -> CalibrationSource:
        """The rig's ``calibration:`` file, for kinds that have no other source
        (no factory file, no exact geometry): its absence is a config error."""
        if config.calibration is None:
            raise DeviceConfigError(
                config.name,
                f"calibration: a {config.kind} rig needs its calibration file "
                "(rigsync calibrate ...), got none",
            )
        return cls.file(config.calibration, image_size)

    @classmethod
    def exact(
        cls, geometry: StereoGeometry, image_size: tuple[int, int], description: str
    ) -> CalibrationSource:
        return cls("geometry", image_size, description, geometry=geometry)

    @classmethod
    def factory(
        cls,
        image_size: tuple[int, int],
        *,
        serial: str | None = None,
        path: Path | str | None = None,
    ) -> CalibrationSource:
        where = f"serial {serial}" if serial is not None else f"file {path}"
        return cls(
            "factory",
            image_size,
            f"factory calibration ({where})",
            path=None if path is None else Path(path),
            serial=serial,
        )


@dataclass
class RigParts:
    """What a family builds from a rig config; nothing is opened yet.

    Frame sources are ``left`` and ``right`` cameras, or one ``stereo``
    camera whose frames hold both views side by side. ``pairing`` says how
    their frames become pairs: ``trigger`` (assigned to the ``trigger``'s
    reported pulses), ``frame_counter`` (the cameras' own frame numbers, one
    common trigger signal without pulse reports), ``free_run`` (nearest host
    stamps) or ``side_by_side`` (one frame, two views). ``nominal_latency_ms``
    holds, per source (``left``/``right`` or ``stereo``), the time from
    exposure to the frame reaching the host. ``pairing_params`` are the
    strategy's parameters (``fps`` for ``frame_counter`` and ``free_run``,
    see :func:`rigsync.sync.strategies.make_pairer`). ``cleanup`` undoes what
    building did beyond the devices (a sim world); call :meth:`release`.
    ``processing`` says how a pair becomes depth: ``stereo`` (a calibrated
    pair, rectified and matched) or ``panoramic`` (two equirectangular views
    one above the other, matched rotated, with a disparity -> range curve
    instead of intrinsics: ``calibration`` may then be None).
    """

    name: str
    kind: str
    pairing: Pairing
    calibration: CalibrationSource | None
    nominal_latency_ms: dict[str, float]
    left: Camera | None = None
    right: Camera | None = None
    stereo: Camera | None = None
    trigger: Trigger | None = None
    cleanup: Callable[[], None] | None = None
    pairing_params: dict[str, Any] = field(default_factory=dict)
    processing: Literal["stereo", "panoramic"] = "stereo"
    clock: Clock = REAL  # the devices' time (a sim world's); the runtime runs on it too
    #: the frames carry the wall-clock stamp they were recorded with in
    #: ``device_ts_ns`` (a replay): results take it instead of the host's
    recorded_stamps: bool = False
    _released: bool = field(default=False, init=False, repr=False)

    def __post_init__(self) -> None:
        where = f"rig {self.name!r} ({self.kind})"
        if self.pairing not in PAIRINGS:
            raise ValueError(
                f"{where}: pairing must be one of {', '.join(PAIRINGS)}, got {self.pairing!r}"
            )
        pair = self.left is not None and self.right is not None
        if self.stereo is not None and (self.left is not None or self.right is not None):
            raise ValueError(
                f"{where}: either left and right cameras or one stereo source, not both"
            )
        if self.pairing == "side_by_side":
            if self.stereo is None:
                raise ValueError(f"{where}: side_by_side pairing needs a stereo source, got none")
        elif not pair:
            raise ValueError(f"{where}: {self.pairing} pairing needs left and right cameras")
        if self.processing not in ("stereo", "panoramic"):
            raise ValueError(
                f"{where}: processing must be stereo or panoramic, got {self.processing!r}"
            )
        if self.calibration is None and self.processing == "stereo":
            raise ValueError(f"{where}: stereo processing needs a calibration source, got none")
        if self.pairing == "trigger" and self.trigger is None:
            raise ValueError(f"{where}: trigger pairing needs a trigger, got none")
        expected = set(self.sources)
        if set(self.nominal_latency_ms) != expected:
            raise ValueError(
                f"{where}: nominal_latency_ms must name {', '.join(sorted(expected))}, "
                f"got {', '.join(sorted(self.nominal_latency_ms)) or 'none'}"
            )

    @property
    def sources(self) -> dict[str, Camera]:
        """The frame sources by role: ``left`` and ``right``, or ``stereo``."""
        if self.stereo is not None:
            return {"stereo": self.stereo}
        assert self.left is not None and self.right is not None
        return {"left": self.left, "right": self.right}

    def release(self) -> None:
        """Run :attr:`cleanup` once (after the devices are closed)."""
        if self._released:
            return
        self._released = True
        if self.cleanup is not None:
            self.cleanup()


@runtime_checkable
class RigFamily(Protocol):
    """A device family: the rig kinds it builds and how.

    ``build`` takes the validated rig config (its ``name``, ``kind``,
    ``cameras``, ``trigger``, ``calibration`` and the family's own blocks)
    and raises :class:`~.base.DeviceError` or ``ValueError`` naming the rig
    and the field when it cannot."""

    # read-only members (a class attribute, as the built-in families have, does)

    @property
    def kinds(self) -> tuple[str, ...]: ...

    @property
    def config_models(self) -> Mapping[str, type[RigFields]]:
        """Per kind, the model of the fields this family adds to a rig config (its
        ``kind`` literal, ``cameras`` and any block of its own), a subclass of
        :class:`~.config.RigFields`; the server adds the common fields."""
        ...

    def build(self, config: Any) -> RigParts: ...


_families: dict[str, RigFamily] = {}
_loaded = False
_load_lock = threading.RLock()


def register_family(family: RigFamily) -> None:
    """Make ``family`` the builder of each kind in ``family.kinds``.

    A kind already taken by another family is refused (``ValueError``
    naming both): two families for one kind is an installation problem that
    must not be settled by import order. Registering the same family again
    does nothing."""
    kinds = getattr(family, "kinds", None)
    if (
        not isinstance(kinds, tuple)
        or not kinds
        or not all(isinstance(k, str) and k for k in kinds)
    ):
        raise ValueError(
            f"family {family!r}: kinds must be a non-empty tuple of names, got {kinds!r}"
        )
    if not callable(getattr(family, "build", None)):
        raise ValueError(f"family {family!r}: has no build(config) method")
    _check_config_models(family, kinds)
    with _load_lock:
        for kind in kinds:
            other = _families.get(kind)
            if other is not None and other is not family:
                raise ValueError(
                    f"rig kind {kind!r} already has a family ({other!r}), not {family!r}"
                )
        for kind in kinds:
            _families[kind] = family


def _check_config_models(family: Any, kinds: tuple[str, ...]) -> None:
    """Each kind needs a config model whose ``kind`` field is that kind alone:
    the server tells rigs apart by it."""
    models = getattr(family, "config_models", None)
    if not isinstance(models, Mapping) or set(models) != set(kinds):
        got = sorted(models) if isinstance(models, Mapping) else models
        raise ValueError(
            f"family {family!r}: config_models must map each of its kinds "
            f"({', '.join(kinds)}) to a RigFields model, got {got!r}"
        )
    for kind, model in models.items():
        if not (isinstance(model, type) and issubclass(model, RigFields)):
            raise ValueError(
                f"family {family!r}: config_models[{kind!r}] must be a RigFields model, "
                f"got {model!r}"
            )
        field = model.model_fields.get("kind")
        if field is None or get_args(field.annotation) != (kind,):
            raise ValueError(
                f"family {family!r}: config_models[{kind!r}] must declare kind: Literal[{kind!r}]"
            )


def _family_object(obj: Any) -> RigFamily:
    """An entry point or builtin may name a family instance or its class."""
    return obj() if isinstance(obj, type) else obj


def _load_builtin(spec: str) -> Any:
    module, _, attr = spec.partition(":")
    return getattr(importlib.import_module(module), attr)


def _ensure_loaded() -> None:
    """Register the builtin families, then those of installed packages
    (entry points of :data:`ENTRY_POINT_GROUP`), once. A plugin that fails
    to load or to register is logged and skipped: one broken package must
    not take every rig down."""
    global _loaded
    with _load_lock:
        if _loaded:
            return
        for spec in BUILTIN.values():  # a broken builtin is a bug: raise, retry next time
            register_family(_family_object(_load_builtin(spec)))
        _loaded = True
        try:
            plugins = list(metadata.entry_points(group=ENTRY_POINT_GROUP))
        except Exception as exc:
            log.warning("rig family plugins not searched: %s: %s", type(exc).__name__, exc)
            plugins = []
        for ep in plugins:
            try:
                register_family(_family_object(ep.load()))
            except Exception as exc:
                log.warning(
                    "rig family plugin %s (%s) skipped: %s: %s",
                    ep.name,
                    ep.value,
                    type(exc).__name__,
                    exc,
                )


def registered_families() -> list[RigFamily]:
    """Every registered family once, in registration order (the built-in
    ones first)."""
    _ensure_loaded()
    with _load_lock:
        return list({id(f): f for f in _families.values()}.values())


def rig_kinds() -> list[str]:
    """The rig kinds some family builds, sorted."""
    _ensure_loaded()
    return sorted(_families)


def config_models() -> dict[str, type[RigFields]]:
    """Every registered kind's config model, by kind (sorted)."""
    _ensure_loaded()
    return {kind: _families[kind].config_models[kind] for kind in sorted(_families)}


def family_for(kind: str, *, rig: str | None = None) -> RigFamily:
    """The family that builds ``kind``; :class:`~.base.NoDriverError` naming
    the kinds there are when none does (``rig`` names the device in it)."""
    _ensure_loaded()
    family = _families.get(kind)
    if family is None:
        known = sorted(_families)
        raise NoDriverError(
            rig if rig is not None else kind,
            f"no driver for rig kind {kind!r} yet (families: {', '.join(known) or 'none'})",
            kind=kind,
            available=known,
        )
    return family


def build_rig(config: Any, clock: Clock | None = None) -> RigParts:
    """The parts of the rig ``config`` describes (its ``kind`` picks the
    family); nothing is opened. The caller opens the devices and calls
    :meth:`RigParts.release` when the rig is done. ``clock``: the time the
    devices run on, for a family whose ``build`` takes a ``clock`` (the sim
    family: a simulated clock in tests); real devices run on real time."""
    family = family_for(config.kind, rig=config.name)
    if clock is None or clock is REAL:
        return family.build(config)
    if "clock" not in inspect.signature(family.build).parameters:
        raise ValueError(
            f"rig {config.name!r}: kind {config.kind!r} runs on real time only, got clock {clock!r}"
        )
    return family.build(config, clock=clock)  # type: ignore[call-arg]


# -- cameras and triggers ---------------------------------------------------------------

CameraFactory = Callable[..., Camera]
TriggerFactory = Callable[..., Trigger]

#: camera drivers that ship with rigsync: ``factory(name, **settings)``
BUILTIN_CAMERAS: dict[str, str] = {
    "sim": "rigsync.drivers.sim.devices:SimCamera",
    "ueye": "rigsync.drivers.ueye.camera:open_ueye_camera",
    "uvc": "rigsync.drivers.uvc:UVCCamera",
    "zed": "rigsync.drivers.zed:ZedCamera",
    "gige": "rigsync.drivers.gige.camera:GigECamera",
}
#: trigger drivers by port scheme: ``factory(port, *, rate_hz, width_us, **settings)``
BUILTIN_TRIGGERS: dict[str, str] = {
    "sim": "rigsync.drivers.sim.devices:open_sim_trigger",
    "serial": "rigsync.drivers.arduino:open_arduino_trigger",
    "auto": "rigsync.drivers.arduino:open_arduino_trigger",
}


class PluginTable:
    """Factories by name: the built-in ones (``module:attribute``, read from
    ``builtin`` as it is at each look-up), entry points of ``group`` (looked
    for once, each loaded on first use) and those registered in code, which
    win. The cameras' and triggers' tables here, the sinks' in
    :mod:`rigsync.rig.sinks`."""

    def __init__(self, group: str, builtin: Mapping[str, str]) -> None:
        self.group = group
        self.builtin = builtin
        self.registered: dict[str, Callable[..., Any]] = {}
        self._plugins: dict[str, metadata.EntryPoint] | None = None
        self._loaded: dict[str, Callable[..., Any]] = {}
        self._lock = threading.Lock()

    def _entry_points(self) -> dict[str, metadata.EntryPoint]:
        with self._lock:
            if self._plugins is None:
                found: list[metadata.EntryPoint] = []
                try:
                    found = list(metadata.entry_points(group=self.group))
                except Exception as exc:  # a broken installation: the built-in ones still work
                    log.warning(
                        "%s plugins not searched: %s: %s", self.group, type(exc).__name__, exc
                    )
                self._plugins = {ep.name: ep for ep in found}
            return self._plugins

    def names(self) -> list[str]:
        """Every name there is a factory for (entry points not loaded)."""
        return sorted({*self.builtin, *self._entry_points(), *self.registered})

    def get(self, name: str) -> Callable[..., Any] | None:
        """The factory of ``name``, or None; a plugin that fails to load raises."""
        if name in self.registered:
            return self.registered[name]
        spec = self.builtin.get(name)
        if spec is not None:
            return _load_builtin(spec)
        if name not in self._loaded:
            ep = self._entry_points().get(name)
            if ep is None:
                return None
            self._loaded[name] = ep.load()
        return self._loaded[name]


_cameras = PluginTable(CAMERA_GROUP, BUILTIN_CAMERAS)
_triggers = PluginTable(TRIGGER_GROUP, BUILTIN_TRIGGERS)


def register_camera(driver: str, factory: CameraFactory) -> None:
    _cameras.registered[driver] = factory


def register_trigger(scheme: str, factory: TriggerFactory) -> None:
    """``scheme`` is a port's URL scheme (``sim`` for ``sim://rig``), or
    ``serial`` for plain device paths (and ``serial:///dev/ttyACM0``), or
    ``auto`` for the port ``auto``."""
    _triggers.registered[scheme] = factory


def trigger_scheme(port: str) -> str:
    """The registry key of a trigger port: its URL scheme, ``auto``, or
    ``serial`` for a plain device path."""
    if port == "auto":
        return "auto"
    return port.split("://", 1)[0] if "://" in port else "serial"


def camera_drivers() -> list[str]:
    return _cameras.names()


def trigger_schemes() -> list[str]:
    return _triggers.names()


def open_camera(driver: str, name: str, **settings: Any) -> Camera:
    """A camera object (not yet opened) of ``driver``."""
    factory = _cameras.get(driver)
    if factory is None:
        known = camera_drivers()
        raise NoDriverError(
            name,
            f"no camera driver {driver!r} (available: {', '.join(known) or 'none'})",
            kind=driver,
            available=known,
        )
    return factory(name, **settings)


def open_trigger(port: str, *, rate_hz: float, width_us: float, **settings: Any) -> Trigger:
    """A trigger object (not yet opened) for ``port``, by its scheme;
    ``settings`` are the driver's own (a trigger board's ``polarity`` and
    ``ready_timeout``). A port no driver takes raises :class:`~.base.NoDriverError`."""
    scheme = trigger_scheme(port)
    factory = _triggers.get(scheme)
    if factory is None:
        known = trigger_schemes()
        raise NoDriverError(
            port,
            f"no trigger driver for {scheme!r} ports (available: {', '.join(known) or 'none'})",
            kind=scheme,
            available=known,
        )
    return factory(port, rate_hz=rate_hz, width_us=width_us, **settings)


def open_configured_trigger(config: TriggerConfig) -> Trigger:
    """The trigger a rig's ``trigger:`` block describes (not yet opened): its
    port's driver with the block's rate, width and board settings."""
    return open_trigger(
        config.port,
        rate_hz=config.rate_hz,
        width_us=config.width_us,
        polarity=config.polarity,
        ready_timeout=config.ready_timeout_s,
        latency_floor_us=config.latency_floor_us,
    )
