"""Other tools' calibration files: OpenCV FileStorage, ROS camera_info, ZED factory.

Every writer must round-trip through its reader, the readers must read files as the
other tools write them (hand-written here, not only our own output), and every
malformed file must name its key exactly.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml
from rigsync.calibration.formats import (
    CalibrationFileError,
    read_opencv,
    read_opencv_pair,
    read_ros_pair,
    read_zed_conf,
    write_opencv,
    write_opencv_pair,
    write_ros_pair,
    zed_resolution,
)
from rigsync.calibration.io import detect_format, load_any, ros_paths, save_as, save_calibration
from rigsync.calibration.model import StereoCalibration

SIZE = (752, 480)
K1 = np.array([[417.6, 0.0, 375.5], [0.0, 417.6, 239.5], [0.0, 0.0, 1.0]])
K2 = np.array([[418.3, 0.0, 371.9], [0.0, 418.1, 241.2], [0.0, 0.0, 1.0]])
D_PLUMB = np.array([-0.06, 0.015, 0.0004, -0.0003, 0.0])
D_RATIONAL = np.array([-0.06, 0.015, 0.0004, -0.0003, 0.001, 0.02, -0.004, 0.0008])
R = cv2.Rodrigues(np.array([0.004, -0.012, 0.002]))[0]
T = np.array([-0.2155, 0.001, -0.002])
FIELDS = ("K1", "D1", "K2", "D2", "R", "T")


def make_calib(D: np.ndarray = D_PLUMB, **meta: Any) -> StereoCalibration:
    return StereoCalibration(SIZE, K1, D, K2, D * 0.9, R, T, meta=meta)


def assert_same(back: StereoCalibration, calib: StereoCalibration) -> None:
    assert back.image_size == calib.image_size
    for name in FIELDS:
        np.testing.assert_allclose(
            getattr(back, name), getattr(calib, name), rtol=1e-9, atol=1e-12, err_msg=name
        )


def raises_exactly(path: Path, key: str | None, message: str) -> Callable[[Exception], None]:
    expected = f"{path}: {key}: {message}" if key else f"{path}: {message}"

    def check(exc: Exception) -> None:
        assert isinstance(exc, CalibrationFileError)
        assert str(exc) == expected
        assert exc.path == str(path) and exc.key == key

    return check


# --------------------------------------------------------------------------- OpenCV files


def cv4_matrix(name: str, m: np.ndarray) -> str:
    """A matrix as OpenCV 4's FileStorage (and so stereo_calib.cpp) writes it."""
    m = np.atleast_2d(np.asarray(m, dtype=np.float64))
    data = ", ".join(repr(float(v)) for v in m.ravel())
    return (
        f"{name}: !!opencv-matrix\n   rows: {m.shape[0]}\n   cols: {m.shape[1]}\n"
        f"   dt: d\n   data: [ {data} ]\n"
    )


def cv4_file(entries: dict[str, Any]) -> str:
    """``%YAML:1.0`` text; a str value is written raw, a None value is left out."""
    text = "%YAML:1.0\n---\n"
    for name, value in entries.items():
        if value is None:
            continue
        text += f"{name}: {value}\n" if isinstance(value, str) else cv4_matrix(name, value)
    return text


def stereo_calib_entries(calib: StereoCalibration) -> tuple[dict[str, Any], dict[str, Any]]:
    rect = calib.rectify()
    intrinsics = {
        "M1": calib.K1,
        "D1": calib.D1.reshape(1, -1),
        "M2": calib.K2,
        "D2": calib.D2.reshape(1, -1),
    }
    extrinsics = {
        "R": calib.R,
        "T": calib.T.reshape(3, 1),
        "R1": rect.R1,
        "R2": rect.R2,
        "P1": rect.P1,
        "P2": rect.P2,
        "Q": rect.Q,
    }
    return intrinsics, extrinsics


