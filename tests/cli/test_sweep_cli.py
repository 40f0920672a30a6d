"""rigsync sweep / evaluate-cloud as a person runs them (on a typer app of their own)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import typer
from rigsync.calibration.io import save_calibration
from rigsync.cli import sweep as sweep_cli
from rigsync.depth.evaluate import render_sim, write_pfm
from typer.testing import CliRunner

pytestmark = pytest.mark.slow  # runs a rig or a whole pipeline: not in make test-fast

W, H = 376, 240
runner = CliRunner()


def make_app() -> typer.Typer:
    app = typer.Typer(add_completion=False, rich_markup_mode=None)
    sweep_cli.register(app)
    return app


APP = make_app()


@pytest.fixture(scope="module")
def figures() -> list:
    """Every figure the module's sweeps save: (file name, figure)."""
    return []


@pytest.fixture(scope="module")
def sim_sweep(tmp_path_factory, figures) -> Path:
    """A 2 x 2 sweep on the sim pair with two reference regions: the box's
    front face (4 m) and the wall (12 m)."""
    out = tmp_path_factory.mktemp("sweep") / "out"
    ref = out.parent / "ref.csv"
    # rectified left pixels: the image centre is on the box, column 30 on the wall
    ref.write_text(
        f"u,v,distance_m,w,h,label\n{W // 2},{H // 2},4.0,9,9,box\n30,{H // 2},12.0,9,9,wall\n"
    )
    saved = sweep_cli._save
    mp = pytest.MonkeyPatch()
    mp.setattr(
        sweep_cli, "_save", lambda fig, path: (figures.append((path.name, fig)), saved(fig, path))
    )
    try:
        res = runner.invoke(
            APP,
            [
                "sweep",
                "--rig",
                "sim",
                "--param",
                "block_size=5,11",
                "--param",
                "num_disparities=64,128",
                "--repeat",
                "1",
                "--width",
                str(W),
                "--height",
                str(H),
                "--reference",
                str(ref),
                "--out",
                str(out),
            ],
        )
    finally:
        mp.undo()
    assert res.exit_code == 0, res.output
    return out


