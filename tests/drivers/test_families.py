"""The family registry: one front door by rig kind, families from other
packages through entry points (a broken one skipped, not fatal), a clear
error for a kind nobody builds, and parts that say what they are."""

from __future__ import annotations

import logging
from importlib import metadata
from pathlib import Path
from types import SimpleNamespace
from typing import ClassVar, Literal

import pytest
from pydantic import BaseModel, ConfigDict, Field
from rigsync.depth.params import MatcherParams
from rigsync.drivers import families
from rigsync.drivers.base import NoDriverError
from rigsync.drivers.config import RigFields
from rigsync.drivers.families import CalibrationSource, RigParts
from rigsync.drivers.sim.config import SimRigFields

BUILTIN_KINDS = [
    *("gige_pair", "panoramic_pair", "remote", "replay"),
    *("sim", "ueye_pair", "uvc_pair", "zed"),
]


class ToyCameras(BaseModel):
    model_config = ConfigDict(extra="forbid")
    width: int = 160  # wide enough for the default matcher's 3 + 64 disparities
    height: int = 48


class ToyBlock(BaseModel):
    model_config = ConfigDict(extra="forbid")
    squeak: Literal["loud", "soft"] = "soft"


@pytest.fixture
def fresh(monkeypatch):
    """An empty registry that loads builtins and plugins again."""
    monkeypatch.setattr(families, "_families", {})
    monkeypatch.setattr(families, "_loaded", False)
    return families


class ToyFields(RigFields):
    """The config a toy rig adds: its kind, its cameras, a block of its own."""

    kind: Literal["toy"]
    cameras: ToyCameras = Field(default_factory=lambda: ToyCameras())
    toy: ToyBlock = Field(default_factory=lambda: ToyBlock())


class Toy:
    """A family from "another package": builds ``kind: toy`` rigs."""

    kinds = ("toy",)
    config_models: ClassVar = {"toy": ToyFields}

    def __init__(self) -> None:
        self.built: list[object] = []

    def build(self, config):
        self.built.append(config)
        return RigParts(
            name=config.name,
            kind="toy",
            pairing="free_run",
            calibration=CalibrationSource.file("toy.yaml", (160, 48)),
            nominal_latency_ms={"left": 1.0, "right": 1.0},
            left=object(),  # type: ignore[arg-type]
            right=object(),  # type: ignore[arg-type]
        )


def entry_point(name: str, value: str, loaded) -> metadata.EntryPoint:
    ep = metadata.EntryPoint(name, value, families.ENTRY_POINT_GROUP)

    class Fake(type(ep)):  # EntryPoint is immutable; load() is what a plugin answers
        def load(self):
            if isinstance(loaded, Exception):
                raise loaded
            return loaded

    return Fake(name, value, families.ENTRY_POINT_GROUP)


def fake_entry_points(monkeypatch, eps: list[metadata.EntryPoint], asked: list[str]) -> None:
    def entry_points(*, group: str):
        asked.append(group)
        return [ep for ep in eps if ep.group == group]

    monkeypatch.setattr(metadata, "entry_points", entry_points)


def test_every_source_rig_kind_has_a_family_with_its_config() -> None:
    from rigsync.drivers.panoramic import PanoramicFamily
    from rigsync.drivers.sim.family import SimFamily
    from rigsync.drivers.ueye.family import UEyeFamily
    from rigsync.drivers.uvc import UvcPairFamily
    from rigsync.drivers.zed import ZedFamily

    expected = {
        "sim": SimFamily,
        "ueye_pair": UEyeFamily,
        "uvc_pair": UvcPairFamily,
        "zed": ZedFamily,
        "panoramic_pair": PanoramicFamily,
    }
    for kind, cls in expected.items():
        assert isinstance(families.family_for(kind), cls), kind
    assert sorted(families.config_models()) == BUILTIN_KINDS


def test_a_kind_nobody_registered_is_a_no_driver_error_naming_the_kinds() -> None:
    with pytest.raises(NoDriverError) as info:
        families.build_rig(SimpleNamespace(kind="stereo9000", name="front"))
    assert info.value.available == BUILTIN_KINDS
    assert str(info.value) == (
        "front: no driver for rig kind 'stereo9000' yet (families: "
        + ", ".join(BUILTIN_KINDS)
        + ")"
    )


