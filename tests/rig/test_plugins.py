"""The worked plugin of docs/plugins.md, installed with pip as a user would:
its rig family runs under ``rigsync serve`` and ``rigsync depth --config``,
and its sink, which imports nothing of rigsync, gets every result of the
running service in order and is closed when the service stops."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from rigsync.calibration.io import save_calibration
from rigsync.drivers.sim import SimConfig

from tests.depth.test_pipeline import sim_pair
from tests.serving import serve
from tests.waiting import wait_until

TOY = Path(__file__).resolve().parents[2] / "docs" / "plugins" / "toy"


@pytest.fixture(scope="module")
def plugin_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The toy plugin pip-installed into a folder of its own (no network, no
    change to the test environment): on PYTHONPATH its entry points are found
    as those of any installed distribution."""
    target = tmp_path_factory.mktemp("toy-plugin")
    source = tmp_path_factory.mktemp("toy-source") / "toy"
    shutil.copytree(TOY, source)  # pip builds in the source folder: not in the tree
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--quiet",
            "--no-deps",
            "--no-index",
            "--no-build-isolation",
            "--target",
            str(target),
            str(source),
        ],
        check=True,
        capture_output=True,
        text=True,
    )
    return target


def env_with(plugin_path: Path) -> dict[str, str]:
    return {
        "PYTHONPATH": os.pathsep.join(
            filter(None, [str(plugin_path), os.environ.get("PYTHONPATH")])
        )
    }


def test_the_toy_family_runs_under_rigsync_depth_config(plugin_path: Path, tmp_path: Path) -> None:
    (left, right), calib = sim_pair(SimConfig())
    save_calibration(tmp_path / "calib.yaml", calib)
    cv2.imwrite(str(tmp_path / "l.png"), left)
    cv2.imwrite(str(tmp_path / "r.png"), right)
    h, w = left.shape[:2]
    cfg = tmp_path / "toy.yaml"
    cfg.write_text(
        f"rigs:\n  - name: bench\n    kind: toy\n    cameras: {{width: {w}, height: {h}}}\n"
        "    matcher: {uniqueness_ratio: 5}\n"
    )
    out = tmp_path / "out"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "rigsync.cli.main",
            "depth",
            "--calib",
            str(tmp_path / "calib.yaml"),
            "--left",
            str(tmp_path / "l.png"),
            "--right",
            str(tmp_path / "r.png"),
            "--out",
            str(out),
            "--config",
            str(cfg),
            "--json",
        ],
        capture_output=True,
        text=True,
        env={**os.environ, **env_with(plugin_path)},
        timeout=300,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    summary = json.loads(done.stdout)
    assert summary["valid_fraction"] > 0.5
    depth = np.load(out / "depth.npy")
    assert depth.shape == (h, w)
    # no ROI of its own (DEFAULT_ROI false): depth above the UAV band's rows too
    assert np.isfinite(depth[: h // 4]).mean() > 0.3
    # without the plugin the same file names a kind nobody registered
    done = subprocess.run(
        [sys.executable, "-m", "rigsync.cli.main", "check-config", str(cfg)],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": ""},
        timeout=120,
    )
    assert done.returncode != 0 and "rigs[0].kind" in done.stdout + done.stderr


def test_a_pip_installed_sink_gets_every_result_in_order_and_is_closed(
    plugin_path: Path, tmp_path: Path
) -> None:
    lines = tmp_path / "results.jsonl"
    cfg = tmp_path / "toy.yaml"
    cfg.write_text(
        "rigs:\n  - name: toy\n    kind: toy\n    cameras: {width: 320, height: 240, fps: 20}\n"
        "    matcher: {num_disparities: 32}\n"
        f"    sinks:\n      - {{kind: jsonl, path: {json.dumps(str(lines))}}}\n"
    )

    def results() -> list[dict]:
        if not lines.exists():
            return []
        return [json.loads(t) for t in lines.read_text().splitlines() if t.strip()]

    with serve(
        cfg,
        env=env_with(plugin_path),
        until=lambda c: c.get("/rigs/toy").json()["state"] == "running",
        what="the toy rig running",
    ) as service:
        wait_until(lambda: sum("seq" in d for d in results()) >= 10, 120, "10 results in the file")
        body = service.client.get("/rigs/toy").json()
        (sink,) = [s for s in body["sinks"] if s["kind"] == "jsonl"]
        assert sink["errors"] == 0 and sink["written"] >= 10
        detail = service.client.get("/rigs/toy").json()
        assert detail["kind"] == "toy"
    docs = results()
    assert "settings" in docs[0] and docs[0]["settings"]["matcher"]["num_disparities"] == 32
    assert docs[-1] == {"closed": True}  # close() came when the service stopped
    seqs = [d["seq"] for d in docs if "seq" in d]
    assert seqs == sorted(set(seqs)) and len(seqs) >= 10
    first = next(d for d in docs if "seq" in d)
    assert first["depth_shape"] == [240, 320] and first["depth_dtype"] == "float32"
    assert first["stamp_ns"] > 1_600_000_000 * 10**9  # wall clock, not monotonic
