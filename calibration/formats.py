"""Calibration files written by other tools: OpenCV FileStorage, ROS camera_info, ZED.

Rigs arrive with calibrations made elsewhere (OpenCV's ``stereo_calib`` sample, ROS
``camera_calibration``, a ZED factory file), and downstream tools want them back in
their own formats.  Every reader returns a :class:`StereoCalibration` in OpenCV's
convention ``X_right = R X_left + T`` (metres), so the rest of rigsync never needs to
know where a calibration came from.

A malformed or inconsistent file fails with :class:`CalibrationFileError` naming the
file, the key and what was expected, because the person who has to fix it is
usually looking at the file, not at this code.

The shared pieces (the error and the atomic writer) live here rather than in
``calibration.io`` so that ``io`` can import this module for its dispatcher
without an import cycle; ``io`` re-exports them.
"""

from __future__ import annotations

import configparser
import logging
import os
import re
import stat
import tempfile
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from rigsync.drivers import yaml12
from rigsync.drivers.zed_modes import ZED_MODES

from .model import StereoCalibration

log = logging.getLogger(__name__)

PathLike = str | os.PathLike[str]

OPENCV_SUFFIXES = (".yml", ".yaml", ".xml")
_N_COEFFS = (4, 5, 8, 12, 14)
_N_COEFFS_TEXT = "4, 5, 8, 12 or 14"
# Rounded files (6 significant digits) must pass; a transposed or garbage matrix must not.
_ROTATION_TOL = 1e-4


class CalibrationFileError(ValueError):
    """A calibration file that cannot be used; names the file and the key."""

    def __init__(self, path: Path | str, key: str | None, message: str) -> None:
        self.path = str(path)
        self.key = key
        where = f"{path}: {key}" if key else str(path)
        super().__init__(f"{where}: {message}")


_umask_lock = threading.Lock()


def current_umask() -> int:
    """The process's umask, read without changing it where the system says it
    (Linux: ``/proc/self/status``); elsewhere set and restored under a lock."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for row in f:
                if row.startswith("Umask:"):
                    return int(row.split()[1], 8)
    except (OSError, ValueError):
        pass
    with _umask_lock:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def atomic_write_bytes(path: Path | str, data: bytes, mode: int | None = None) -> None:
    """Write ``data`` so that ``path`` holds either the old or the new content,
    never a torn file: temp file in the same folder, fsync, rename, fsync folder.

    The file gets ``mode`` if given, else the mode a plain ``open`` would give
    it: an existing file's own mode, a new one ``0o666`` less the umask
    (``mkstemp`` alone makes every file 0600, private whatever the user asked for)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if mode is None:
        try:
            mode = stat.S_IMODE(path.stat().st_mode)
        except FileNotFoundError:
            mode = 0o666 & ~current_umask()
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), mode)
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def atomic_write_text(path: Path | str, text: str) -> None:
    """:func:`atomic_write_bytes` for UTF-8 text."""
    atomic_write_bytes(path, text.encode("utf-8"))


# --------------------------------------------------------------------------- shared checks


def given_image_size(image_size: Any) -> tuple[int, int] | None:
    """Validate a caller's ``image_size`` (width, height); a wrong one is a programming
    error, not a file error, so it raises ``ValueError``."""
    if image_size is None:
        return None
    try:
        w, h = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise ValueError(f"image_size must be (width, height), got {image_size!r}") from None
    if w <= 0 or h <= 0 or (w, h) != tuple(image_size):
        raise ValueError(f"image_size must be two positive integers, got {image_size!r}")
    return w, h


def _resolve_size(
    path: Path,
    key: str,
    from_file: tuple[int, int] | None,
    given: tuple[int, int] | None,
) -> tuple[int, int]:
    """The file's size wins only if it agrees with the images': a calibration made at
    another resolution would rectify wrongly without any other symptom."""
    size = from_file or given
    if size is None:
        raise CalibrationFileError(
            path,
            "image size",
            "missing: the file does not state it; pass image_size=(width, height) "
            "of the calibrated images",
        )
    if from_file is not None and given is not None and from_file != given:
        raise CalibrationFileError(
            path,
            key,
            f"expected {given[0]}x{given[1]} (the images), got {from_file[0]}x{from_file[1]}",
        )
    return size