@pytest.mark.parametrize("suffix", [".yml", ".yaml", ".xml"])
@pytest.mark.parametrize("D", [D_PLUMB, D_RATIONAL], ids=["plumb_bob", "rational"])
def test_opencv_single_file_round_trip(tmp_path: Path, suffix: str, D: np.ndarray) -> None:
    calib = make_calib(D)
    path = tmp_path / f"stereo{suffix}"
    assert write_opencv(calib, path) == path
    assert_same(read_opencv(path), calib)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temp file left behind
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    for key in ("R1", "R2", "P1", "P2", "Q"):
        assert fs.getNode(key).mat() is not None
    assert fs.getNode("P2").mat()[0, 3] == pytest.approx(
        -fs.getNode("P2").mat()[0, 0] * 0.2155, rel=1e-3
    )


@pytest.mark.parametrize("suffix", [".yml", ".xml"])
def test_opencv_two_file_round_trip(tmp_path: Path, suffix: str) -> None:
    calib = make_calib(D_RATIONAL)
    intrinsics, extrinsics = write_opencv_pair(calib, tmp_path / "out", suffix)
    assert (intrinsics.name, extrinsics.name) == (f"intrinsics{suffix}", f"extrinsics{suffix}")
    fs = cv2.FileStorage(str(extrinsics), cv2.FILE_STORAGE_READ)
    assert fs.root().keys() == ("R", "T", "R1", "R2", "P1", "P2", "Q")
    assert_same(read_opencv_pair(intrinsics, extrinsics), calib)
    assert_same(read_opencv(tmp_path / "out"), calib)  # the folder
    assert_same(read_opencv(intrinsics), calib)  # either half finds the other
    assert_same(read_opencv(extrinsics), calib)


def test_reads_stereo_calib_cpp_output_given_the_image_size(tmp_path: Path) -> None:
    """stereo_calib.cpp writes no image size: it must come from the images."""
    calib = make_calib(D_RATIONAL)
    intr, extr = stereo_calib_entries(calib)
    (tmp_path / "intrinsics.yml").write_text(cv4_file(intr))
    (tmp_path / "extrinsics.yml").write_text(cv4_file(extr))
    assert_same(read_opencv(tmp_path / "intrinsics.yml", image_size=SIZE), calib)
    with pytest.raises(CalibrationFileError) as info:
        read_opencv(tmp_path / "intrinsics.yml")
    assert str(info.value).startswith(f"{tmp_path / 'intrinsics.yml'}: image size: missing")
    assert info.value.key == "image size"


def test_single_file_with_image_width_and_height(tmp_path: Path) -> None:
    calib = make_calib()
    intr, extr = stereo_calib_entries(calib)
    path = tmp_path / "calib.yml"
    path.write_text(cv4_file({"image_width": "752", "image_height": "480", **intr, **extr}))
    assert_same(read_opencv(path), calib)
    assert_same(read_opencv(path, image_size=SIZE), calib)
    with pytest.raises(
        CalibrationFileError, match=r"image_width: expected 640x480 \(the images\), got 752x480"
    ):
        read_opencv(path, image_size=(640, 480))


def test_headerless_opencv_yaml_with_image_size_sequence(tmp_path: Path) -> None:
    calib = make_calib()
    intr, extr = stereo_calib_entries(calib)
    path = tmp_path / "calib.yaml"
    path.write_text(cv4_file({"imageSize": "[ 752, 480 ]", **intr, **extr}).split("---\n", 1)[1])
    assert detect_format(path) == "opencv"
    assert_same(read_opencv(path), calib)


def _opencv_case(**entries: Any) -> dict[str, Any]:
    intr, extr = stereo_calib_entries(make_calib())
    return {"imageSize": "[ 752, 480 ]", **intr, **extr, **entries}


K_TRANSPOSED = K1.T.copy()
R_SCALED = R * 1.01

