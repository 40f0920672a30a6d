"""The rigsync command as a new user meets it: help, version, and every bad input
refused with one line that names the flag or file, exit code 2, and nothing done."""

from __future__ import annotations

import errno
import json
import math
import os
import socket
import stat
import subprocess
import sys
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import typer
from rigsync.cli import depth as depth_cli
from rigsync.cli.main import app
from typer.testing import CliRunner

runner = CliRunner()
REPO = Path(__file__).resolve().parents[2]


def stderr_lines(result: Any) -> list[str]:
    return result.stderr.splitlines()


# -- help and version -------------------------------------------------------------------


def test_version_is_the_projects() -> None:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    result = runner.invoke(app, ["version"])
    assert result.exit_code == 0
    assert result.output == f"rigsync {project['version']}\n"


def test_help_of_each_command_stands_alone() -> None:
    for cmd, words in (
        ("serve", ["--config", "--host", "--port", "simulated rig", "debug|info|warning"]),
        ("check-config", ["FILE", "LINE"]),
        ("version", ["version"]),
        ("depth", ["--calib", "--left", "--right", "--out", "--json"]),
    ):
        result = runner.invoke(app, [cmd, "--help"])
        assert result.exit_code == 0
        for w in words:
            assert w in result.output, (cmd, w)


def _commands() -> Iterator[tuple[list[str], Any]]:
    """Every command of the (click) command tree, with the words that invoke it."""

    def walk(cmd: Any, words: list[str]) -> Iterator[tuple[list[str], Any]]:
        yield words, cmd
        for name, sub in getattr(cmd, "commands", {}).items():
            yield from walk(sub, [*words, name])

    yield from walk(typer.main.get_command(app), [])


def test_no_flag_shows_a_value_it_does_not_take() -> None:
    """``--json`` is a switch: its help must not read ``--json <bool>``, whatever the width."""
    commands = list(_commands())
    assert {"serve", "check-config", "version", "depth", "calibrate"} <= {
        w[-1] for w, _ in commands if w
    }
    switches = 0
    for words, cmd in commands:
        result = runner.invoke(app, [*words, "--help"], env={"COLUMNS": "40"})
        assert result.exit_code == 0, words
        assert "<bool>" not in result.output, words
        for param in cmd.params:
            if getattr(param, "is_flag", False) and not param.hidden:
                switches += 1
                name = max(param.opts, key=len)
                assert name in result.output, (words, name)
                following = result.output.split(name, 1)[1].split("\n", 1)[0]
                assert not following.lstrip().startswith("<"), (words, name, following)
    assert switches >= 2  # depth's and calibrate's --json at least


# -- serve: refused before any rig starts -----------------------------------------------


@pytest.fixture
def no_rig(monkeypatch: pytest.MonkeyPatch) -> list[object]:
    """``create_app`` records that it was called and stops the command there, so a
    test sees whether ``serve`` got as far as building the app (and starting rigs)."""
    from rigsync.server import app as app_module

    calls: list[object] = []

    class Started(Exception):
        pass

    def record(config: object = None) -> None:
        calls.append(config)
        raise Started

    monkeypatch.setattr(app_module, "create_app", record)
    return calls


