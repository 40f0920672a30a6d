"""The benchmark scripts run and print the JSON their readers expect (their
timings are measured by running them, not here)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run(script: str, *args: str) -> dict:
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / script), *args],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        cwd=ROOT,
    )
    assert out.returncode == 0, f"{script} exited with {out.returncode}:\n{out.stderr}"
    return json.loads(out.stdout)


def positive(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0


def test_pipeline_benchmark_reports_every_variant_and_the_rig_run() -> None:
    report = run(
        "pipeline.py", "--quick", "--iterations", "2", "--rig-seconds", "3", "--rig-modes", "2xauto"
    )
    assert set(report) == {"machine", "configs", "clustering", "rig"}
    (uav,) = report["configs"]
    assert positive(uav["bare_opencv_ms"])
    variants = {"default", "left_edge_none", "one_strip", "texture_checks_off"}
    assert {k for k in uav if k.startswith("pipeline_")} == {f"pipeline_{v}" for v in variants}
    for variant in variants:
        entry = uav[f"pipeline_{variant}"]
        assert positive(entry["ratio_to_bare"]) and positive(entry["total_ms"])
        assert positive(entry["fps"])
        stages = entry["stages_ms"]
        assert set(stages) == {"rectify", "match", "depth", "scans", "total"}
        assert all(positive(v) for v in stages.values())
        # medians: each stage is part of every pair's total, so its median is too
        assert all(v <= stages["total"] for v in stages.values())
    assert uav["pipeline_one_strip"]["strips"] == 1
    assert uav["pipeline_texture_checks_off"]["changes"]["min_contrast"] == 0
    clusters = report["clustering"]
    assert (clusters["clusters"], positive(clusters["best_ms"])) == (3, True)
    assert clusters["points"] == pytest.approx(30_000, rel=0.01)
    methods = clusters["obstacles_from_depth"]
    assert set(methods) == {"grid", "cloud"}
    # the frame's wall, block and post, whichever way they are clustered
    assert all(m["obstacles"] == 3 and positive(m["median_ms"]) for m in methods.values())
    ratio = methods["grid"]["median_ms"] / methods["cloud"]["median_ms"]  # of 0.1 ms roundings
    assert clusters["obstacles_grid_to_cloud"] == pytest.approx(ratio, rel=0.05, abs=0.002)
    (rig,) = report["rig"]
    assert (rig["workers"], rig["strips"]) == (2, "auto")
    assert positive(rig["processed_per_s"]) and positive(rig["pairs_per_s"])
    counts = rig["counts"]
    assert all(isinstance(v, int) and v >= 0 for v in counts.values())
    assert rig["pipeline_drops"] == counts["pipeline_drops"]
    # every pair of the window is processed, dropped or failed, but for the few
    # in flight at its two ends: a drop counted twice or not at all shows here
    accounted = (
        counts["processed"]
        + counts["pipeline_drops"]
        + counts["process_errors"]
        + counts["publish_errors"]
    )
    assert counts["processed"] > 0
    assert abs(counts["pairs"] - accounted) <= rig["in_flight_max"]
    budget = rig["budget_ms"]
    assert set(budget) == {"frames", "waiting", "processing", "total"}
    # the sim's frames are complete exposure + read-out + transfer after the pulse
    assert budget["frames"]["p50"] == pytest.approx(0.2 + 18.0 + 2.0, abs=0.5)
    assert positive(budget["processing"]["p50"]) and budget["waiting"]["p50"] >= 0
    assert budget["total"]["p50"] >= budget["frames"]["p50"] + budget["processing"]["p50"] - 1.0


def test_calibration_benchmark_compares_with_opencv_and_the_truth() -> None:
    report = run("stereo_calibration.py", "--views", "8")
    assert report["pairs_detected"] == 8
    assert report["rigsync"]["rms"] < 0.2
    assert abs(report["rigsync"]["vs_truth"]["baseline_pct"]) < 0.5
    assert report["opencv_stereo_calib_sample"]["views_used"] > 0
    assert report["ratio_rms"] > 0


def test_calibration_benchmark_judges_held_out_pairs_with_opencvs_corners() -> None:
    """--holdout: every other pair calibrated, the rest judged; the sim's sharp
    boards rectify to a fraction of a pixel either way, and the ratios are
    the figures' own."""
    report = run("stereo_calibration.py", "--views", "10", "--holdout")["holdout"]
    assert report["pairs_calibrated"] == 5 and report["pairs_judged"] == 5
    mine = report["rigsync"]["heldout_row_err_px"]
    theirs = report["opencv_stereo_calib_sample"]["heldout_row_err_px"]
    assert 0 < mine["median"] <= mine["p95"] < 0.5
    assert 0 < theirs["median"] <= theirs["p95"] < 0.5
    assert report["ratio_median"] == pytest.approx(mine["median"] / theirs["median"])
    assert report["ratio_p95"] == pytest.approx(mine["p95"] / theirs["p95"])
    assert positive(report["ratio_seconds"])