OPENCV_MALFORMED = [
    (_opencv_case(M1=np.zeros((2, 3))), "M1", "expected shape [3, 3], got [2, 3]"),
    (_opencv_case(D2=None), "D2", "missing"),
    (
        _opencv_case(M1=None),
        "M1",
        "missing: neither in this file nor in an intrinsics.yml beside it",
    ),
    (
        _opencv_case(M1=None, R=None),
        "M1",
        "missing: not an OpenCV stereo calibration (expected M1 D1 M2 D2 R T)",
    ),
    (_opencv_case(T=np.array([[-0.2], [0.0]])), "T", "expected shape [3, 1], got [2, 1]"),
    (_opencv_case(T=np.zeros((3, 1))), "T", "expected a non-zero translation, got [0, 0, 0]"),
    (
        _opencv_case(D1=np.array([[0.1, 0.2, 0.3]])),
        "D1",
        "expected 4, 5, 8, 12 or 14 coefficients, got 3",
    ),
    (
        _opencv_case(D1=np.zeros((2, 4))),
        "D1",
        "expected a row or column of coefficients, got shape [2, 4]",
    ),
    (
        _opencv_case(M2=K_TRANSPOSED),
        "M2",
        f"expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {K_TRANSPOSED.tolist()}",
    ),
    (
        _opencv_case(R=R_SCALED),
        "R",
        f"expected a rotation matrix (orthonormal, det +1), got {R_SCALED.tolist()}",
    ),
    (
        _opencv_case(M1='"identity"'),
        "M1",
        "expected an OpenCV matrix (!!opencv-matrix), got the string 'identity'",
    ),
    (
        _opencv_case(M1="!!opencv-matrix\n   rows: 1\n   cols: 2\n   dt: d\n   data: [ abc, 1 ]"),
        "M1",
        "expected numbers in data",
    ),
    (
        _opencv_case(M1="!!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1, 0, 0 ]"),
        "M1",
        "expected rows × cols numbers in data",
    ),
    (
        _opencv_case(imageSize="[ 752 ]"),
        "imageSize",
        "expected [width, height] as two positive integers, got [752]",
    ),
    (
        _opencv_case(imageSize="[ 752, -480 ]"),
        "imageSize",
        "expected [width, height] as two positive integers, got [752, -480]",
    ),
    (
        _opencv_case(imageSize=None, image_width="752"),
        "image_height",
        "missing (the other dimension is given)",
    ),
]


@pytest.mark.parametrize(("entries", "key", "message"), OPENCV_MALFORMED)
def test_malformed_opencv_files_name_the_key(
    tmp_path: Path, entries: dict[str, Any], key: str, message: str
) -> None:
    path = tmp_path / "calib.yml"
    path.write_text(cv4_file(entries))
    with pytest.raises(CalibrationFileError) as info:
        read_opencv(path)
    raises_exactly(path, key, message)(info.value)


def test_opencv_pair_with_conflicting_sizes(tmp_path: Path) -> None:
    intr, extr = stereo_calib_entries(make_calib())
    (tmp_path / "intrinsics.yml").write_text(cv4_file({"imageSize": "[ 752, 480 ]", **intr}))
    (tmp_path / "extrinsics.yml").write_text(cv4_file({"imageSize": "[ 640, 480 ]", **extr}))
    with pytest.raises(CalibrationFileError) as info:
        read_opencv(tmp_path)
    epath = tmp_path / "extrinsics.yml"
    raises_exactly(
        epath, "imageSize", f"expected 752x480 (as in {tmp_path / 'intrinsics.yml'}), got 640x480"
    )(info.value)


def test_opencv_intrinsics_without_extrinsics(tmp_path: Path) -> None:
    intr, _ = stereo_calib_entries(make_calib())
    path = tmp_path / "intrinsics.yml"
    path.write_text(cv4_file(intr))
    with pytest.raises(CalibrationFileError) as info:
        read_opencv(path, image_size=SIZE)
    raises_exactly(path, "R", "missing: neither in this file nor in an extrinsics.yml beside it")(
        info.value
    )