def test_serve_refuses_a_bad_config(tmp_path: Path, no_rig: list[object]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("rigs:\n  - name: a\n    kind: sim\n    matcher: {num_disparities: 20}\n")
    result = runner.invoke(app, ["serve", "--config", str(bad)])
    assert result.exit_code == 2
    assert stderr_lines(result) == [
        f"{bad}:4: rigs[0].matcher.num_disparities: must be divisible by 16, got 20"
    ]
    assert no_rig == []


def test_serve_log_level_is_one_of_the_levels(no_rig: list[object]) -> None:
    result = runner.invoke(app, ["serve", "--log-level", "loud"])
    assert result.exit_code == 2
    errors = [line for line in stderr_lines(result) if line.startswith("Error")]
    assert errors == [
        "Error: Invalid value for '--log-level': expected one of debug, info, warning, error, "
        "critical, got 'loud'"
    ]
    assert "Traceback" not in result.output and no_rig == []
    # the control: a level in any case gets as far as building the app
    from tests.conftest import free_port

    result = runner.invoke(app, ["serve", "--log-level", "WARNING", "--port", str(free_port())])
    assert type(result.exception).__name__ == "Started" and len(no_rig) == 1


def test_serve_refuses_a_host_that_does_not_resolve(no_rig: list[object]) -> None:
    result = runner.invoke(app, ["serve", "--host", "999.1.1.1"])
    assert result.exit_code == 2
    (line,) = stderr_lines(result)
    assert line.startswith("error: --host 999.1.1.1: cannot resolve: ")
    assert "serving" not in result.output and no_rig == []


def test_serve_refuses_a_port_in_use(no_rig: list[object]) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = runner.invoke(app, ["serve", "--host", "127.0.0.1", "--port", str(port)])
    assert result.exit_code == 2
    assert stderr_lines(result) == [
        f"error: --host 127.0.0.1 --port {port}: cannot listen: {os.strerror(errno.EADDRINUSE)}"
    ]
    assert "serving" not in result.output and no_rig == []


# -- depth ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sim_pair(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The sim rig's view of its scene (the box 4.0 m ahead, the wall at 12 m) and its
    exact calibration, as files."""
    from rigsync.calibration.io import save_as
    from rigsync.calibration.model import StereoCalibration
    from rigsync.drivers.sim import Scene, SceneView, SimConfig, stereo_geometry

    root = tmp_path_factory.mktemp("pair")
    cfg = SimConfig()
    g = stereo_geometry(cfg, 752, 480)
    scene = Scene(cfg)
    for name, cam in (("l.png", g.left), ("r.png", g.right)):
        image = (SceneView(scene, cam, 2).render(0.0)[0] * 200).astype(np.uint8)
        cv2.imwrite(str(root / name), image)
    save_as(StereoCalibration.of_geometry(g), root / "calib.yml", "opencv")
    return root


def depth_args(pair: Path, out: Path, *extra: str, left: str | None = None) -> list[str]:
    return [
        "depth",
        "--calib",
        str(pair / "calib.yml"),
        "--left",
        left or str(pair / "l.png"),
        "--right",
        str(pair / "r.png"),
        "--out",
        str(out),
        *extra,
    ]


OUTPUTS = {
    "disparity.png",
    "disparity.npy",
    "depth.png",
    "depth.npy",
    "scans.json",
    "obstacles.json",
}


def depth_with_matcher(sim_pair: Path, tmp_path: Path, name: str, matcher: str) -> np.ndarray:
    """The disparity ``rigsync depth --config`` writes for the pair with a sim
    rig whose ``matcher:`` block is ``{matcher}``."""
    cfg = tmp_path / f"{name}.yaml"
    cfg.write_text(f"rigs:\n  - {{name: sim, kind: sim, matcher: {{{matcher}}}}}\n")
    out = tmp_path / name
    result = runner.invoke(app, depth_args(sim_pair, out, "--config", str(cfg)))
    assert result.exit_code == 0, result.output
    return np.load(out / "disparity.npy")


def test_depth_runs_the_left_right_check_unless_the_config_says(
    sim_pair: Path, tmp_path: Path
) -> None:
    """One pair, no rate to keep: rigsync depth checks every disparity against
    the right view's, which a running rig leaves off; a config's own
    ``lr_check`` wins. What the check keeps is what the unchecked run has
    (the check only removes), and it removes something."""
    from rigsync.depth.params import MatcherParams

    checked = depth_with_matcher(sim_pair, tmp_path, "default", "fill_gap: 0")
    unchecked = depth_with_matcher(sim_pair, tmp_path, "off", "fill_gap: 0, lr_check: false")
    kept = np.isfinite(checked)
    assert np.array_equal(checked[kept], unchecked[kept])
    assert kept.sum() < np.isfinite(unchecked).sum()
    assert MatcherParams().lr_check is False  # a rig's matcher goes without


def test_depth_matches_in_3way_unless_the_config_names_a_mode(
    sim_pair: Path, tmp_path: Path
) -> None:
    """rigsync depth takes SGBM's 3way mode for one pair (docs/tuning.md), though
    the sim kind's preset says ``sgbm``; a mode the config's block names wins."""
    runs = {
        name: depth_with_matcher(sim_pair, tmp_path, name, f"fill_gap: 8{extra}")
        for name, extra in (("default", ""), ("3way", ", mode: 3way"), ("sgbm", ", mode: sgbm"))
    }
    assert np.array_equal(runs["default"], runs["3way"], equal_nan=True)
    assert not np.array_equal(runs["default"], runs["sgbm"], equal_nan=True)


def test_depth_command_writes_every_output(sim_pair: Path, tmp_path: Path) -> None:
    from rigsync.drivers.sim import SimConfig

    out = tmp_path / "out"
    result = runner.invoke(app, [*depth_args(sim_pair, out), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["nearest_obstacle"]["range_m"] == pytest.approx(4.0, rel=0.03)
    assert summary["nearest_obstacle"]["bearing_deg"] > 0  # the box reaches further left
    assert set(summary["timings_ms"]) >= {"rectify", "match", "depth", "scans", "total"}
    depth = cv2.imread(str(out / "depth.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and np.median(depth[230:250, 360:390]) == pytest.approx(
        4000, rel=0.02
    )
    assert np.load(out / "depth.npy").dtype == np.float32
    assert cv2.imread(str(out / "disparity.png")).shape == (480, 752, 3)
    assert np.load(out / "disparity.npy").shape == (480, 752)
    assert set(json.loads((out / "scans.json").read_text())) == {"horizontal", "vertical"}
    assert {p.name for p in out.iterdir()} == OUTPUTS
    obstacles = json.loads((out / "obstacles.json").read_text())
    assert obstacles["obstacles"]

    # The avoidance hint, derived from the scene and depth.obstacles.avoidance_hint's rule
    # (defaults: stop distance 0.5 m, free sectors at least 10 deg, clear beyond half of
    # the scan's 30 m): the box at 4 m is beyond the stop distance, so no reverse; the
    # wall at z = 12 m lies at range 12 / cos(bearing), beyond the 15 m clear range only
    # where |bearing| > acos(12 / 15) = 36.9 deg, leaving at most 42 - 36.9 = 5.1 deg free
    # at each edge of the 84 deg scan (a little more where the far wall's depth is noisy):
    # no sector 10 deg wide, so the rig must stop.
    cfg = SimConfig()
    assert cfg.box is not None and cfg.wall_distance_m == 12.0
    free_edge = 84 / 2 - math.degrees(math.acos(cfg.wall_distance_m / (30 / 2)))
    assert free_edge < 10
    hint = obstacles["avoidance"]
    assert hint == summary["avoidance"]
    assert hint["action"] == "stop"
    assert hint["nearest_m"] == pytest.approx(cfg.box.z, rel=0.03)
    assert hint["widest_sector_deg"] < 10


@pytest.fixture
def no_compute(monkeypatch: pytest.MonkeyPatch) -> list[object]:
    """Records whether ``rigsync depth`` got as far as building the pipeline."""
    calls: list[object] = []
    real = depth_cli.Pipeline.from_files

    def record(*args: object, **kwargs: object) -> object:
        calls.append(args)
        return real(*args, **kwargs)

    monkeypatch.setattr(depth_cli.Pipeline, "from_files", record)
    return calls


def test_depth_refuses_an_out_that_is_a_file(
    sim_pair: Path, tmp_path: Path, no_compute: list[object]
) -> None:
    out = tmp_path / "taken"
    out.write_text("keep me")
    result = runner.invoke(app, depth_args(sim_pair, out))
    assert result.exit_code == 2
    assert stderr_lines(result) == [
        f"error: --out {out}: is a file, expected a folder (created if missing)"
    ]
    assert out.read_text() == "keep me" and sorted(p.name for p in tmp_path.iterdir()) == ["taken"]
    assert no_compute == []


def test_depth_refuses_an_out_under_a_file(
    sim_pair: Path, tmp_path: Path, no_compute: list[object]
) -> None:
    parent = tmp_path / "file"
    parent.write_text("keep me")
    out = parent / "a" / "b"
    result = runner.invoke(app, depth_args(sim_pair, out))
    assert result.exit_code == 2
    assert stderr_lines(result) == [f"error: --out {out}: {parent} is a file, expected a folder"]
    assert parent.read_text() == "keep me" and no_compute == []


def test_depth_refuses_an_out_it_cannot_write(
    sim_pair: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, no_compute: list[object]
) -> None:
    """Root writes anywhere, so the refusal is shown with the checks made to fail: the
    permission check (before any work) and the folder's creation (after it)."""
    real_access = os.access
    monkeypatch.setattr(
        os, "access", lambda p, mode: False if Path(p) == tmp_path else real_access(p, mode)
    )
    out = tmp_path / "new"
    result = runner.invoke(app, depth_args(sim_pair, out))
    assert result.exit_code == 2
    assert stderr_lines(result) == [
        f"error: --out {out}: {tmp_path} is not writable, expected a folder it can write to"
    ]
    assert not out.exists() and no_compute == []
    monkeypatch.setattr(os, "access", real_access)

    def refuse(self: Path, *args: object, **kwargs: object) -> None:
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "mkdir", refuse)
    result = runner.invoke(app, depth_args(sim_pair, out))
    assert result.exit_code == 2
    assert stderr_lines(result) == [
        f"error: --out {out}: cannot create the folder: Permission denied"
    ]
    assert not out.exists()


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux's /proc")
def test_depth_refuses_an_out_where_no_folder_can_be_made(sim_pair: Path) -> None:
    """/proc takes no new folders, not even from root."""
    out = Path("/proc/rigsync-no-such-folder/out")
    result = runner.invoke(app, depth_args(sim_pair, out))
    assert result.exit_code == 2
    (line,) = stderr_lines(result)
    assert line.startswith(f"error: --out {out}: ")
    assert not out.parent.exists()


