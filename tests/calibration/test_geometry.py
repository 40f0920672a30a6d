"""One geometric check of a calibration for every format: a calibration that is
well formed but describes no pair of cameras (a zero baseline, a zero focal
length, an R of 2·I, a principal point off the image, distortion that folds back
inside the image) is refused naming the field, by rigsync's YAML, OpenCV and ROS
readers alike, before anything reaches OpenCV."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml
from rigsync.calibration.formats import CalibrationFileError, write_ros_pair
from rigsync.calibration.geometry import CalibrationGeometryError, check_geometry
from rigsync.calibration.io import load_any, save_calibration
from rigsync.calibration.model import StereoCalibration

from tests.calibration.test_formats import (
    D_PLUMB,
    D_RATIONAL,
    K1,
    K2,
    SIZE,
    R,
    T,
    cv4_file,
    stereo_calib_entries,
)

# k1 = -0.9 at f = 417.6 px: the radial model peaks at r = 0.61 (0.405 distorted),
# inside the 752x480 image, whose corners lie at r = 1.07
D_FOLDS = np.array([-0.9, 0.0, 0.0, 0.0, 0.0])


def calib(**change: np.ndarray) -> StereoCalibration:
    values = {"K1": K1, "D1": D_PLUMB, "K2": K2, "D2": D_PLUMB * 0.9, "R": R, "T": T, **change}
    return StereoCalibration(SIZE, **values)


def with_k(fx: float = 417.6, fy: float = 417.6, cx: float = 375.5, cy: float = 239.5):
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


IMPOSSIBLE = [
    ("zero baseline", {"T": np.zeros(3)}, "T", "non-zero baseline"),
    ("R = 2I", {"R": 2 * np.eye(3)}, "R", "rotation matrix"),
    ("a reflection", {"R": np.diag([1.0, 1.0, -1.0])}, "R", "rotation matrix"),
    ("zero focal length", {"K1": with_k(fx=0.0)}, "K1", "positive focal lengths"),
    ("negative focal length", {"K2": with_k(fy=-417.6)}, "K2", "positive focal lengths"),
    ("principal point off the image", {"K1": with_k(cx=900.0)}, "K1", "principal point inside"),
    ("principal point above it", {"K2": with_k(cy=-5.0)}, "K2", "principal point inside"),
    ("distortion that folds", {"D1": D_FOLDS}, "D1", "cannot be inverted"),
    ("strong rational fold", {"D2": np.array([2.0, -10, 0, 0, 0])}, "D2", "cannot be inverted"),
    ("infinite value", {"T": np.array([np.inf, 0, 0])}, "T", "non-finite"),
]


@pytest.mark.parametrize(
    ("change", "field", "words"), [c[1:] for c in IMPOSSIBLE], ids=[c[0] for c in IMPOSSIBLE]
)
def test_an_impossible_calibration_is_refused_naming_the_field(
    change: dict[str, np.ndarray], field: str, words: str
) -> None:
    with pytest.raises(CalibrationGeometryError) as info:
        check_geometry(calib(**change))
    assert info.value.field == field
    assert words in info.value.message


@pytest.mark.parametrize(
    "D",
    [D_PLUMB, D_RATIONAL, np.zeros(5), np.array([-0.3, 0.1, 0.0, 0.0, 0.0])],
    ids=["plumb_bob", "rational", "none", "wide barrel"],
)
def test_real_lenses_pass(D: np.ndarray) -> None:
    check_geometry(calib(D1=D, D2=D))  # raises if refused


def test_the_cameras_size_must_be_the_calibrations() -> None:
    with pytest.raises(CalibrationGeometryError) as info:
        check_geometry(calib(), image_size=(640, 480))
    assert info.value.field == "image_size" and "640x480" in info.value.message
    check_geometry(calib(), image_size=SIZE)


# -- every format -------------------------------------------------------------------------


def rigsync_file(tmp_path: Path, change: dict[str, np.ndarray]) -> Path:
    """A rigsync YAML file saved from a good calibration, then edited by hand."""
    path = tmp_path / "calib.yaml"
    save_calibration(path, calib())
    doc = yaml.safe_load(path.read_text())
    for key, value in change.items():
        doc[key] = np.asarray(value).tolist()
    path.write_text(yaml.safe_dump(doc))
    return path


def opencv_file(tmp_path: Path, change: dict[str, np.ndarray]) -> Path:
    intrinsics, extrinsics = stereo_calib_entries(calib())
    names = {"K1": "M1", "K2": "M2", "D1": "D1", "D2": "D2", "R": "R", "T": "T"}
    entries = {"imageSize": "[ 752, 480 ]", **intrinsics, **extrinsics}
    for key, value in change.items():
        v = np.asarray(value)
        entries[names[key]] = v.reshape(1, -1) if key.startswith("D") else v
    path = tmp_path / "stereo.yml"
    path.write_text(cv4_file(entries))
    return path


def ros_files(tmp_path: Path, change: dict[str, np.ndarray]) -> Path:
    left, right = tmp_path / "left.yaml", tmp_path / "right.yaml"
    write_ros_pair(calib(), left, right)
    (key, value), *_ = change.items()
    assert key == "D1", "the ROS case edits the left camera's distortion"
    doc = yaml.safe_load(left.read_text())
    doc["distortion_coefficients"]["data"] = np.asarray(value).tolist()
    left.write_text(yaml.safe_dump(doc))
    return tmp_path


WRITERS: dict[str, Callable[[Path, dict[str, np.ndarray]], Path]] = {
    "rigsync": rigsync_file,
    "opencv": opencv_file,
}


@pytest.mark.parametrize("fmt", ["rigsync", "opencv"])
@pytest.mark.parametrize(
    ("change", "field"),
    [({"T": np.zeros(3)}, "T"), ({"D1": D_FOLDS}, "D1"), ({"K1": with_k(cx=900.0)}, "K1")],
    ids=["zero baseline", "folding distortion", "principal point off the image"],
)
def test_every_format_refuses_the_same_calibration(
    tmp_path: Path, fmt: str, change: dict[str, np.ndarray], field: str
) -> None:
    path = WRITERS[fmt](tmp_path, change)
    with pytest.raises(CalibrationFileError) as info:
        load_any(path, image_size=SIZE)
    # the reader's own key for the field (OpenCV's M1 for K1) or the geometry's
    assert info.value.key in (field, {"K1": "M1"}.get(field)), info.value


def test_a_ros_pair_with_folding_distortion_is_refused(tmp_path: Path) -> None:
    folder = ros_files(tmp_path, {"D1": D_FOLDS})
    with pytest.raises(CalibrationFileError) as info:
        load_any(folder, image_size=SIZE)
    assert info.value.key == "D1" and "cannot be inverted" in str(info.value)


def test_the_same_files_load_when_nothing_is_wrong(tmp_path: Path) -> None:
    for fmt, write in WRITERS.items():
        folder = tmp_path / fmt
        folder.mkdir()
        loaded = load_any(write(folder, {}), image_size=SIZE)
        np.testing.assert_allclose(loaded.T, T, rtol=1e-9)
    ros = tmp_path / "ros"
    ros.mkdir()
    loaded = load_any(ros_files(ros, {"D1": D_PLUMB}), image_size=SIZE)
    np.testing.assert_allclose(loaded.D1[:5], D_PLUMB, atol=1e-9)


@pytest.mark.parametrize(
    ("change", "key"), [({"T": np.zeros(3)}, "T"), ({"R": 2 * np.eye(3)}, "R")], ids=["T", "R"]
)
def test_rectifying_or_saving_an_impossible_pair_names_the_field_not_opencv(
    tmp_path: Path, change: dict[str, np.ndarray], key: str
) -> None:
    """A calibration built in code reaches neither stereoRectify (a zero
    baseline failed there with an OpenCV assertion) nor a file."""
    bad = calib(**change)
    with pytest.raises(CalibrationGeometryError) as info:
        bad.rectify()
    assert info.value.field == key
    out = tmp_path / "c.yaml"
    with pytest.raises(CalibrationGeometryError):
        save_calibration(out, bad)
    assert not out.exists()


def test_rectifying_leaves_the_lens_check_to_the_loaders() -> None:
    """A solver's candidate may fold at the corners and is still rectified, to
    be scored against the others; a file with it is refused."""
    folding = calib(D1=D_FOLDS)
    assert folding.rectify().P1.shape == (3, 4)
    with pytest.raises(CalibrationGeometryError) as info:
        check_geometry(folding)
    assert info.value.field == "D1" and "turns back" in info.value.message