def _check_camera_matrix(path: Path, key: str, K: np.ndarray) -> None:
    """Catch transposed or column-major matrices, the commonest hand-edit mistake."""
    ok = (
        K[0, 0] > 0
        and K[1, 1] > 0
        and K[1, 0] == 0
        and K[2, 0] == 0
        and K[2, 1] == 0
        and K[2, 2] == 1
    )
    if not ok:
        raise CalibrationFileError(
            path, key, f"expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}"
        )


def _check_rotation(path: Path, key: str, R: np.ndarray) -> None:
    if not (
        np.allclose(R.T @ R, np.eye(3), atol=_ROTATION_TOL)
        and abs(np.linalg.det(R) - 1) < _ROTATION_TOL
    ):
        raise CalibrationFileError(
            path, key, f"expected a rotation matrix (orthonormal, det +1), got {R.tolist()}"
        )


def _check_distortion(path: Path, key: str, D: np.ndarray, counts: tuple[int, ...]) -> np.ndarray:
    if D.ndim > 2 or (D.ndim == 2 and min(D.shape) != 1):
        raise CalibrationFileError(
            path, key, f"expected a row or column of coefficients, got shape {list(D.shape)}"
        )
    D = D.ravel()
    if D.size not in counts:
        text = _N_COEFFS_TEXT if counts == _N_COEFFS else " or ".join(map(str, counts))
        raise CalibrationFileError(path, key, f"expected {text} coefficients, got {D.size}")
    return D


def _check_finite(path: Path, key: str, value: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(value)):
        raise CalibrationFileError(path, key, "contains non-finite values")
    return value