# --------------------------------------------------------------------------- ROS camera_info


@pytest.mark.parametrize("D", [D_PLUMB, D_RATIONAL], ids=["plumb_bob", "rational"])
@pytest.mark.parametrize("alpha", [0.0, 1.0])
def test_ros_round_trip_recovers_r_and_t(tmp_path: Path, D: np.ndarray, alpha: float) -> None:
    calib = make_calib(D, alpha=alpha)
    left, right = write_ros_pair(calib, tmp_path / "left.yaml", tmp_path / "right.yaml")
    back = read_ros_pair(left, right)
    assert_same(back, calib)
    assert back.meta["camera_names"] == ["left", "right"]
    doc = yaml.safe_load(right.read_text())
    model = "plumb_bob" if D.size == 5 else "rational_polynomial"
    assert doc["distortion_model"] == model
    assert doc["distortion_coefficients"] == {"rows": 1, "cols": D.size, "data": (D * 0.9).tolist()}
    assert (doc["image_width"], doc["image_height"]) == SIZE
    P2 = np.reshape(doc["projection_matrix"]["data"], (3, 4))
    rect = calib.rectify(alpha)
    assert P2[0, 3] == pytest.approx(-P2[0, 0] * np.linalg.norm(T), rel=1e-9)
    np.testing.assert_allclose(P2, rect.P2, rtol=0, atol=0)
    assert doc["rectification_matrix"]["data"] == rect.R2.ravel().tolist()


def test_ros_reader_recovers_a_vertical_rig(tmp_path: Path) -> None:
    """The extrinsics come from the whole P, so a vertical rig (baseline in P[1, 3])
    works too."""
    calib = StereoCalibration(SIZE, K1, D_PLUMB, K2, D_PLUMB, R, np.array([0.001, -0.15, 0.002]))
    left, right = write_ros_pair(calib, tmp_path / "l.yaml", tmp_path / "r.yaml")
    P2 = np.reshape(yaml.safe_load(right.read_text())["projection_matrix"]["data"], (3, 4))
    assert P2[0, 3] == 0 and P2[1, 3] != 0
    assert_same(read_ros_pair(left, right), calib)


def test_ros_plumb_bob_with_four_coefficients_is_written_with_k3_zero(tmp_path: Path) -> None:
    calib = StereoCalibration(SIZE, K1, D_PLUMB[:4], K2, D_PLUMB[:4], R, T)
    left, right = write_ros_pair(calib, tmp_path / "left.yaml", tmp_path / "right.yaml")
    back = read_ros_pair(left, right)
    np.testing.assert_array_equal(back.D1, D_PLUMB)
    with pytest.raises(ValueError, match="no distortion model for 14 coefficients"):
        write_ros_pair(
            StereoCalibration(SIZE, K1, np.zeros(14), K2, D_PLUMB, R, T),
            tmp_path / "a.yaml",
            tmp_path / "b.yaml",
        )


def test_ros_missing_distortion_model_is_plumb_bob_with_a_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    calib = make_calib()
    left, right = write_ros_pair(calib, tmp_path / "left.yaml", tmp_path / "right.yaml")
    doc = yaml.safe_load(left.read_text())
    del doc["distortion_model"]
    left.write_text(yaml.safe_dump(doc))
    with caplog.at_level(logging.WARNING, logger="rigsync.calibration.formats"):
        back = read_ros_pair(left, right)
    assert_same(back, calib)
    assert f"{left}: distortion_model missing, assuming plumb_bob" in caplog.text


