"""A ``kind: panoramic_pair`` rig on two replayed equirectangular videos,
through the whole service: the real capture path (cv2.VideoCapture on FFV1
files, looping), the band crop, host-time pairing, the rotated match and the
range curve, read back over HTTP.

The scene (tests/panoramic_videos.py): a near object over columns 400..720
at 20 px of vertical disparity, a far wall at 4 px everywhere else. The range
curve is the inverse model through exact points of z = 40 / d, so the near
object is at 2 m and the wall at 10 m. SGBM on a whole-pixel shift of a
lossless texture lands within a fraction of a pixel (its sub-pixel step is
1/16 px); half a pixel of disparity is the tolerance, and the ranges are
checked against 40 / (d +- 0.5): 1.95..2.05 m near, 8.9..11.4 m far.
"""

from __future__ import annotations

import io
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from rigsync.calibration.range_curve import fit_range_curve, save_range_curve
from rigsync.drivers.families import family_for
from rigsync.drivers.panoramic import FAMILY
from rigsync.rig.config import ConfigFile, rig_model
from rigsync.server.app import create_app

from tests import panoramic_videos as pv
from tests.waiting import wait_until

FPS = 10.0
A_OVER_D = 40.0  # range_m = 40 / disparity_px
TOL_PX = 0.5


def range_bounds(d: int) -> tuple[float, float]:
    return A_OVER_D / (d + TOL_PX), A_OVER_D / (d - TOL_PX)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    folder = tmp_path_factory.mktemp("pano")
    top, bottom = pv.write_pair(folder, pv.Scene(), frames=3, fps=FPS)
    d = [4.0, 10.0, 20.0]
    curve = fit_range_curve(d, [A_OVER_D / x for x in d], "inverse")
    save_range_curve(folder / "range.yaml", curve)
    return top, bottom, folder / "range.yaml"


def panoramic_rig(files: tuple[Path, Path, Path], **cameras: object) -> object:
    top, bottom, curve = files
    return rig_model("panoramic_pair")(
        name="pano",
        kind="panoramic_pair",
        cameras={
            "top": {"device": str(top)},
            "bottom": {"device": str(bottom)},
            "fps": FPS,
            "loop": True,
            **cameras,
        },
        range_curve=curve,
    )


def test_the_panoramic_kind_is_built_by_this_family() -> None:
    assert family_for("panoramic_pair") is FAMILY


def test_a_panoramic_rig_without_a_range_curve_is_refused_at_load(
    files: tuple[Path, Path, Path],
) -> None:
    top, bottom, _ = files
    with pytest.raises(ValueError, match="range_curve: a panoramic_pair rig needs"):
        rig_model("panoramic_pair")(
            name="pano",
            kind="panoramic_pair",
            cameras={"top": {"device": str(top)}, "bottom": {"device": str(bottom)}},
        )


def test_replayed_panoramic_pair_gives_depth_that_follows_the_scene(
    files: tuple[Path, Path, Path],
) -> None:
    scene = pv.Scene()
    rig = panoramic_rig(files)
    base = "/rigs/pano"
    with TestClient(create_app(ConfigFile(rigs=[rig]))) as client:
        wait_until(
            lambda: client.get(f"{base}/depth/latest?format=npy").status_code == 200,
            60,
            "a depth map from the panoramic replay",
        )
        resp = client.get(f"{base}/depth/latest?format=npy")
        depth = np.load(io.BytesIO(resp.content))
        left = cv2.imdecode(
            np.frombuffer(client.get(f"{base}/images/left/latest").content, np.uint8),
            cv2.IMREAD_UNCHANGED,
        )
        detail = client.get(base).json()
        health = client.get(f"{base}/health").json()
        scans = client.get(f"{base}/scans/latest").json()

    # the band of the 1920x1080 capture, as the pipeline saw it
    assert depth.shape == (320, 1920) and depth.dtype == np.float32
    assert left.shape[:2] == (320, 1920)
    assert detail["image_size"] == [1920, 320]  # the band, not the capture
    a, b = scene.near_cols
    rows = slice(80, 300)  # the band's first rows are the rotated view's left edge
    near = float(np.nanmedian(depth[rows, a + 20 : b - 20]))
    far = float(np.nanmedian(depth[rows, b + 100 : b + 700]))
    far_other_side = float(np.nanmedian(depth[rows, 1300:1850]))
    lo, hi = range_bounds(scene.d_near)
    assert lo <= near <= hi, near
    lo, hi = range_bounds(scene.d_far)
    assert lo <= far <= hi, far
    assert lo <= far_other_side <= hi, far_other_side
    assert near < far
    # the horizontal scan covers the circle, azimuth positive to the left of the
    # centre column: the near sector's middle (column 560) is at +75 degrees
    hor = scans["horizontal"]
    azimuth = (1920 / 2 - 0.5 - (a + b) / 2) * 2 * np.pi / 1920

    def scan_at(angle: float) -> float:
        return hor["ranges"][round((angle - hor["angle_min"]) / hor["angle_increment"])]

    lo, hi = range_bounds(scene.d_near)
    assert lo <= scan_at(azimuth) <= hi, scan_at(azimuth)
    lo, hi = range_bounds(scene.d_far)
    assert lo <= scan_at(0.0) <= hi and lo <= scan_at(-azimuth) <= hi
    assert detail["state"] == "running", detail
    # paired on host time: each pair's skew recorded, none beyond half a period
    skew = health["skew"]
    assert skew["pairs"] >= 1 and detail["health"]["pairing"]["pairs"] >= 1
    assert 0.0 <= skew["max_ever_s"] <= 0.5 / FPS + 1e-6, skew