def test_a_missing_image_is_one_line_without_opencvs_log(tmp_path: Path, sim_pair: Path) -> None:
    missing = tmp_path / "nope.png"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "rigsync.cli.main",
            *depth_args(sim_pair, tmp_path / "out", left=str(missing)),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [f"error: --left {missing}: no such file"]
    assert proc.stdout == "" and not (tmp_path / "out").exists()


@pytest.mark.parametrize("name", ["[/]nope.png", "[bold]nope.png", "[red]x[/red].png"])
def test_user_text_is_never_markup(tmp_path: Path, sim_pair: Path, name: str) -> None:
    missing = tmp_path / name
    result = runner.invoke(app, depth_args(sim_pair, tmp_path / "out", left=str(missing)))
    assert result.exit_code == 2
    assert stderr_lines(result) == [f"error: --left {missing}: no such file"]
    config = tmp_path / name.replace(".png", ".yaml")  # "[/]" holds a folder "["
    config.parent.mkdir(exist_ok=True)
    config.write_text("rigs:\n  - name: a\n    kind: sim\n    matcher: {block_size: 4}\n")
    result = runner.invoke(app, ["check-config", str(config)])
    assert result.exit_code == 2
    assert stderr_lines(result) == [f"{config}:4: rigs[0].matcher.block_size: must be odd, got 4"]