def test_family_for_the_sim_kind_is_the_builtin_sim_family() -> None:
    from rigsync.drivers.sim.family import FAMILY, SimFamily

    assert families.family_for("sim") is FAMILY
    assert isinstance(FAMILY, SimFamily) and isinstance(FAMILY, families.RigFamily)
    assert "sim" in families.rig_kinds()


def test_a_family_from_an_entry_point_is_found_loaded_once_and_builds(fresh, monkeypatch) -> None:
    toy = Toy()
    asked: list[str] = []
    fake_entry_points(monkeypatch, [entry_point("toy", "toypkg:family", toy)], asked)
    assert fresh.rig_kinds() == sorted([*BUILTIN_KINDS, "toy"])
    parts = fresh.build_rig(SimpleNamespace(kind="toy", name="t1"))
    fresh.family_for("toy")
    assert asked == ["rigsync.families"]  # searched once, lazily
    assert parts.name == "t1" and parts.pairing == "free_run"
    assert [c.name for c in toy.built] == ["t1"]


def test_an_entry_point_may_name_the_family_class(fresh, monkeypatch) -> None:
    fake_entry_points(monkeypatch, [entry_point("toy", "toypkg:Toy", Toy)], [])
    assert isinstance(fresh.family_for("toy"), Toy)


def test_a_broken_plugin_is_logged_and_skipped(fresh, monkeypatch, caplog) -> None:
    class Thief:  # claims the builtin kind: refused, not a silent takeover
        kinds = ("sim",)
        config_models: ClassVar = {"sim": SimRigFields}

        def build(self, config):
            raise AssertionError("never built")

    class Mute:  # builds, but brings no config: its rigs could never be written down
        kinds = ("mute",)

        def build(self, config):
            raise AssertionError("never built")

    eps = [
        entry_point("mute", "mute:family", Mute()),
        entry_point("broken", "brokenpkg:family", ImportError("No module named 'brokenpkg'")),
        entry_point("thief", "thief:family", Thief()),
        entry_point("nokinds", "nokinds:family", object()),
        entry_point("toy", "toypkg:family", Toy()),
    ]
    fake_entry_points(monkeypatch, eps, [])
    with caplog.at_level(logging.WARNING, logger="rigsync.drivers.families"):
        assert fresh.rig_kinds() == sorted([*BUILTIN_KINDS, "toy"])
    messages = [r.getMessage() for r in caplog.records]
    assert any("broken (brokenpkg:family) skipped: ImportError" in m for m in messages)
    assert any("thief (thief:family) skipped" in m and "'sim' already" in m for m in messages)
    assert any("nokinds (nokinds:family) skipped" in m and "kinds" in m for m in messages)
    assert any("mute (mute:family) skipped" in m and "config_models" in m for m in messages)
    from rigsync.drivers.sim.family import FAMILY

    assert fresh.family_for("sim") is FAMILY