def test_service_clients_benchmark_reports_each_phase() -> None:
    endpoints = ["/rigs/sim/obstacles/latest", "/rigs/sim/scans/latest"]
    report = run(
        "service_clients.py", "--clients", "2", "--seconds", "1", "--endpoints", *endpoints
    )
    assert positive(report["idle_pairs_per_s"])
    assert [p["endpoint"] for p in report["phases"]] == endpoints
    for p in report["phases"]:
        assert p["clients"] == 2 and p["failed"] == 0
        assert positive(p["requests_per_s"]) and positive(p["pairs_per_s"])
        assert p["ratio_to_idle"] == pytest.approx(p["pairs_per_s"] / report["idle_pairs_per_s"])
        cpu = p["cpu_cores"]
        assert positive(cpu["server"]) and positive(cpu["clients"])  # each measured apart
        assert cpu["server"] + cpu["clients"] <= (os.cpu_count() or 1) + 0.1


def test_pairing_benchmark_reports_every_strategy() -> None:
    report = run("pairing.py", "--exposures", "300", "--repeat", "1")
    kinds = {"trigger", "frame_counter", "free_run", "free_run_bounded", "side_by_side"}
    assert set(report["strategies"]) == kinds
    for kind, s in report["strategies"].items():
        # 300 exposures, 5 % drops per side: most pair, never more than exposures
        assert 200 < s["pairs"] <= 300, kind
        assert s["pairs"] <= s["frames"] <= 2 * 300
        assert positive(s["pairs_per_s"]) and positive(s["us_per_pair"])
        assert s["pairs_per_s"] * s["us_per_pair"] == pytest.approx(1e6)
        assert positive(s["latency_us"]["p50"]) and s["latency_us"]["p99"] >= s["latency_us"]["p50"]
        wait = s["wait_ms"]
        assert all(math.isfinite(v) and v >= 0 for v in wait.values())
    # approximate time waits for the earlier side's next frame: about a period
    assert 20 < report["strategies"]["free_run"]["wait_ms"]["p50"] < 45
    assert report["strategies"]["free_run_bounded"]["wait_ms"]["p99"] == 0


def test_trigger_clock_benchmark_compares_the_model_with_arrival_times() -> None:
    report = run("trigger_clock.py", "--seeds", "2", "--seconds", "20")
    assert report["pulses"] == 2 * (400 - 40)  # 20 Hz, the first 2 s are warm-up
    model, naive = report["model"], report["naive_arrival"]
    for s in (model, naive):
        assert positive(s["p50_ms"]) and s["p50_ms"] <= s["p99_ms"] <= s["max_ms"]
    # latencies are 0.1-4 ms and worse: arrival times are off by about 2 ms at p50
    assert 1.5 < naive["p50_ms"] < 2.5
    assert model["p50_ms"] < naive["p50_ms"] / 5
    assert report["ratio_naive_to_model"]["p50_ms"] == pytest.approx(
        naive["p50_ms"] / model["p50_ms"], rel=0.01
    )
    assert report["meets_target"] == (model["p99_ms"] <= 0.2)
    for seed in report["per_seed"]:
        assert seed["fitted_ppm"] == pytest.approx(seed["true_ppm"], abs=10)


def test_odometry_benchmark_reports_each_estimator() -> None:
    report = run(
        "odometry.py",
        *("--pairs", "50", "--width", "320", "--height", "240"),
        *("--estimators", "pnp,ome3,textbook"),
    )
    estimators = report["estimators"]
    assert set(estimators) == {"pnp", "ome3", "textbook"}
    assert report["best"] == "pnp" == report["default"]
    assert estimators["ome3"]["rotation_drift_deg"] < 0.01  # the true rotation is given
    assert estimators["pnp"]["translation_drift_pct"] < 2.0
    # the keyframes and the local bundle adjustment are what beat the textbook pipeline
    assert (
        estimators["pnp"]["translation_drift_pct"] < estimators["textbook"]["translation_drift_pct"]
    )
    assert all(positive(e["ms_per_pair"]) for e in estimators.values())
    assert report["sequence"]["pairs"] == 50