def test_ros_numbers_without_a_dot_are_read(tmp_path: Path) -> None:
    """PyYAML reads ``1e-05`` as a string; ROS's yaml-cpp reads a number."""
    calib = StereoCalibration(SIZE, K1, np.array([-0.06, 0.015, 1e-05, 0, 0]), K2, D_PLUMB, R, T)
    left, right = write_ros_pair(calib, tmp_path / "left.yaml", tmp_path / "right.yaml")
    left.write_text(left.read_text().replace("1.0e-05", "1e-05"))
    assert "1e-05" in left.read_text()
    assert read_ros_pair(left, right).D1[2] == 1e-05


def _edit(path_key: str, key: str, value: Any = None, *, drop: bool = False) -> Callable:
    def edit(docs: dict[str, dict[str, Any]]) -> None:
        doc = docs[path_key]
        if drop:
            del doc[key]
        else:
            doc[key] = value

    return edit


BAD_K = {"rows": 2, "cols": 3, "data": [417.6, 0, 375.5, 0, 417.6, 239.5]}
SHORT_K = {"rows": 3, "cols": 3, "data": [417.6, 0, 375.5, 0, 417.6, 239.5, 0, 0]}
WORDY_P = {"rows": 3, "cols": 4, "data": ["abc"] + [0] * 11}
NOT_A_ROTATION = {"rows": 3, "cols": 3, "data": [1.1, 0, 0, 0, 1, 0, 0, 0, 1]}
FOUR_COEFFS = {"rows": 1, "cols": 4, "data": [-0.06, 0.015, 0.0004, -0.0003]}
MONO_P = {"rows": 3, "cols": 4, "data": [417.6, 0, 375.5, 0, 0, 417.6, 239.5, 0, 0, 0, 1, 0]}

ROS_MALFORMED = [
    (_edit("left", "camera_matrix", drop=True), "left", "camera_matrix", "missing"),
    (_edit("left", "image_height", drop=True), "left", "image_height", "missing"),
    (
        _edit("left", "image_width", "wide"),
        "left",
        "image_width",
        "expected a positive integer, got 'wide'",
    ),
    (
        _edit("left", "camera_matrix", BAD_K),
        "left",
        "camera_matrix",
        "expected shape [3, 3], got [2, 3]",
    ),
    (
        _edit("left", "camera_matrix", SHORT_K),
        "left",
        "camera_matrix.data",
        "expected rows × cols = 9 numbers, got 8",
    ),
    (
        _edit("left", "camera_matrix", "K"),
        "left",
        "camera_matrix",
        "expected a mapping with rows, cols and data",
    ),
    (
        _edit("right", "projection_matrix", WORDY_P),
        "right",
        "projection_matrix.data",
        f"expected numbers, got {WORDY_P['data']!r}",
    ),
    (
        _edit("right", "image_width", 640),
        "right",
        "image_width",
        "expected 752 (as in {left}), got 640",
    ),
    (
        _edit("left", "distortion_model", "equidistant"),
        "left",
        "distortion_model",
        "expected plumb_bob or rational_polynomial, got 'equidistant'",
    ),
    (
        _edit("left", "distortion_coefficients", FOUR_COEFFS),
        "left",
        "distortion_coefficients",
        "expected 5 coefficients, got 4",
    ),
    (
        _edit("right", "rectification_matrix", NOT_A_ROTATION),
        "right",
        "rectification_matrix",
        "expected a rotation matrix (orthonormal, det +1), "
        "got [[1.1, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]",
    ),
    (
        _edit("right", "projection_matrix", MONO_P),
        "right",
        "projection_matrix",
        "expected the baseline in the 4th column (P[0, 3] = -fx·B), got none: "
        "this looks like a monocular calibration",
    ),
]