def test_sweep_json_has_every_combination_timed_and_scored(sim_sweep: Path) -> None:
    doc = json.loads((sim_sweep / "sweep.json").read_text())
    combos = [(r["params"]["block_size"], r["params"]["num_disparities"]) for r in doc["runs"]]
    assert combos == [(5, 64), (5, 128), (11, 64), (11, 128)]
    assert doc["grid"] == {"block_size": [5, 11], "num_disparities": [64, 128]}
    assert doc["roi"] == [0, H // 4, W, H // 2]  # the sim rig's (the UAV rig's) band
    for run in doc["runs"]:
        assert set(run["timings_ms"]) == {"load", "rectify", "match", "depth", "scans", "total"}
        parts = sum(v for k, v in run["timings_ms"].items() if k != "total")
        assert 0 < parts <= run["timings_ms"]["total"] * 1.001
        m = run["metrics"]
        # the sim rig's SGBM on its own scene: nearly every pixel, nearly all right
        assert m["density"] > 0.9 and m["within_3px"] > 0.9 and m["noise"] < 0.05
        assert 0 < m["rmse_px"] < 2
        assert m["within_1px"] <= m["within_3px"] <= m["density"]
        refs = {r["label"]: r for r in run["references"]}
        assert refs["box"]["depth_m"] == pytest.approx(4.0, rel=0.03)
        assert refs["wall"]["depth_m"] == pytest.approx(12.0, rel=0.06)
        assert refs["box"]["disparity_px"] > 2 * refs["wall"]["disparity_px"]
        assert m["ref_found"] == 1.0


def test_sweep_csv_is_the_json_row_by_row(sim_sweep: Path) -> None:
    doc = json.loads((sim_sweep / "sweep.json").read_text())
    with (sim_sweep / "sweep.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4
    for row, run in zip(rows, doc["runs"], strict=True):
        assert int(row["params.block_size"]) == run["params"]["block_size"]
        for stage, ms in run["timings_ms"].items():
            assert float(row[f"timings_ms.{stage}"]) == pytest.approx(ms)
        for name, value in run["metrics"].items():
            assert float(row[f"metrics.{name}"]) == pytest.approx(value)


def test_plots_are_pngs_with_every_axis_labelled_with_a_unit(sim_sweep: Path, figures) -> None:
    doc = json.loads((sim_sweep / "sweep.json").read_text())
    expected = {
        "time_vs_block_size.png",
        "time_vs_num_disparities.png",
        "quality_vs_block_size.png",
        "quality_vs_num_disparities.png",
        "disparity_vs_distance.png",
    }
    assert set(doc["plots"]) == expected
    assert {name for name, _ in figures} == expected
    for name in expected:
        img = cv2.imread(str(sim_sweep / name))
        assert img is not None and img.shape[0] > 200 and img.shape[1] > 300
        drawn = (img < 200).any(axis=2).mean()
        assert 0.01 < drawn < 0.5  # drawn on, not blank and not a solid block
    for name, fig in figures:
        for ax in fig.axes:
            if not ax.get_visible():
                continue
            for label in (ax.get_xlabel(), ax.get_ylabel()):
                assert label.endswith(")") and "(" in label, f"{name}: {label!r} has no unit"
            assert ax.lines, f"{name}: an empty panel"
    time_fig = dict(figures)["time_vs_block_size.png"]
    ylabels = [ax.get_ylabel() for ax in time_fig.axes if ax.get_visible()]
    assert ylabels == [
        f"{s} time (ms)" for s in ("load", "rectify", "match", "depth", "scans", "total")
    ]
    # one line per value of the other parameter, through both block sizes
    match_ax = time_fig.axes[2]
    assert [list(line.get_xdata()) for line in match_ax.lines] == [[5.0, 11.0], [5.0, 11.0]]


def test_sweep_on_files_uses_the_given_truth(tmp_path: Path) -> None:
    """--calib --left --right --truth: a PFM truth in the rectified frame
    scores the pair; the same truth 5 px off scores it as wrong."""
    pair = render_sim(W, H)
    left, right = pair.capture()
    cv2.imwrite(str(tmp_path / "l.png"), left)
    cv2.imwrite(str(tmp_path / "r.png"), right)
    save_calibration(tmp_path / "calib.yaml", pair.calibration)
    truth = np.where(pair.nonoccluded, pair.truth_disparity, np.inf).astype(np.float32)
    write_pfm(tmp_path / "disp0.pfm", truth)
    write_pfm(tmp_path / "off.pfm", truth + 5)
    within, bad = {}, {}
    for name in ("disp0", "off"):
        out = tmp_path / name
        res = runner.invoke(
            APP,
            [
                "sweep",
                "--calib",
                str(tmp_path / "calib.yaml"),
                "--left",
                str(tmp_path / "l.png"),
                "--right",
                str(tmp_path / "r.png"),
                "--truth",
                str(tmp_path / f"{name}.pfm"),
                "--roi",
                "uav",
                "--param",
                "algorithm=bm,sgbm",
                "--repeat",
                "1",
                "--quiet",
                "--out",
                str(out),
            ],
        )
        assert res.exit_code == 0, res.output
        runs = json.loads((out / "sweep.json").read_text())["runs"]
        assert [r["params"]["algorithm"] for r in runs] == ["bm", "sgbm"]
        within[name] = [r["metrics"]["within_3px"] for r in runs]
        bad[name] = [r["metrics"]["bad_2px"] for r in runs]
    assert min(within["disp0"]) > 0.8
    assert max(within["off"]) < 0.1
    # the Middlebury-style figures: 5 px off is bad at 2 px for (nearly) every pixel
    assert max(bad["disp0"]) < 0.1
    assert min(bad["off"]) > 0.9


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--rig", "sim", "--param", "blocksize=5"], "'blocksize' is no matcher key"),
        (["--rig", "sim", "--param", "block_size=4,5"], "block_size=4: block_size: must be odd"),
        (["--rig", "ueye", "--param", "block_size=5"], "--rig 'ueye': expected 'sim'"),
        (["--param", "block_size=5"], "give --rig sim, --recording, or all of --calib, --left and"),
        (
            ["--rig", "sim", "--calib", "c.yaml", "--param", "block_size=5"],
            "give one source, not both",
        ),
        (
            ["--rig", "sim", "--param", "block_size=5", "--param", "block_size=7"],
            "--param block_size: given twice",
        ),
        (["--rig", "sim", "--param", "block_size=5", "--roi", "1,2,3"], "--roi '1,2,3': expected"),
        (
            [
                "--calib",
                "c",
                "--left",
                "l",
                "--right",
                "r",
                "--right-gain",
                "0.5",
                "--param",
                "block_size=5",
            ],
            "--right-gain: only for --rig sim",
        ),
        # no longer than the service waits for a pair (routes.deps.WAIT_MAX_S)
        (["--url", "http://x", "--rig", "r", "--wait-s", "60"], "--wait-s"),
    ],
)
def test_bad_arguments_are_refused_with_the_flag(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, args, message
) -> None:
    monkeypatch.chdir(tmp_path)
    for name in ("c", "l", "r"):  # files, so that the flag under test is what is refused
        (tmp_path / name).write_bytes(b"")
    res = runner.invoke(
        APP, ["sweep", *args, "--width", "128", "--height", "96", "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 2, res.output
    assert message in res.output
    assert not (tmp_path / "o").exists()


def test_evaluate_cloud_json_and_table() -> None:
    # 40 % of a half-size view: the point spacing of the default 10 % of a full-size one
    size = ["--width", str(W), "--height", str(H), "--fraction", "0.4"]
    res = runner.invoke(APP, ["evaluate-cloud", *size, "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    rows = {r["filter"]: r for r in doc["filters"]}
    assert set(rows) == {
        "statistical",
        "statistical (depth-scaled)",
        "dbscan",
        "depth-adaptive dbscan",
        "optics",
    }
    assert doc["cloud"]["injected"] == round(0.05 * (doc["cloud"]["points"] / 1.05))
    for r in rows.values():
        assert 0.0 <= r["object_preservation"] <= 1.0 and 0.0 <= r["noise_removal"] <= 1.0
    assert rows["depth-adaptive dbscan"]["object_preservation"] > 0.97
    assert rows["depth-adaptive dbscan"]["noise_removal"] > 0.9
    grid = doc["grid"]  # every 2nd pixel at 0.4, a twentieth of its samples replaced
    assert grid["params"]["stride"] == 2 and grid["filter"] == "depth-adaptive dbscan, image grid"
    assert grid["cloud"]["injected"] == round(0.05 * grid["cloud"]["points"])
    assert grid["object_preservation"] > 0.97 and grid["noise_removal"] > 0.9
    assert grid["kept"] <= grid["cloud"]["points"] - grid["cloud"]["injected_off_surface"] * 0.9
    table = runner.invoke(APP, ["evaluate-cloud", *size[:4], "--fraction", "0.05"])
    assert table.exit_code == 0, table.output
    assert "depth-adaptive dbscan" in table.output and "noise removal" in table.output
    assert "image grid" in table.output
    bad = runner.invoke(APP, ["evaluate-cloud", "--outliers", "1.5"])
    assert bad.exit_code == 2 and "--outliers 1.5: expected a share in [0, 1)" in bad.output


def test_sweep_over_a_live_rigs_pairs(tmp_path: Path) -> None:
    """--url --rig: distinct pairs fetched from the real service's sim rig
    (752x480, its exact calibration), swept offline; the box 4 m ahead is
    measured through the reference file."""
    from rigsync.calibration.model import StereoCalibration
    from rigsync.drivers.sim import SimConfig, stereo_geometry

    from tests.serving import TOKEN, serve

    calib = tmp_path / "sim.yaml"
    save_calibration(calib, StereoCalibration.of_geometry(stereo_geometry(SimConfig(), 752, 480)))
    ref = tmp_path / "ref.csv"
    ref.write_text("u,v,distance_m,w,h\n376,240,4.0,9,9\n")
    out = tmp_path / "live"
    with serve(rate_hz=5.0) as running:  # 3 pairs to read, not 20 a second
        res = runner.invoke(
            APP,
            [
                "sweep",
                "--url",
                running.url,
                "--rig",
                "sim",
                "--calib",
                str(calib),
                "--token",
                TOKEN,
                "--pairs",
                "3",
                "--roi",
                "uav",
                "--reference",
                str(ref),
                "--param",
                "algorithm=bm,sgbm",
                "--repeat",
                "2",
                "--quiet",
                "--out",
                str(out),
            ],
        )
        assert res.exit_code == 0, res.output
        missing = runner.invoke(
            APP,
            [
                "sweep",
                "--url",
                running.url,
                "--rig",
                "nope",
                "--calib",
                str(calib),
                "--token",
                TOKEN,
                "--param",
                "block_size=5",
                "--out",
                str(tmp_path / "x"),
            ],
        )
    doc = json.loads((out / "sweep.json").read_text())
    seqs = [int(s) for s in doc["source"].split("(pairs ")[1].rstrip(")").split(", ")]
    assert len(seqs) == 3 and seqs == sorted(set(seqs))  # three distinct pairs, in order
    assert doc["image_size"] == [752, 480]
    for run in doc["runs"]:
        assert run["metrics"]["valid_fraction"] > 0.5
        assert run["references"][0]["depth_m"] == pytest.approx(4.0, rel=0.03)
        assert "rmse_px" not in run["metrics"]  # a live rig has no truth
    assert missing.exit_code == 2
    assert "GET /rigs/nope/images/pair/latest: 404" in missing.output


def test_the_live_wait_limit_is_the_services() -> None:
    from rigsync.cli.sweep import LIVE_WAIT_MAX_S
    from rigsync.server.routes.deps import WAIT_MAX_S

    assert LIVE_WAIT_MAX_S == WAIT_MAX_S


def test_sweep_over_a_recordings_pairs(tmp_path: Path) -> None:
    """--recording: pairs spread over an MCAP recording (rigsync record of the
    small sim rig), swept with the calibration, matcher and ROI it was
    recorded with."""
    import subprocess
    import sys

    import mcap.reader
    from mcap_ros2.decoder import DecoderFactory

    cfg = tmp_path / "rigs.yaml"
    cfg.write_text(
        "rigs:\n  - kind: sim\n    name: sim\n"
        f"    cameras: {{width: {W}, height: {H}}}\n"
        '    trigger: {port: "sim://", rate_hz: 10.0}\n    sim: {supersample: 1}\n'
    )
    flight = tmp_path / "flight.mcap"
    record = [sys.executable, "-m", "rigsync.cli.main", "record", "--config", str(cfg)]
    done = subprocess.run(
        [*record, "--pairs", "7", "-o", str(flight)], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    with flight.open("rb") as f:  # read with Foxglove's reader and decoder
        reader = mcap.reader.make_reader(f, decoder_factories=[DecoderFactory()])
        messages = list(reader.iter_decoded_messages())
    seqs = [m.sequence for _, c, m, _ in messages if c.topic == "/sim/left/image_raw"]
    recorded = next(json.loads(d.data) for _, c, _, d in messages if c.topic.endswith("/settings"))
    ref = tmp_path / "ref.csv"
    ref.write_text(f"u,v,distance_m,w,h\n{W // 2},{H // 2},4.0,9,9\n")
    out = tmp_path / "swept"
    res = runner.invoke(
        APP,
        [
            *("sweep", "--recording", str(flight), "--pairs", "3"),
            *("--param", "block_size=5,9", "--reference", str(ref)),
            *("--repeat", "1", "--quiet", "--out", str(out)),
        ],
    )
    assert res.exit_code == 0, res.output
    doc = json.loads((out / "sweep.json").read_text())
    swept = [int(s) for s in doc["source"].split("(pairs ")[1].rstrip(")").split(", ")]
    # three recorded pairs, the first and the last among them
    assert len(swept) == 3 and swept[0] == seqs[0] and swept[-1] == seqs[-1]
    assert set(swept) <= set(seqs)
    assert doc["image_size"] == [W, H]
    # what the rig was recorded with: its matcher under the grid, its ROI
    assert doc["base_matcher"] == recorded["matcher"] and doc["roi"] == recorded["roi"]
    assert [run["params"]["block_size"] for run in doc["runs"]] == [5, 9]
    for run in doc["runs"]:
        assert run["metrics"]["valid_fraction"] > 0.3
        assert run["references"][0]["depth_m"] == pytest.approx(4.0, rel=0.05)
    # one source at a time, and a file that is no recording is named
    both = runner.invoke(
        APP,
        [
            *("sweep", "--recording", str(flight), "--rig", "sim", "--param", "block_size=5"),
            *("--out", str(tmp_path / "b")),
        ],
    )
    assert both.exit_code == 2 and "--recording: the pairs come from the recording" in both.output
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file")
    bad = runner.invoke(
        APP,
        [
            *("sweep", "--recording", str(junk), "--param", "block_size=5"),
            *("--out", str(tmp_path / "j")),
        ],
    )
    assert bad.exit_code == 2 and "is not a readable MCAP recording" in bad.output