def test_errors_stay_on_one_line_in_a_narrow_terminal_with_a_long_path(
    tmp_path: Path, sim_pair: Path
) -> None:
    deep = tmp_path / ("a-long-folder-name-" * 3) / ("another-long-folder-" * 3)
    deep.mkdir(parents=True)
    missing = deep / "nope.png"
    config = deep / "rig.yaml"
    config.write_text("rigs:\n  - name: a\n    kind: sim\n    matcher: {block_size: 4}\n")
    assert len(str(missing)) > 150 and len(str(config)) > 150
    env = {**os.environ, "COLUMNS": "40"}
    cli = [sys.executable, "-m", "rigsync.cli.main"]
    for args, want in (
        (depth_args(sim_pair, deep / "out", left=str(missing)), f"error: --left {missing}: "),
        (["check-config", str(config)], f"{config}:4: rigs[0].matcher.block_size: must be odd"),
        (depth_args(sim_pair, config), f"error: --out {config}: is a file"),
    ):
        proc = subprocess.run([*cli, *args], capture_output=True, text=True, check=False, env=env)
        assert proc.returncode == 2, proc.stderr
        (line,) = proc.stderr.splitlines()
        assert line.startswith(want)


def test_serve_with_a_bad_token_in_the_environment_says_so_in_one_line(tmp_path: Path) -> None:
    env = {
        **os.environ,
        "RIGSYNC_TOKEN": "tok123",
        "RIGSYNC_TOKEN_FILE": str(tmp_path / "token"),
    }
    from tests.conftest import free_port

    cmd = [sys.executable, "-m", "rigsync.cli.main", "serve", "--port", str(free_port())]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=60)
    assert proc.returncode == 2, proc.stderr
    (line,) = proc.stderr.splitlines()
    assert line.startswith("error: RIGSYNC_TOKEN: expected a token of at least 16 characters")
    assert "tok123" not in line  # a secret is not echoed