def _check_shape(path: Path, key: str, value: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    if value.shape != shape:
        raise CalibrationFileError(
            path, key, f"expected shape {list(shape)}, got {list(value.shape)}"
        )
    return value


def _size_pair(path: Path, key: str, values: list[float]) -> tuple[int, int]:
    if len(values) != 2 or any(v <= 0 or v != round(v) for v in values):
        shown = [int(v) if v == round(v) else v for v in values]
        raise CalibrationFileError(
            path, key, f"expected [width, height] as two positive integers, got {shown}"
        )
    return int(values[0]), int(values[1])


def _source_meta(fmt: str, *paths: Path, **extra: Any) -> dict[str, Any]:
    return {"source_format": fmt, "source": [str(p) for p in paths], **extra}


# --------------------------------------------------------------------------- OpenCV


def _cv_message(exc: cv2.error) -> str:
    text = getattr(exc, "err", None) or str(exc)
    return " ".join(str(text).split())


def _open_storage(path: Path) -> cv2.FileStorage:
    if not path.is_file():
        raise CalibrationFileError(path, None, "file not found")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as exc:
        raise CalibrationFileError(
            path, None, f"not a valid OpenCV FileStorage file: {_cv_message(exc)}"
        ) from None
    if not fs.isOpened():
        raise CalibrationFileError(path, None, "not a valid OpenCV FileStorage file")
    return fs


def _has(fs: cv2.FileStorage, key: str) -> bool:
    return not fs.getNode(key).empty()


def _node_kind(node: cv2.FileNode) -> str:
    if node.isString():
        return f"the string {node.string()!r}"
    if node.isSeq():
        return "a plain sequence"
    if node.isInt() or node.isReal():
        return f"the number {node.real():g}"
    return "something else"


def _fs_matrix(fs: cv2.FileStorage, path: Path, key: str) -> np.ndarray:
    node = fs.getNode(key)
    if node.empty():
        raise CalibrationFileError(path, key, "missing")
    if not node.isMap():
        raise CalibrationFileError(
            path, key, f"expected an OpenCV matrix (!!opencv-matrix), got {_node_kind(node)}"
        )
    try:
        value = node.mat()
    except cv2.error as exc:
        message = _cv_message(exc)
        if "readRaw" in message:
            raise CalibrationFileError(path, key, "expected numbers in data") from None
        if "nelems" in message:
            raise CalibrationFileError(path, key, "expected rows × cols numbers in data") from None
        raise CalibrationFileError(
            path, key, f"expected an OpenCV matrix (rows, cols, dt, data): {message}"
        ) from None
    if value is None:
        raise CalibrationFileError(path, key, "expected an OpenCV matrix (rows, cols, dt, data)")
    return _check_finite(path, key, np.asarray(value, dtype=np.float64))


def _node_numbers(path: Path, key: str, node: cv2.FileNode) -> list[float]:
    if node.isInt() or node.isReal():
        return [node.real()]
    if node.isSeq():
        items = [node.at(i) for i in range(node.size())]
        if not all(n.isInt() or n.isReal() for n in items):
            raise CalibrationFileError(path, key, "expected numbers")
        return [n.real() for n in items]
    if node.isMap():
        return _fs_matrix_node(path, key, node).ravel().tolist()
    raise CalibrationFileError(path, key, f"expected numbers, got {_node_kind(node)}")


def _fs_matrix_node(path: Path, key: str, node: cv2.FileNode) -> np.ndarray:
    try:
        value = node.mat()
    except cv2.error:
        value = None
    if value is None:
        raise CalibrationFileError(path, key, "expected numbers")
    return np.asarray(value, dtype=np.float64)


def _fs_image_size(fs: cv2.FileStorage, path: Path) -> tuple[tuple[int, int], str] | None:
    """Image size, if the file has one: ``stereo_calib.cpp`` writes none, but other
    tools add ``image_width`` + ``image_height`` (as OpenCV's mono ``calibration.cpp``
    sample does) or ``imageSize`` / ``image_size`` as [width, height]."""
    for key in ("imageSize", "image_size"):
        node = fs.getNode(key)
        if not node.empty():
            return _size_pair(path, key, _node_numbers(path, key, node)), key
    have_w, have_h = _has(fs, "image_width"), _has(fs, "image_height")
    if have_w or have_h:
        if not (have_w and have_h):
            missing = "image_height" if have_w else "image_width"
            raise CalibrationFileError(path, missing, "missing (the other dimension is given)")
        values = []
        for key in ("image_width", "image_height"):
            numbers = _node_numbers(path, key, fs.getNode(key))
            if len(numbers) != 1 or numbers[0] <= 0 or numbers[0] != round(numbers[0]):
                raise CalibrationFileError(path, key, f"expected a positive integer, got {numbers}")
            values.append(numbers[0])
        return (int(values[0]), int(values[1])), "image_width"
    return None


def _fs_intrinsics(
    fs: cv2.FileStorage, path: Path
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    out = []
    for k, d in (("M1", "D1"), ("M2", "D2")):
        K = _check_shape(path, k, _fs_matrix(fs, path, k), (3, 3))
        _check_camera_matrix(path, k, K)
        out += [K, _check_distortion(path, d, _fs_matrix(fs, path, d), _N_COEFFS)]
    return out[0], out[1], out[2], out[3]


def _fs_extrinsics(fs: cv2.FileStorage, path: Path) -> tuple[np.ndarray, np.ndarray]:
    R = _check_shape(path, "R", _fs_matrix(fs, path, "R"), (3, 3))
    _check_rotation(path, "R", R)
    T = _fs_matrix(fs, path, "T")
    if T.shape not in ((3, 1), (1, 3), (3,)):
        raise CalibrationFileError(path, "T", f"expected shape [3, 1], got {list(T.shape)}")
    T = T.ravel()
    if not np.any(T):
        raise CalibrationFileError(path, "T", "expected a non-zero translation, got [0, 0, 0]")
    return R, T


def opencv_is_intrinsics(path: PathLike) -> bool:
    """Whether an OpenCV file holds the intrinsics (M1) of a stereo calibration."""
    path = Path(path)
    return _has(_open_storage(path), "M1")


def _sibling(path: Path, stem: str) -> Path | None:
    for suffix in dict.fromkeys((path.suffix.lower(), *OPENCV_SUFFIXES)):
        candidate = path.with_name(stem + suffix)
        if candidate.is_file():
            return candidate
    return None


def find_opencv_pair(folder: Path) -> tuple[Path, Path] | None:
    """``intrinsics.yml`` + ``extrinsics.yml`` (any of .yml/.yaml/.xml) in ``folder``."""
    intrinsics = _sibling(folder / "x", "intrinsics")
    extrinsics = _sibling(folder / "x", "extrinsics")
    return (intrinsics, extrinsics) if intrinsics and extrinsics else None


def read_opencv(path: PathLike, image_size: tuple[int, int] | None = None) -> StereoCalibration:
    """Read an OpenCV stereo calibration (``M1 D1 M2 D2 R T``).

    ``path`` is one file holding everything, or either file of the two-file layout of
    OpenCV's ``stereo_calib.cpp`` (``intrinsics.yml`` with M1 D1 M2 D2 beside
    ``extrinsics.yml`` with R T ...; the partner is found by name), or a folder
    holding both.  ``image_size`` is needed when the file does not state one.
    """
    path = Path(path)
    given = given_image_size(image_size)
    if path.is_dir():
        pair = find_opencv_pair(path)
        if pair is None:
            raise CalibrationFileError(
                path, None, "expected intrinsics.yml and extrinsics.yml in this folder"
            )
        return read_opencv_pair(*pair, image_size=given)
    fs = _open_storage(path)
    has_m, has_r = _has(fs, "M1"), _has(fs, "R")
    if has_m != has_r:  # one half of an intrinsics + extrinsics pair
        key, part = ("R", "extrinsics") if has_m else ("M1", "intrinsics")
        other = _sibling(path, part)
        if other is None:
            raise CalibrationFileError(
                path, key, f"missing: neither in this file nor in an {part}.yml beside it"
            )
        pair = (path, other) if has_m else (other, path)
        return read_opencv_pair(*pair, image_size=given)
    if not has_m:
        raise CalibrationFileError(
            path, "M1", "missing: not an OpenCV stereo calibration (expected M1 D1 M2 D2 R T)"
        )
    K1, D1, K2, D2 = _fs_intrinsics(fs, path)
    R, T = _fs_extrinsics(fs, path)
    found = _fs_image_size(fs, path)
    size = _resolve_size(
        path, found[1] if found else "image size", found[0] if found else None, given
    )
    return StereoCalibration(size, K1, D1, K2, D2, R, T, meta=_source_meta("opencv", path))


def read_opencv_pair(
    intrinsics: PathLike,
    extrinsics: PathLike,
    image_size: tuple[int, int] | None = None,
) -> StereoCalibration:
    """Read the two-file layout of ``stereo_calib.cpp``: intrinsics (M1 D1 M2 D2) and
    extrinsics (R T, plus R1 R2 P1 P2 Q which are recomputed rather than trusted)."""
    ipath, epath = Path(intrinsics), Path(extrinsics)
    given = given_image_size(image_size)
    ifs, efs = _open_storage(ipath), _open_storage(epath)
    K1, D1, K2, D2 = _fs_intrinsics(ifs, ipath)
    R, T = _fs_extrinsics(efs, epath)
    in_i, in_e = _fs_image_size(ifs, ipath), _fs_image_size(efs, epath)
    if in_i and in_e and in_i[0] != in_e[0]:
        (iw, ih), (ew, eh) = in_i[0], in_e[0]
        raise CalibrationFileError(
            epath, in_e[1], f"expected {iw}x{ih} (as in {ipath}), got {ew}x{eh}"
        )
    where, found = (ipath, in_i) if in_i or not in_e else (epath, in_e)
    size = _resolve_size(
        where, found[1] if found else "image size", found[0] if found else None, given
    )
    return StereoCalibration(size, K1, D1, K2, D2, R, T, meta=_source_meta("opencv", ipath, epath))


def _storage_text(path: Path, items: list[tuple[str, Any]]) -> str:
    """Serialise through FileStorage in memory, so the text is exactly OpenCV's and
    can then be written atomically like every other calibration file."""
    suffix = path.suffix.lower()
    if suffix not in OPENCV_SUFFIXES:
        raise ValueError(f"OpenCV files end in {', '.join(OPENCV_SUFFIXES)}, got {path.name!r}")
    fs = cv2.FileStorage(f"calibration{suffix}", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    for key, value in items:
        if key == "imageSize":
            # A flow sequence, as OpenCV's calibration sample writes it, not a 1-D matrix.
            fs.startWriteStruct(key, cv2.FileNode_SEQ | cv2.FileNode_FLOW)
            for v in value:
                fs.write("", int(v))
            fs.endWriteStruct()
        else:
            fs.write(key, np.asarray(value, dtype=np.float64))
    return fs.releaseAndGetString()


def _opencv_items(calib: StereoCalibration) -> tuple[list[tuple[str, Any]], list[tuple[str, Any]]]:
    rect = calib.rectify(float(calib.meta.get("alpha", 0.0)))
    intrinsics = [
        ("imageSize", calib.image_size),
        ("M1", calib.K1),
        ("D1", calib.D1.reshape(1, -1)),
        ("M2", calib.K2),
        ("D2", calib.D2.reshape(1, -1)),
    ]
    extrinsics = [
        ("R", calib.R),
        ("T", calib.T.reshape(3, 1)),
        ("R1", rect.R1),
        ("R2", rect.R2),
        ("P1", rect.P1),
        ("P2", rect.P2),
        ("Q", rect.Q),
    ]
    return intrinsics, extrinsics


def write_opencv(calib: StereoCalibration, path: PathLike) -> Path:
    """One FileStorage file (.yml/.yaml/.xml by suffix) with imageSize M1 D1 M2 D2 R T
    R1 R2 P1 P2 Q; ``imageSize`` is an addition ``stereo_calib.cpp`` does not write,
    kept so the file is complete on its own."""
    path = Path(path)
    intrinsics, extrinsics = _opencv_items(calib)
    atomic_write_text(path, _storage_text(path, intrinsics + extrinsics))
    return path


def write_opencv_pair(
    calib: StereoCalibration, folder: PathLike, suffix: str = ".yml"
) -> tuple[Path, Path]:
    """``stereo_calib.cpp``'s layout: ``intrinsics<suffix>`` (imageSize M1 D1 M2 D2)
    and ``extrinsics<suffix>`` (R T R1 R2 P1 P2 Q) in ``folder``."""
    folder = Path(folder)
    ipath, epath = folder / f"intrinsics{suffix}", folder / f"extrinsics{suffix}"
    intrinsics, extrinsics = _opencv_items(calib)
    atomic_write_text(ipath, _storage_text(ipath, intrinsics))
    atomic_write_text(epath, _storage_text(epath, extrinsics))
    return ipath, epath


# --------------------------------------------------------------------------- ROS camera_info

ROS_DISTORTION_MODELS = {"plumb_bob": (5,), "rational_polynomial": (8,)}


@dataclass(frozen=True)
class _CameraInfo:
    path: Path
    size: tuple[int, int]
    name: str
    K: np.ndarray
    D: np.ndarray
    R: np.ndarray
    P: np.ndarray


def read_yaml(path: Path) -> Any:
    """A YAML file's content; a missing or unparsable file raises
    CalibrationFileError naming the file."""
    try:
        return yaml12.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CalibrationFileError(path, None, "file not found") from None
    except yaml.YAMLError as exc:
        raise CalibrationFileError(path, None, f"not valid YAML: {exc}") from None


def _load_yaml(path: Path) -> dict[str, Any]:
    doc = read_yaml(path)
    if not isinstance(doc, dict):
        raise CalibrationFileError(path, None, f"expected a YAML mapping, got {type(doc).__name__}")
    return doc


def _number(value: Any) -> float:
    """A YAML number; strings too, because PyYAML (YAML 1.1) reads ``1e-05`` without a
    dot as a string where ROS's yaml-cpp reads a double."""
    if isinstance(value, bool) or value is None:
        raise ValueError(value)
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, str):
        return float(value)
    raise ValueError(value)


def _ros_int(path: Path, doc: Mapping[str, Any], key: str) -> int:
    if key not in doc:
        raise CalibrationFileError(path, key, "missing")
    value = doc[key]
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise CalibrationFileError(path, key, f"expected a positive integer, got {value!r}")
    return value


def _ros_matrix(
    path: Path, doc: Mapping[str, Any], key: str, shape: tuple[int, int] | None
) -> np.ndarray:
    if key not in doc:
        raise CalibrationFileError(path, key, "missing")
    node = doc[key]
    if not isinstance(node, Mapping) or not {"rows", "cols", "data"} <= set(node):
        raise CalibrationFileError(path, key, "expected a mapping with rows, cols and data")
    rows, cols, data = node["rows"], node["cols"], node["data"]
    for part, v in (("rows", rows), ("cols", cols)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise CalibrationFileError(
                path, f"{key}.{part}", f"expected a non-negative integer, got {v!r}"
            )
    if not isinstance(data, list):
        raise CalibrationFileError(path, f"{key}.data", f"expected a list of numbers, got {data!r}")
    try:
        values = [_number(v) for v in data]
    except ValueError:
        raise CalibrationFileError(path, f"{key}.data", f"expected numbers, got {data!r}") from None
    if len(values) != rows * cols:
        raise CalibrationFileError(
            path,
            f"{key}.data",
            f"expected rows × cols = {rows * cols} numbers, got {len(values)}",
        )
    if shape is not None and (rows, cols) != shape:
        raise CalibrationFileError(path, key, f"expected shape {list(shape)}, got [{rows}, {cols}]")
    value = np.asarray(values, dtype=np.float64).reshape(rows, cols)
    return _check_finite(path, key, value)


def _read_camera_info(path: Path) -> _CameraInfo:
    doc = _load_yaml(path)
    size = (_ros_int(path, doc, "image_width"), _ros_int(path, doc, "image_height"))
    K = _ros_matrix(path, doc, "camera_matrix", (3, 3))
    _check_camera_matrix(path, "camera_matrix", K)
    model = doc.get("distortion_model")
    if model is None:
        # What camera_calibration_parsers does: old files predate the key.
        log.warning("%s: distortion_model missing, assuming plumb_bob", path)
        model = "plumb_bob"
    if model not in ROS_DISTORTION_MODELS:
        raise CalibrationFileError(
            path,
            "distortion_model",
            f"expected {' or '.join(ROS_DISTORTION_MODELS)}, got {model!r}",
        )
    D = _check_distortion(
        path,
        "distortion_coefficients",
        _ros_matrix(path, doc, "distortion_coefficients", None),
        ROS_DISTORTION_MODELS[model],
    )
    R = _ros_matrix(path, doc, "rectification_matrix", (3, 3))
    _check_rotation(path, "rectification_matrix", R)
    P = _ros_matrix(path, doc, "projection_matrix", (3, 4))
    _check_camera_matrix(path, "projection_matrix", P[:, :3])
    name = doc.get("camera_name")
    return _CameraInfo(path, size, "unknown" if name is None else str(name), K, D, R, P)


def read_ros_pair(
    left: PathLike, right: PathLike, image_size: tuple[int, int] | None = None
) -> StereoCalibration:
    """Read a ROS camera_info pair and recover the stereo extrinsics.

    Each ``rectification_matrix`` is stereoRectify's R1/R2, rotating that camera into
    the common rectified orientation, and ``projection_matrix`` is
    ``P = K' [I | t]`` with t the camera's offset in the rectified frame
    (``t = (-B, 0, 0)`` for the right camera of a horizontal rig).  So
    ``X_rect2 = X_rect1 + (t2 - t1)``, and with ``X_rect_i = R_i X_i``:
    ``R = R2ᵀ R1`` and ``T = R2ᵀ (t2 - t1)``.  t is solved from the full 3x4 P, not
    read off P[0, 3], so vertical rigs and a non-zero P1 column are handled too.
    """
    lpath, rpath = Path(left), Path(right)
    given = given_image_size(image_size)
    lcam, rcam = _read_camera_info(lpath), _read_camera_info(rpath)
    for i, key in enumerate(("image_width", "image_height")):
        if lcam.size[i] != rcam.size[i]:
            raise CalibrationFileError(
                rpath, key, f"expected {lcam.size[i]} (as in {lpath}), got {rcam.size[i]}"
            )
    size = _resolve_size(lpath, "image_width", lcam.size, given)
    t1 = np.linalg.solve(lcam.P[:, :3], lcam.P[:, 3])
    t2 = np.linalg.solve(rcam.P[:, :3], rcam.P[:, 3])
    if not np.any(t2 - t1):
        raise CalibrationFileError(
            rpath,
            "projection_matrix",
            "expected the baseline in the 4th column (P[0, 3] = -fx·B), got none: "
            "this looks like a monocular calibration",
        )
    R = rcam.R.T @ lcam.R
    T = rcam.R.T @ (t2 - t1)
    meta = _source_meta("ros", lpath, rpath, camera_names=[lcam.name, rcam.name])
    return StereoCalibration(size, lcam.K, lcam.D, rcam.K, rcam.D, R, T, meta=meta)


def _ros_distortion(D: np.ndarray) -> tuple[str, np.ndarray]:
    if D.size in (4, 5):
        return "plumb_bob", np.pad(D, (0, 5 - D.size))  # k3 = 0 is the same model
    if D.size == 8:
        return "rational_polynomial", D
    raise ValueError(
        f"ROS camera_info has no distortion model for {D.size} coefficients "
        "(plumb_bob has 5, rational_polynomial 8)"
    )


def _ros_doc(
    size: tuple[int, int], name: str, K: np.ndarray, D: np.ndarray, R: np.ndarray, P: np.ndarray
) -> dict[str, Any]:
    model, coeffs = _ros_distortion(D)

    def mat(m: np.ndarray) -> dict[str, Any]:
        m = np.atleast_2d(m)
        return {"rows": m.shape[0], "cols": m.shape[1], "data": [float(v) for v in m.ravel()]}

    return {
        "image_width": size[0],
        "image_height": size[1],
        "camera_name": name,
        "camera_matrix": mat(K),
        "distortion_model": model,
        "distortion_coefficients": mat(coeffs.reshape(1, -1)),
        "rectification_matrix": mat(R),
        "projection_matrix": mat(P),
    }


def write_ros_pair(
    calib: StereoCalibration,
    left: PathLike,
    right: PathLike,
    camera_names: tuple[str, str] = ("left", "right"),
) -> tuple[Path, Path]:
    """Write camera_info YAML for each camera, with R1/R2 and P1/P2 from
    ``calib.rectify()`` (alpha from ``meta['alpha']``, default 0).

    Each file is written atomically; the pair is not (a crash between the two leaves
    a new left beside an old right, which :func:`read_ros_pair` may not notice).
    """
    lpath, rpath = Path(left), Path(right)
    rect = calib.rectify(float(calib.meta.get("alpha", 0.0)))
    for path, name, K, D, R, P in (
        (lpath, camera_names[0], calib.K1, calib.D1, rect.R1, rect.P1),
        (rpath, camera_names[1], calib.K2, calib.D2, rect.R2, rect.P2),
    ):
        doc = _ros_doc(calib.image_size, name, K, D, R, P)
        atomic_write_text(path, yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))
    return lpath, rpath


_SIDE = re.compile(r"(left|right)", re.IGNORECASE)


def ros_partner(path: PathLike) -> tuple[Path, Path] | None:
    """(left, right) for one file of a pair named ``*left*`` / ``*right*``, swapping
    the last occurrence in the file name (``cam_left.yaml`` -> ``cam_right.yaml``)."""
    path = Path(path)
    matches = list(_SIDE.finditer(path.name))
    if not matches:
        return None
    m = matches[-1]
    word = m.group(1)
    other = "right" if word.lower() == "left" else "left"
    if word.isupper():
        other = other.upper()
    elif word[0].isupper():
        other = other.capitalize()
    partner = path.with_name(path.name[: m.start()] + other + path.name[m.end() :])
    return (path, partner) if word.lower() == "left" else (partner, path)


def find_ros_pair(folder: Path) -> tuple[Path, Path] | None:
    """``left.yaml`` + ``right.yaml`` (or .yml) in ``folder``."""
    for suffix in (".yaml", ".yml"):
        left, right = folder / f"left{suffix}", folder / f"right{suffix}"
        if left.is_file() and right.is_file():
            return left, right
    return None


# --------------------------------------------------------------------------- ZED factory file

# Per-eye sizes of the ZED modes by the factory file's section suffix (one table
# for the camera config and this reader: rigsync.drivers.zed_modes).
ZED_RESOLUTIONS: dict[str, tuple[int, int]] = {
    m.section: (m.width, m.height) for m in ZED_MODES.values()
}
_ZED_ALIASES = {"HD2K": "2K", "HD1080": "FHD", "HD720": "HD"}


def zed_resolution(resolution: str | int | tuple[int, int]) -> str:
    """The section suffix (2K, FHD, HD, VGA) for a mode name (also the SDK's HD2K,
    HD1080, HD720), a per-eye width, or a per-eye (width, height)."""
    if isinstance(resolution, str):
        name = resolution.upper()
        name = _ZED_ALIASES.get(name, name)
        if name not in ZED_RESOLUTIONS:
            raise ValueError(
                f"ZED resolution must be one of {', '.join(ZED_RESOLUTIONS)}, got {resolution!r}"
            )
        return name
    height: int | None
    if isinstance(resolution, int):
        width, height = resolution, None
    else:
        size = given_image_size(resolution)
        assert size is not None  # only image_size None gives None
        width, height = size
    for name, (w, h) in ZED_RESOLUTIONS.items():
        if w == width and (height is None or h == height):
            return name
        if 2 * w == width and (height is None or h == height):
            raise ValueError(
                f"{width} is the side-by-side frame width; pass the per-eye width {w} ({name})"
            )
    sizes = ", ".join(f"{w}x{h} ({n})" for n, (w, h) in ZED_RESOLUTIONS.items())
    got = f"{width}x{height}" if height is not None else f"width {width}"
    raise ValueError(f"ZED per-eye image size must be one of {sizes}, got {got}")


def read_zed_conf(path: PathLike, resolution: str | int | tuple[int, int]) -> StereoCalibration:
    """Read a ZED factory calibration ``SN<serial>.conf`` at one resolution.

    ``resolution`` is 2K/FHD/HD/VGA, a per-eye width (2208/1920/1280/672) or a per-eye
    (width, height).  Keys are case-insensitive, as ZED's SimpleIni reader is.  Of
    the intrinsics, fx fy cx cy k1 k2 are required; p1 p2 k3 default to 0, as
    zed-open-capture does, because older files lack them.

    Conventions (zed-open-capture feeds ``Rodrigues(RX, CV, RZ)`` and
    ``(Baseline, TY, TZ)`` straight into ``stereoRectify``):

    * ``R = Rodrigues((RX_<res>, CV_<res>, RZ_<res>))``, used as OpenCV's R unchanged.
    * ``T = -(Baseline, TY_<res>, TZ_<res>) / 1000``: the file holds millimetres
      (Baseline ≈ 120 on a ZED 2, 63 on a ZED Mini) and a positive Baseline, the
      right eye's offset from the left.  OpenCV's T maps left-camera points into the
      right camera, so a right eye to the right gives ``T[0] < 0``, as
      ``stereoCalibrate`` returns and as the positive disparities SGBM expects.
      ZED's own example keeps the positive sign, which only flips the sign of the
      disparities; the whole vector is negated so TY/TZ stay consistent with it.
    """
    path = Path(path)
    res = zed_resolution(resolution)
    parser = configparser.ConfigParser(interpolation=None, strict=False)  # lowercases keys
    try:
        with path.open(encoding="utf-8-sig") as f:
            parser.read_file(f)
    except FileNotFoundError:
        raise CalibrationFileError(path, None, "file not found") from None
    except (configparser.Error, UnicodeDecodeError) as exc:
        message = " ".join(str(exc).split())
        raise CalibrationFileError(path, None, f"not a valid INI file: {message}") from None
    sections = {name.upper(): parser[name] for name in parser.sections()}

    def section(name: str) -> configparser.SectionProxy:
        if name not in sections:
            available = ", ".join(f"[{s}]" for s in sections) or "none"
            raise CalibrationFileError(path, name, f"missing section (the file has {available})")
        return sections[name]

    def number(sect: str, key: str, default: float | None = None) -> float:
        proxy = section(sect)
        raw = proxy.get(key.lower())
        if raw is None:
            if default is not None:
                return default
            raise CalibrationFileError(path, f"{sect}.{key}", "missing")
        try:
            value = float(raw)
        except ValueError:
            raise CalibrationFileError(
                path, f"{sect}.{key}", f"expected a number, got {raw!r}"
            ) from None
        if not np.isfinite(value):
            raise CalibrationFileError(
                path, f"{sect}.{key}", f"expected a finite number, got {raw!r}"
            )
        return value

    cams = []
    for side in ("LEFT", "RIGHT"):
        sect = f"{side}_CAM_{res}"
        fx, fy, cx, cy = (number(sect, k) for k in ("fx", "fy", "cx", "cy"))
        for key, focal in (("fx", fx), ("fy", fy)):
            if focal <= 0:
                raise CalibrationFileError(
                    path, f"{sect}.{key}", f"expected a positive focal length, got {focal}"
                )
        k1, k2 = number(sect, "k1"), number(sect, "k2")
        p1, p2, k3 = (number(sect, k, 0.0) for k in ("p1", "p2", "k3"))
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)
        cams.append((K, np.array([k1, k2, p1, p2, k3], dtype=np.float64)))
    baseline = number("STEREO", "Baseline")
    if baseline <= 0:
        raise CalibrationFileError(
            path, "STEREO.Baseline", f"expected a positive baseline in millimetres, got {baseline}"
        )
    ty, tz = number("STEREO", f"TY_{res}"), number("STEREO", f"TZ_{res}")
    rvec = np.array([number("STEREO", f"{k}_{res}") for k in ("RX", "CV", "RZ")])
    R, _ = cv2.Rodrigues(rvec)
    T = -np.array([baseline, ty, tz], dtype=np.float64) / 1000.0
    serial = re.fullmatch(r"SN(\d+)\.conf", path.name, re.IGNORECASE)
    meta = _source_meta(
        "zed", path, resolution=res, serial=int(serial.group(1)) if serial else None
    )
    (K1, D1), (K2, D2) = cams
    return StereoCalibration(ZED_RESOLUTIONS[res], K1, D1, K2, D2, R, T, meta=meta)