def test_recording_benchmark_reports_both_runs() -> None:
    report = run("recording.py", "--seconds", "1")
    plain, recorded = report["without_recording"], report["with_recording"]
    for entry in (plain, recorded):
        assert positive(entry["pairs_per_s"]) and positive(entry["cpu_ms_per_pair"])
    assert recorded["pairs_recorded"] > 0 and recorded["dropped"] >= 0
    # every pair the recorder wrote is in the file, as Foxglove's reader finds it
    assert recorded["read_back_pairs"] == recorded["pairs_in_file"] >= recorded["pairs_recorded"]
    assert positive(recorded["mb_per_s"]) and positive(report["cpu_per_pair_ratio"])
    assert report["cpu_per_pair_ratio"] == pytest.approx(
        recorded["cpu_ms_per_pair"] / plain["cpu_ms_per_pair"], rel=0.01
    )
    # the replay goes through every recorded pair
    assert report["replay_rate_0"]["pairs"] == recorded["pairs_in_file"]
    assert positive(report["replay_rate_0"]["pairs_per_s"])


def test_ros2_benchmark_reports_both_runs_and_the_scan_latency() -> None:
    report = run("ros2.py", "--seconds", "1")
    plain, published = report["without_sink"], report["with_ros2_sink"]
    for entry in (plain, published):
        assert positive(entry["pairs_per_s"]) and positive(entry["cpu_ms_per_pair"])
    assert report["pair_rate_ratio"] == pytest.approx(
        published["pairs_per_s"] / plain["pairs_per_s"], abs=0.001
    )
    got = published["subscriber"]
    # the second process got every kind of topic the sink publishes
    assert set(got["messages"]) >= {
        "left/image_raw",
        "right/camera_info",
        "depth/image_rect",
        "scan/horizontal",
        "points2",
        "image_combine",
        "left/image_raw/compressed",
        "/tf_static",
    }
    latency = got["scan_latency_ms"]
    assert latency["count"] > 0 and 0 < latency["p50"] <= latency["p99"] <= latency["max"]


def test_foxglove_benchmark_reports_each_client_count() -> None:
    report = run("foxglove.py", "--seconds", "1", "--clients", "1", "2")
    assert positive(report["no_client"]["pairs_per_s"])
    assert [r["clients"] for r in report["with_clients"]] == [1, 2]
    for r in report["with_clients"]:
        assert r["ratio_to_no_client"] == pytest.approx(
            r["pairs_per_s"] / report["no_client"]["pairs_per_s"], abs=0.001
        )
        got = r["received"]
        assert got["clients"] == r["clients"] and positive(got["mb_per_s"])
        latency = got["scan_latency_ms"]
        # trigger to arrival: the stamps are wall-clock times, so a few ms to seconds
        assert latency["count"] > 0 and 0 < latency["p50"] <= latency["p99"] < 60_000
    assert report["meets_goal"] == all(
        r["ratio_to_no_client"] >= 0.95 for r in report["with_clients"]
    )


def test_zenoh_benchmark_reports_each_phase_and_topic() -> None:
    report = run("zenoh.py", "--seconds", "1", "--rate-hz", "4", "--small")
    for phase in ("local", "remote_raw", "remote_compressed"):
        assert set(report[phase]) == {"sim", "sim2"}
        for figures in report[phase].values():
            assert positive(figures["pairs_per_s"])
            latency = figures["scan_latency_ms"]
            assert 0 < latency["p50"] <= latency["p99"] < 60_000
    for phase in ("remote_raw", "remote_compressed"):
        for rig, figures in report[phase].items():
            assert figures["rate_ratio_to_local"] == pytest.approx(
                figures["pairs_per_s"] / report["local"][rig]["pairs_per_s"], rel=1e-6
            )
    raw, small = report["service_link"]["raw"], report["service_link"]["compressed"]
    # JPEG views and 16-bit zstd depth and disparity: a fraction of the raw payload
    assert (
        small["sim/rigsync/result"]["kb_per_message"]
        < 0.5 * raw["sim/rigsync/result"]["kb_per_message"]
    )
    topics = report["topics"]["raw"]
    assert positive(topics["sim2/scan/horizontal"]["mb_per_s"])
    assert topics["sim/left/image_raw"]["kb_per_message"] == pytest.approx(
        376 * 240 / 1e3, rel=0.01
    )