@pytest.mark.parametrize(("edit", "where", "key", "message"), ROS_MALFORMED)
def test_malformed_ros_files_name_the_key(
    tmp_path: Path, edit: Callable, where: str, key: str, message: str
) -> None:
    paths = dict(zip(("left", "right"), ros_paths(tmp_path), strict=True))
    write_ros_pair(make_calib(), paths["left"], paths["right"])
    docs = {side: yaml.safe_load(p.read_text()) for side, p in paths.items()}
    edit(docs)
    for side, p in paths.items():
        p.write_text(yaml.safe_dump(docs[side]))
    with pytest.raises(CalibrationFileError) as info:
        read_ros_pair(paths["left"], paths["right"])
    raises_exactly(paths[where], key, message.format(left=paths["left"]))(info.value)


def test_ros_image_size_must_match_the_images(tmp_path: Path) -> None:
    left, right = write_ros_pair(make_calib(), tmp_path / "left.yaml", tmp_path / "right.yaml")
    with pytest.raises(CalibrationFileError) as info:
        read_ros_pair(left, right, image_size=(1280, 720))
    raises_exactly(left, "image_width", "expected 1280x720 (the images), got 752x480")(info.value)


# --------------------------------------------------------------------------- ZED factory file

ZED_CONF = """\
[LEFT_CAM_FHD]
cx = 960.5
cy = 540.2
fx = 1050.0
fy = 1050.7
k1 = -0.171
k2 = 0.0265

[RIGHT_CAM_FHD]
cx = 958.1
cy = 541.0
fx = 1051.5
fy = 1051.9
k1 = -0.169
k2 = 0.0259

[LEFT_CAM_HD]
cx = 640.25
cy = 359.75
fx = 700.0
fy = 700.5
k1 = -0.17
k2 = 0.027
p1 = 0.0002
p2 = -0.0001
k3 = 0.001

[RIGHT_CAM_HD]
CX = 638.5
Cy = 361.0
FX = 701.0
fy = 701.25
K1 = -0.168
k2 = 0.026
p1 = -0.0003
p2 = 0.00015
k3 = 0.0

[STEREO]
Baseline = 120.0
TY_FHD = 0.21
TZ_FHD = -0.35
CV_FHD = 0.0061
RX_FHD = 0.0017
RZ_FHD = -0.0009
TY_HD = 0.2
TZ_HD = -0.3
CV_HD = 0.006
RX_HD = 0.0015
RZ_HD = -0.001

[MISC]
Sensor_ID = 1
"""


def write_zed(tmp_path: Path, text: str = ZED_CONF) -> Path:
    path = tmp_path / "SN12345678.conf"
    path.write_text(text)
    return path


def test_zed_conf_at_hd(tmp_path: Path) -> None:
    path = write_zed(tmp_path)
    calib = read_zed_conf(path, "HD")
    assert calib.image_size == (1280, 720)
    np.testing.assert_array_equal(calib.K1, [[700.0, 0, 640.25], [0, 700.5, 359.75], [0, 0, 1]])
    np.testing.assert_array_equal(calib.K2, [[701.0, 0, 638.5], [0, 701.25, 361.0], [0, 0, 1]])
    np.testing.assert_array_equal(calib.D1, [-0.17, 0.027, 0.0002, -0.0001, 0.001])
    np.testing.assert_array_equal(calib.D2, [-0.168, 0.026, -0.0003, 0.00015, 0.0])
    # Millimetres to metres, negated into OpenCV's X_right = R X_left + T.
    np.testing.assert_allclose(calib.T, [-0.12, -0.0002, 0.0003], rtol=1e-12)
    np.testing.assert_allclose(calib.R, cv2.Rodrigues(np.array([0.0015, 0.006, -0.001]))[0])
    assert calib.baseline_m == pytest.approx(0.12, abs=1e-6)
    assert calib.meta == {
        "source_format": "zed",
        "source": [str(path)],
        "resolution": "HD",
        "serial": 12345678,
    }


