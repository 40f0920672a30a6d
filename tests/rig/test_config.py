"""Rig config validation: each rule with a good and a bad case and its exact message."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from rigsync.cli.main import app
from rigsync.depth.params import MatcherParams
from rigsync.rig.config import ConfigError, load_config, rig_model
from typer.testing import CliRunner

SimRig = rig_model("sim")
UEyePairRig = rig_model("ueye_pair")
ZedRig = rig_model("zed")

RIG = """\
rigs:
  - name: uav
    kind: {kind}
{body}
"""


def write(tmp_path: Path, body: str, kind: str = "sim", name: str = "rig.yaml") -> Path:
    path = tmp_path / name
    path.write_text(RIG.format(kind=kind, body=textwrap.indent(textwrap.dedent(body), "    ")))
    return path


def issues(path: Path) -> list[str]:
    with pytest.raises(ConfigError) as info:
        load_config(path)
    return [i.format(path.name) for i in info.value.issues]


# (yaml body, kind, good?, expected issue "LINE: path: message" for the bad case)
CASES = [
    (
        "matcher: {num_disparities: 40}",
        "sim",
        False,
        "4: rigs[0].matcher.num_disparities: must be divisible by 16, got 40",
    ),
    (
        "matcher: {num_disparities: 0}",
        "sim",
        False,
        "4: rigs[0].matcher.num_disparities: must be > 0, got 0",
    ),
    ("matcher: {num_disparities: 128}", "sim", True, None),
    (
        "matcher:\n  block_size: 4",
        "sim",
        False,
        "5: rigs[0].matcher.block_size: must be odd, got 4",
    ),
    (
        "matcher: {block_size: 257}",
        "sim",
        False,
        "4: rigs[0].matcher.block_size: must be in 1..255, got 257",
    ),
    ("matcher: {block_size: 7}", "sim", True, None),
    (
        "matcher: {algorithm: bm, block_size: 3}",
        "sim",
        False,
        "4: rigs[0].matcher.block_size: must be in 5..255 for StereoBM, got 3",
    ),
    (
        "matcher: {min_disparity: 0, num_disparities: 752}",
        "sim",
        False,
        "4: rigs[0].matcher: num_disparities: min_disparity + num_disparities (752) must be "
        "below the image width (752 px), got 752",
    ),
    ("matcher: {min_disparity: 0, num_disparities: 736}", "sim", True, None),
    (
        "matcher: {p1: 100, p2: 100}",
        "sim",
        False,
        "4: rigs[0].matcher.p2: must be greater than p1 (100), got 100",
    ),
    (
        "matcher: {p1: 900}",
        "sim",
        False,
        "4: rigs[0].matcher.p2: must be greater than p1 (900), got 800",
    ),
    ("matcher: {p1: 200, p2: 1000}", "sim", True, None),
    (
        "roi: [0, 120, 800, 240]",
        "sim",
        False,
        "4: rigs[0].roi: must lie inside the 752x480 image as [x, y, w, h], got [0, 120, 800, 240]",
    ),
    (
        "roi: [-1, 0, 100, 100]",
        "sim",
        False,
        "4: rigs[0].roi: must lie inside the 752x480 image as [x, y, w, h], got [-1, 0, 100, 100]",
    ),
    ("roi: [0, 0, 752, 480]", "sim", True, None),
    ("roi: null", "sim", True, None),
    (
        "scan: {range_min: 5.0, range_max: 2.0}",
        "sim",
        False,
        "4: rigs[0].scan.range_max: must be greater than range_min (5), got 2",
    ),
    ("scan: {range_min: 0.5, range_max: 10.0}", "sim", True, None),
    (
        "scan: {hor_angle_deg: 180}",
        "sim",
        False,
        "4: rigs[0].scan.hor_angle_deg: must be in (0, 180), got 180",
    ),
    (
        "scan: {ver_angle_deg: 0}",
        "sim",
        False,
        "4: rigs[0].scan.ver_angle_deg: must be in (0, 180), got 0",
    ),
    ("scan: {hor_angle_deg: 90, ver_angle_deg: 45}", "sim", True, None),
    (
        "scan: {reducer: max}",
        "sim",
        False,
        "4: rigs[0].scan.reducer: must be 'mode', 'min' or 'median', got 'max'",
    ),
    ("matcher: {strips: 2, strip_overlap: 16}", "sim", True, None),
    (
        "matcher: {strips: 0}",
        "sim",
        False,
        "4: rigs[0].matcher.strips: must be 'auto' or a whole number in 1..64, got 0",
    ),
    (
        "matcher: {blocksize: 5}",
        "sim",
        False,
        "4: rigs[0].matcher.blocksize: unknown key; expected one of: "
        + ", ".join(MatcherParams.model_fields),
    ),
    (
        "colour: red",
        "sim",
        False,
        "4: rigs[0].colour: unknown key; expected one of: " + ", ".join(SimRig.model_fields),
    ),
    (
        "trigger: {port: 'sim://', rate_hz: 30}",
        "sim",
        False,
        "4: rigs[0].trigger: rate_hz must not exceed the cameras' fps (20), got 30",
    ),
    (
        "trigger: {port: 'sim://', rate_hz: 20, width_us: 60000}",
        "sim",
        False,
        "4: rigs[0].trigger.width_us: must be shorter than the trigger period (50000 us at 20 Hz), "
        "got 60000",
    ),
    (
        "trigger: {port: /dev/ttyACM0, latency_floor_us: -5}",
        "sim",
        False,
        "4: rigs[0].trigger.latency_floor_us: must be greater than or equal to 0, got -5",
    ),
    (
        "cameras: {fps: 20, exposure_ms: 60}",
        "sim",
        False,
        "4: rigs[0].cameras.exposure_ms: must be shorter than one frame (50 ms at 20 fps), got 60",
    ),
    (
        "sim: {drop_left: 1.5}",
        "sim",
        False,
        "4: rigs[0].sim.drop_left: must be less than or equal to 1, got 1.5",
    ),
    ("sim: {drop_left: 0.1, skew_ms: 2, stale_first_frame: true}", "sim", True, None),
    (
        "cameras: {resolution: vga, fps: 25}",
        "zed",
        False,
        "4: rigs[0].cameras.fps: must be one of 15, 30, 60, 100 at vga, got 25",
    ),
    ("cameras: {resolution: vga, fps: 100}", "zed", True, None),
    (
        "range_curve: curve.yaml",
        "sim",
        False,
        "4: rigs[0].range_curve: file not found, got 'curve.yaml'",
    ),
]


@pytest.mark.parametrize(("body", "kind", "good", "expected"), CASES)
def test_rule(tmp_path: Path, body: str, kind: str, good: bool, expected: str | None) -> None:
    path = write(tmp_path, body, kind)
    if good:
        load_config(path)
    else:
        assert issues(path) == [f"rig.yaml:{expected}"]


def test_defaults_are_the_uav_rig() -> None:
    rig = SimRig(name="sim", kind="sim")
    m = rig.matcher
    assert (m.algorithm, m.mode, m.min_disparity, m.num_disparities, m.block_size) == (
        "sgbm",
        "sgbm",
        3,
        64,
        5,
    )
    assert (m.p1_value, m.p2_value) == (10 * 25, 32 * 25)
    assert (m.disp12_max_diff, m.pre_filter_cap, m.uniqueness_ratio) == (1, 63, 10)
    assert (m.speckle_window_size, m.speckle_range) == (125, 1)
    assert rig.roi == (0, 120, 752, 240)
    s = rig.scan
    assert (s.num_lines_h, s.num_lines_v, s.range_min, s.range_max) == (11, 5, 1.5, 30.0)
    assert (s.hor_angle_deg, s.ver_angle_deg, s.reducer) == (84, 32, "mode")
    u = UEyePairRig(name="uav", kind="ueye_pair").cameras
    assert (u.width, u.height, u.fps, u.pixel_clock_mhz, u.exposure_ms) == (752, 480, 20, 20, 0.2)
    assert (u.left.id, u.right.id) == (1, 2)


def test_partial_matcher_is_completed_from_its_kind() -> None:
    zed = ZedRig(name="zed", kind="zed", matcher={"num_disparities": 128})
    assert (zed.matcher.algorithm, zed.matcher.block_size, zed.matcher.num_disparities) == (
        "bm",
        21,
        128,
    )
    assert zed.roi is None


def test_every_problem_is_reported_with_its_line(tmp_path: Path) -> None:
    path = tmp_path / "many.yaml"
    path.write_text(
        textwrap.dedent("""\
        rigs:
          - name: uav
            kind: sim
            matcher:
              block_size: 4
          - name: uav
            kind: sim
          - name: Bad_Name
            kind: ueye_pair
            calibration: missing.yaml
          - name: x
            kind: stereo9000
    """)
    )
    assert issues(path) == [
        "many.yaml:5: rigs[0].matcher.block_size: must be odd, got 4",
        "many.yaml:6: rigs[1].name: must be unique, got 'uav' (also rigs[0])",
        "many.yaml:8: rigs[2].name: must match pattern '^[a-z0-9-]+$', got 'Bad_Name'",
        "many.yaml:10: rigs[2].calibration: file not found, got 'missing.yaml'",
        "many.yaml:12: rigs[3].kind: must be one of gige_pair, panoramic_pair, remote, replay, "
        "sim, ueye_pair, uvc_pair, zed, got 'stereo9000'",
    ]


def test_calibration_path_is_relative_to_the_config(tmp_path: Path) -> None:
    (tmp_path / "calib.yaml").write_text("x")
    cfg = load_config(write(tmp_path, "calibration: calib.yaml"))
    assert cfg.rigs[0].calibration == tmp_path / "calib.yaml"


def test_invalid_yaml_names_the_line(tmp_path: Path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("rigs:\n  - name: a\n    kind: [sim\n")
    (line,) = issues(path)
    assert line.startswith("bad.yaml:4: invalid YAML")


def test_empty_and_missing_rigs(tmp_path: Path) -> None:
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    assert issues(empty) == ["empty.yaml:1: empty file: expected a mapping with 'rigs'"]
    none = tmp_path / "none.yaml"
    none.write_text("rigs: []\n")
    assert issues(none) == ["none.yaml:1: rigs: must have at least 1 item, got 0: []"]


def test_check_config_cli(tmp_path: Path) -> None:
    runner = CliRunner()
    bad = write(tmp_path, "matcher:\n  block_size: 4")
    result = runner.invoke(app, ["check-config", str(bad)])
    assert result.exit_code == 2
    assert result.output.strip() == f"{bad}:5: rigs[0].matcher.block_size: must be odd, got 4"
    good = write(tmp_path, "matcher: {block_size: 7}", name="good.yaml")
    result = runner.invoke(app, ["check-config", str(good)])
    assert result.exit_code == 0, result.output
    assert result.output.strip() == (
        "uav: sim, 752x480@20, trigger sim:// 20 Hz, sgbm disparities 3..66 block 7, "
        "roi [0, 120, 752, 240], calibration exact (sim)"
    )


def test_check_config_console_script_exit_codes(tmp_path: Path) -> None:
    bad = write(tmp_path, "scan: {range_min: 3, range_max: 1}")
    proc = subprocess.run(
        [sys.executable, "-m", "rigsync.cli.main", "check-config", str(bad)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert "rigs[0].scan.range_max: must be greater than range_min (3), got 1" in proc.stderr


# -- strict values: numbers are numbers, and finite --------------------------------------

# (block, key, a good value) for fields of every block; the bad values below are derived
# from the field's type, not from the loader's output
INT_FIELDS = [
    ("matcher", "block_size", "7"),
    ("matcher", "num_disparities", "32"),
    ("scan", "num_lines_h", "9"),
    ("obstacles", "outlier_k", "8"),
    ("cameras", "width", "640"),
]
FLOAT_FIELDS = [
    ("scan", "range_max", "20.0"),
    ("scan", "mode_bin_m", "0.1"),
    ("obstacles", "stop_distance_m", "1.0"),
    ("obstacles", "eps0_m", "0.1"),
    ("cameras", "exposure_ms", "1.0"),
    ("trigger", "rate_hz", "10.0"),
    ("sim", "baseline_m", "0.3"),
]


def _block(block: str, key: str, value: str) -> str:
    extra = "port: 'sim://', " if block == "trigger" else ""
    return f"{block}: {{{extra}{key}: {value}}}"


@pytest.mark.parametrize(("block", "key", "good"), INT_FIELDS + FLOAT_FIELDS)
def test_a_number_given_as_text_or_true_is_refused(
    tmp_path: Path, block: str, key: str, good: str
) -> None:
    load_config(write(tmp_path, _block(block, key, good)))  # the control: a number is taken
    want = "a whole number" if (block, key, good) in INT_FIELDS else "a number"
    for value, shown in ((f'"{good}"', repr(good)), ("true", "True"), ("false", "False")):
        path = write(tmp_path, _block(block, key, value))
        assert issues(path) == [f"rig.yaml:4: rigs[0].{block}.{key}: must be {want}, got {shown}"]


@pytest.mark.parametrize(("block", "key", "good"), INT_FIELDS + FLOAT_FIELDS)
def test_infinity_and_nan_are_refused(tmp_path: Path, block: str, key: str, good: str) -> None:
    for value, shown in ((".inf", "inf"), ("-.inf", "-inf"), (".nan", "nan")):
        path = write(tmp_path, _block(block, key, value))
        assert issues(path) == [
            f"rig.yaml:4: rigs[0].{block}.{key}: must be a finite number, got {shown}"
        ]


@pytest.mark.parametrize(("block", "key", "good"), INT_FIELDS)
def test_a_whole_number_field_takes_a_yaml_integer(
    tmp_path: Path, block: str, key: str, good: str
) -> None:
    path = write(tmp_path, _block(block, key, f"{good}.0"))
    assert issues(path) == [
        f"rig.yaml:4: rigs[0].{block}.{key}: must be a whole number, got {float(good)!r}"
    ]


def test_an_integer_is_taken_for_a_float_field(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, "scan: {range_max: 20}\nobstacles: {stop_distance_m: 2}"))
    assert cfg.rigs[0].scan.range_max == 20.0 and cfg.rigs[0].obstacles.stop_distance_m == 2.0


def test_true_false_fields_take_only_true_or_false(tmp_path: Path) -> None:
    assert load_config(write(tmp_path, "obstacles: {enabled: true}")).rigs[0].obstacles.enabled
    for value, shown in (('"yes"', "'yes'"), ("1", "1"), ('"true"', "'true'")):
        path = write(tmp_path, f"obstacles: {{enabled: {value}}}")
        assert issues(path) == [
            f"rig.yaml:4: rigs[0].obstacles.enabled: must be true or false, got {shown}"
        ]


def test_strict_types_keep_lists_as_tuples_and_text_as_paths(tmp_path: Path) -> None:
    (tmp_path / "calib.yaml").write_text("x")
    cfg = load_config(
        write(
            tmp_path,
            "roi: [0, 100, 752, 200]\ncalibration: calib.yaml\n"
            "sim: {distortion: [0, 0, 0, 0, 0], box: {x: [-1, 1], z: 5}}",
        )
    )
    rig = cfg.rigs[0]
    assert rig.roi == (0, 100, 752, 200)
    assert rig.calibration == tmp_path / "calib.yaml"
    assert rig.sim.distortion == (0.0,) * 5 and rig.sim.box.x == (-1.0, 1.0)


def test_a_yaml_date_is_not_taken_for_text(tmp_path: Path) -> None:
    path = write(tmp_path, "calibration: 2024-01-01")
    assert issues(path) == [
        "rig.yaml:4: rigs[0].calibration: YAML reads 2024-01-01 as a date; quote it to give text"
    ]


# -- YAML's own traps ---------------------------------------------------------------------


def test_a_key_given_twice_is_refused_with_both_lines(tmp_path: Path) -> None:
    path = write(tmp_path, "matcher: {block_size: 5}\nscan: {range_max: 20}\nmatcher:\n  p1: 2")
    assert issues(path) == [
        "rig.yaml:6: rigs[0].matcher: given twice, on lines 4 and 6; expected each key once"
    ]
    nested = write(tmp_path, "matcher:\n  block_size: 5\n  block_size: 7")
    assert issues(nested) == [
        "rig.yaml:6: rigs[0].matcher.block_size: given twice, on lines 5 and 6; "
        "expected each key once"
    ]


def test_a_merge_key_may_be_overridden(tmp_path: Path) -> None:
    """``<<: *base`` then a key of its own is YAML's way to override, not a duplicate."""
    path = tmp_path / "merge.yaml"
    path.write_text(
        "base: &base {block_size: 7, num_disparities: 32}\n"
        "rigs:\n  - name: a\n    kind: sim\n    matcher: {<<: *base, block_size: 9}\n"
    )
    with pytest.raises(ConfigError) as info:
        load_config(path)  # "base" is no config key: the merge itself is accepted
    assert [i.format("merge.yaml") for i in info.value.issues] == [
        "merge.yaml:1: base: unknown key; expected one of: rigs, service"
    ]
    path.write_text(
        "rigs:\n  - name: a\n    kind: sim\n    scan: &s {range_max: 20}\n"
        "  - name: b\n    kind: sim\n    matcher: {block_size: 9}\n"
        "    scan: {<<: *s, range_max: 25}\n"
    )
    a, b = load_config(path).rigs
    assert (a.scan.range_max, b.scan.range_max, b.matcher.block_size) == (20.0, 25.0, 9)