def test_a_plugin_family_brings_its_config_which_is_checked_like_a_builtin_one(
    fresh, monkeypatch, tmp_path: Path
) -> None:
    from rigsync.rig.config import ConfigError, load_config

    toy = Toy()
    fake_entry_points(monkeypatch, [entry_point("toy", "toypkg:family", toy)], [])
    path = tmp_path / "toy.yaml"
    path.write_text("rigs:\n  - name: t1\n    kind: toy\n    toy: {squeak: loud}\n")
    rig = load_config(path).rigs[0]
    assert (rig.kind, rig.toy.squeak, rig.image_size) == ("toy", "loud", (160, 48))
    assert rig.matcher == MatcherParams()  # the common fields come, with the matcher's defaults
    fresh.build_rig(rig)
    assert toy.built == [rig]
    path.write_text("rigs:\n  - name: t1\n    kind: toy\n    toy: {squeak: shrill}\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert [i.path for i in info.value.issues] == ["rigs[0].toy.squeak"]
    assert info.value.issues[0].line == 4


@pytest.mark.parametrize(
    ("models", "complaint"),
    [
        ({}, "config_models must map each of its kinds (toy)"),
        ({"toy": ToyCameras}, "config_models['toy'] must be a RigFields model"),
        ({"toy": SimRigFields}, "config_models['toy'] must declare kind: Literal['toy']"),
    ],
)
def test_a_family_whose_config_does_not_fit_its_kinds_is_refused(fresh, models, complaint) -> None:
    family = Toy()
    family.config_models = models  # type: ignore[assignment]
    with pytest.raises(ValueError) as info:
        fresh.register_family(family)
    assert complaint in str(info.value)
    assert "toy" not in fresh.rig_kinds()


def test_registering_a_second_family_for_a_kind_is_refused(fresh) -> None:
    fresh.register_family(Toy())
    with pytest.raises(ValueError, match="rig kind 'toy' already has a family"):
        fresh.register_family(Toy())
    same = fresh.family_for("toy")
    fresh.register_family(same)  # the same one again: nothing happens
    assert fresh.family_for("toy") is same


def test_a_panoramic_rig_needs_no_calibration_source() -> None:
    parts = _parts(calibration=None, processing="panoramic", pairing="free_run", trigger=None)
    assert parts.calibration is None and parts.processing == "panoramic"


def _parts(**overrides) -> RigParts:
    cam = object()
    values = dict(
        name="r",
        kind="toy",
        pairing="trigger",
        calibration=CalibrationSource.file(Path("c.yaml"), (64, 48)),
        nominal_latency_ms={"left": 1.0, "right": 1.0},
        left=cam,
        right=cam,
        trigger=object(),
    )
    values.update(overrides)
    return RigParts(**values)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"trigger": None}, "trigger pairing needs a trigger, got none"),
        ({"calibration": None}, "stereo processing needs a calibration source, got none"),
        ({"processing": "fisheye"}, "processing must be stereo or panoramic, got 'fisheye'"),
        ({"pairing": "nearest"}, "pairing must be one of trigger, frame_counter"),
        ({"right": None, "pairing": "free_run"}, "free_run pairing needs left and right"),
        ({"stereo": object()}, "either left and right cameras or one stereo source"),
        (
            {"left": None, "right": None, "pairing": "frame_counter"},
            "frame_counter pairing needs left and right",
        ),
        ({"pairing": "side_by_side"}, "side_by_side pairing needs a stereo source"),
        ({"nominal_latency_ms": {"left": 1.0}}, "nominal_latency_ms must name left, right"),
    ],
)
def test_parts_that_do_not_fit_their_pairing_are_refused(overrides, match) -> None:
    with pytest.raises(ValueError, match=match) as info:
        _parts(**overrides)
    assert "rig 'r' (toy)" in str(info.value)


def test_a_side_by_side_source_and_release_runs_cleanup_once() -> None:
    released: list[int] = []
    stereo = object()
    parts = _parts(
        left=None,
        right=None,
        stereo=stereo,
        trigger=None,
        pairing="side_by_side",
        nominal_latency_ms={"stereo": 30.0},
        cleanup=lambda: released.append(1),
    )
    assert parts.sources == {"stereo": stereo}
    parts.release()
    parts.release()
    assert released == [1]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"kind": "file"}, "'file' calibration source needs a path"),
        ({"kind": "factory"}, "'factory' calibration source needs a serial or a path"),
        ({"kind": "geometry"}, "'geometry' calibration source needs a geometry"),
        ({"kind": "guess"}, "must be one of file, factory, geometry, got 'guess'"),
    ],
)
def test_a_calibration_source_must_say_where(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        CalibrationSource(image_size=(64, 48), description="x", **kwargs)


def test_calibration_source_constructors() -> None:
    f = CalibrationSource.factory((1280, 720), serial="SN1234")
    assert (f.kind, f.serial, f.path, f.description) == (
        "factory",
        "SN1234",
        None,
        "factory calibration (serial SN1234)",
    )
    c = CalibrationSource.file("rig.yaml", (752, 480))
    assert (c.kind, c.path, c.image_size) == ("file", Path("rig.yaml"), (752, 480))