def test_zed_sign_gives_positive_disparity(tmp_path: Path) -> None:
    """A point in front of the rig must appear further left in the right image, and
    rectification must put the right camera at P2[0, 3] = -f·B, as for stereoCalibrate."""
    calib = read_zed_conf(write_zed(tmp_path), 1280)
    X = np.array([[0.1, -0.05, 2.0]])
    zero = np.zeros(5)
    ul = cv2.projectPoints(X, np.zeros(3), np.zeros(3), calib.K1, zero)[0].ravel()[0]
    ur = cv2.projectPoints(X, cv2.Rodrigues(calib.R)[0], calib.T, calib.K2, zero)[0].ravel()[0]
    assert ul - ur == pytest.approx(700 * 0.12 / 2.0, rel=0.1)
    rect = calib.rectify()
    assert rect.P2[0, 3] < 0
    assert rect.baseline_m == pytest.approx(0.12, abs=1e-6)


def test_zed_defaults_and_resolution_arguments(tmp_path: Path) -> None:
    path = write_zed(tmp_path)
    fhd = read_zed_conf(path, (1920, 1080))
    assert fhd.image_size == (1920, 1080)
    np.testing.assert_array_equal(fhd.D1, [-0.171, 0.0265, 0, 0, 0])  # p1 p2 k3 absent: 0
    np.testing.assert_allclose(fhd.T, [-0.12, -0.00021, 0.00035], rtol=1e-12)
    for arg in ("FHD", "fhd", "HD1080", 1920):
        assert_same(read_zed_conf(path, arg), fhd)
    assert zed_resolution("hd2k") == "2K" and zed_resolution(672) == "VGA"
    with pytest.raises(ValueError, match="2560 is the side-by-side frame width"):
        zed_resolution((2560, 720))
    with pytest.raises(ValueError, match="got 1280x480"):
        zed_resolution((1280, 480))
    with pytest.raises(ValueError, match="got 'XGA'"):
        zed_resolution("XGA")


ZED_SECTIONS = "[LEFT_CAM_FHD], [RIGHT_CAM_FHD], [LEFT_CAM_HD], [RIGHT_CAM_HD], [STEREO], [MISC]"

ZED_MALFORMED = [
    ((), "VGA", "LEFT_CAM_VGA", f"missing section (the file has {ZED_SECTIONS})"),
    (("FX = 701.0\n", ""), "HD", "RIGHT_CAM_HD.fx", "missing"),
    (("cx = 640.25", "cx = 640,25"), "HD", "LEFT_CAM_HD.cx", "expected a number, got '640,25'"),
    (("Baseline = 120.0\n", ""), "HD", "STEREO.Baseline", "missing"),
    (
        ("Baseline = 120.0", "Baseline = -120"),
        "HD",
        "STEREO.Baseline",
        "expected a positive baseline in millimetres, got -120.0",
    ),
    (("TZ_HD = -0.3\n", ""), "HD", "STEREO.TZ_HD", "missing"),
    (("CV_HD = 0.006", "CV_HD = nan"), "HD", "STEREO.CV_HD", "expected a finite number, got 'nan'"),
    (
        ("[STEREO]", "[STEREO_OLD]"),
        "HD",
        "STEREO",
        "missing section (the file has " + ZED_SECTIONS.replace("[STEREO]", "[STEREO_OLD]") + ")",
    ),
]


@pytest.mark.parametrize(("replace", "res", "key", "message"), ZED_MALFORMED)
def test_malformed_zed_files_name_the_key(
    tmp_path: Path, replace: tuple[str, ...], res: str, key: str, message: str
) -> None:
    text = ZED_CONF.replace(*replace) if replace else ZED_CONF
    assert text != ZED_CONF or not replace
    path = write_zed(tmp_path, text)
    with pytest.raises(CalibrationFileError) as info:
        read_zed_conf(path, res)
    raises_exactly(path, key, message)(info.value)


def test_zed_file_that_is_not_ini(tmp_path: Path) -> None:
    path = write_zed(tmp_path, "fx = 700\n")
    with pytest.raises(CalibrationFileError, match="not a valid INI file") as info:
        read_zed_conf(path, "HD")
    assert info.value.path == str(path) and info.value.key is None