def test_an_alias_inside_itself_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "loop.yaml"
    path.write_text("rigs:\n  - &rig\n    name: a\n    kind: sim\n    sim: *rig\n")
    assert issues(path) == [
        "loop.yaml:5: rigs[0].sim: an alias to a node that contains it "
        "(a structure that holds itself); expected plain values"
    ]


def test_aliases_that_expand_without_end_are_refused(tmp_path: Path) -> None:
    rows = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    rows += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, 9)]
    path = tmp_path / "laughs.yaml"
    path.write_text("\n".join(rows) + "\n")
    assert issues(path) == [
        "laughs.yaml:1: the document's aliases expand to more than 100000 values; "
        "expected a rig config"
    ]


def test_a_binary_file_is_refused(tmp_path: Path) -> None:
    png = tmp_path / "image.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)))
    assert issues(png) == [
        "image.png:1: not a UTF-8 text file (byte 0x89 at offset 0); expected a YAML rig config"
    ]
    nul = tmp_path / "nul.yaml"
    nul.write_bytes(b"rigs:\n  - name: a\x00\n")
    assert issues(nul) == [
        "nul.yaml:2: not a YAML text file (character #x0000 at offset 17); "
        "expected a YAML rig config"
    ]


def test_a_newline_in_a_key_stays_on_one_line(tmp_path: Path) -> None:
    path = write(tmp_path, 'matcher: {"block\\nsize": 5}')
    (text,) = issues(path)
    assert "\n" not in text and text.startswith("rig.yaml:4: rigs[0].matcher.block\\nsize: unknown")


def test_shapes_are_named_as_yaml_names_them(tmp_path: Path) -> None:
    top = tmp_path / "top.yaml"
    top.write_text("hello\n")
    assert issues(top) == ["top.yaml:1: must be a mapping, got 'hello'"]
    path = write(tmp_path, "roi: 5\nscan: 3\nsim: {distortion: {a: 1}}")
    assert issues(path) == [
        "rig.yaml:4: rigs[0].roi: must be a list, got 5",
        "rig.yaml:5: rigs[0].scan: must be a mapping, got 3",
        "rig.yaml:6: rigs[0].sim.distortion: must be a list, got {'a': 1}",
    ]