def test_json_output_is_one_line_whatever_the_width(sim_pair: Path, tmp_path: Path) -> None:
    deep = tmp_path / ("a-long-folder-name-" * 8)
    result = runner.invoke(app, [*depth_args(sim_pair, deep), "--json"], env={"COLUMNS": "40"})
    assert result.exit_code == 0, result.output
    (line,) = result.stdout.splitlines()
    assert len(line) > 40 and json.loads(line)["out"] == str(deep)


@pytest.mark.parametrize(("umask", "mode"), [(0o022, 0o644), (0o077, 0o600)])
def test_depth_outputs_have_the_mode_a_plain_open_would(
    sim_pair: Path, tmp_path: Path, umask: int, mode: int
) -> None:
    out = tmp_path / "out"
    old = os.umask(umask)
    try:
        result = runner.invoke(app, depth_args(sim_pair, out))
        control = tmp_path / "control"
        control.write_text("x")
    finally:
        os.umask(old)
    assert result.exit_code == 0, result.output
    assert stat.S_IMODE(control.stat().st_mode) == mode  # what open() gives under this umask
    modes = {p.name: oct(stat.S_IMODE(p.stat().st_mode)) for p in out.iterdir()}
    assert modes == {name: oct(mode) for name in OUTPUTS}


def test_depth_holds_its_config_to_the_rig_config_rules(
    sim_pair: Path, tmp_path: Path, no_compute: list[object]
) -> None:
    config = tmp_path / "rig.yaml"
    config.write_text('rigs:\n  - name: a\n    kind: sim\n    scan: {range_max: "20"}\n')
    out = tmp_path / "out"
    result = runner.invoke(app, depth_args(sim_pair, out, "--config", str(config)))
    assert result.exit_code == 2
    assert stderr_lines(result) == [
        f"{config}:4: rigs[0].scan.range_max: must be a number, got '20'"
    ]
    config.write_text("rigs:\n  - name: a\n    kind: sim\n  - name: b\n    kind: sim\n")
    result = runner.invoke(app, depth_args(sim_pair, out, "--config", str(config), "--rig", "c"))
    assert result.exit_code == 2
    assert stderr_lines(result) == [
        f"error: --rig 'c': not in --config {config}, expected one of a, b"
    ]
    result = runner.invoke(app, depth_args(sim_pair, out, "--config", str(config)))
    assert stderr_lines(result) == [f"error: --config {config} has rigs a, b: name one with --rig"]
    assert no_compute == [] and not out.exists()
    # the control: the same config with a rig named is taken
    result = runner.invoke(app, depth_args(sim_pair, out, "--config", str(config), "--rig", "b"))
    assert result.exit_code == 0, result.output
    assert len(no_compute) == 1


def test_depth_refuses_views_of_two_sizes(sim_pair: Path, tmp_path: Path) -> None:
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((240, 376), np.uint8))
    result = runner.invoke(app, depth_args(sim_pair, tmp_path / "out", left=str(small)))
    assert result.exit_code == 2
    assert stderr_lines(result) == ["error: --left is 376x240 but --right is 752x480"]
    assert not (tmp_path / "out").exists()


def test_depth_of_a_covered_camera_is_blind_not_free(sim_pair: Path, tmp_path: Path) -> None:
    """A black left view: no depth anywhere, the hint unknown, and the reason
    said; never 99 % valid at 29.5 m and a sector to steer into."""
    black = tmp_path / "black.png"
    cv2.imwrite(str(black), np.zeros((480, 752), np.uint8))
    result = runner.invoke(app, depth_args(sim_pair, tmp_path / "out", "--json", left=str(black)))
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["blind"].startswith("left view uniform")
    assert summary["valid_fraction"] == 0.0
    assert summary["avoidance"]["action"] == "unknown"
    assert summary["nearest_scan_return"] is None
    text = runner.invoke(app, depth_args(sim_pair, tmp_path / "out2", left=str(black)))
    assert f"{tmp_path / 'out2'}: blind pair: {summary['blind']}" in text.stdout.splitlines()