# --------------------------------------------------------------------------- load_any / save_as


def test_load_any_detects_every_format(tmp_path: Path) -> None:
    calib = make_calib(D_RATIONAL)

    rigsync = tmp_path / "rigsync.yaml"
    save_calibration(rigsync, calib)
    assert detect_format(rigsync) == "rigsync"
    assert_same(load_any(rigsync), calib)

    for name in ("cv.yml", "cv.xml"):
        (path,) = save_as(calib, tmp_path / name, "opencv")
        assert detect_format(path) == "opencv"
        assert_same(load_any(path), calib)

    intr, extr = save_as(calib, tmp_path / "cvpair", "opencv")
    assert_same(load_any(tmp_path / "cvpair"), calib)
    assert_same(load_any([intr, extr]), calib)
    assert_same(load_any([extr, intr]), calib)  # either order
    assert_same(load_any(extr), calib)

    left, right = save_as(calib, tmp_path / "ros", "ros")
    assert (left, right) == (tmp_path / "ros" / "left.yaml", tmp_path / "ros" / "right.yaml")
    assert detect_format(left) == "ros"
    assert_same(load_any(tmp_path / "ros"), calib)
    assert_same(load_any([left, right]), calib)
    assert_same(load_any(right), calib)  # finds left.yaml by name

    left, right = save_as(calib, tmp_path / "rig.yaml", "ros")
    assert (left.name, right.name) == ("rig_left.yaml", "rig_right.yaml")
    assert_same(load_any(left), calib)

    zed = write_zed(tmp_path)
    assert detect_format(zed) == "zed"
    assert_same(load_any(zed, image_size=(1280, 720)), read_zed_conf(zed, "HD"))


def test_load_any_passes_the_image_size_on(tmp_path: Path) -> None:
    calib = make_calib()
    intr, extr = stereo_calib_entries(calib)
    (tmp_path / "intrinsics.yml").write_text(cv4_file(intr))
    (tmp_path / "extrinsics.yml").write_text(cv4_file(extr))
    assert_same(load_any(tmp_path, image_size=SIZE), calib)
    rigsync = tmp_path / "rigsync.yaml"
    save_calibration(rigsync, calib)
    with pytest.raises(CalibrationFileError) as info:
        load_any(rigsync, image_size=(640, 480))
    raises_exactly(rigsync, "image_size", "expected 640x480 (the images), got 752x480")(info.value)


def test_load_any_refusals(tmp_path: Path) -> None:
    zed = write_zed(tmp_path)
    with pytest.raises(CalibrationFileError) as info:
        load_any(zed)
    assert str(info.value).startswith(f"{zed}: image size: missing")

    unknown = tmp_path / "x.yaml"
    unknown.write_text("hello: 1\n")
    with pytest.raises(CalibrationFileError, match="unknown calibration format"):
        load_any(unknown)

    with pytest.raises(CalibrationFileError, match="file not found"):
        load_any(tmp_path / "none.yml")

    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(CalibrationFileError, match="no calibration found"):
        load_any(empty)

    both = tmp_path / "both"
    save_as(make_calib(), both, "ros")
    save_as(make_calib(), both, "opencv")
    with pytest.raises(CalibrationFileError, match="ambiguous"):
        load_any(both)

    lone = tmp_path / "cam.yaml"
    write_ros_pair(make_calib(), lone, tmp_path / "other.yaml")
    with pytest.raises(CalibrationFileError, match="holds one camera"):
        load_any(lone)

    with pytest.raises(CalibrationFileError, match="got ros and opencv"):
        load_any([lone, tmp_path / "both" / "intrinsics.yml"])

    with pytest.raises(ValueError, match="fmt must be"):
        save_as(make_calib(), tmp_path / "x.json", "json")  # type: ignore[arg-type]
