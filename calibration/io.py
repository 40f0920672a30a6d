"""Calibration files: rigsync's own versioned YAML, written atomically, and the
entry points that read or write any supported format.

A malformed file fails with the file, the key and what was expected, so a
person can fix it without reading this code.  The other tools' formats (OpenCV
FileStorage, ROS camera_info, ZED factory files) live in ``calibration.formats``;
:func:`load_any` and :func:`save_as` pick among them so callers need not.
"""

from __future__ import annotations

import datetime as dt
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from rigsync.drivers import yaml12
from rigsync.drivers.families import CalibrationSource
from rigsync.drivers.version import version

from . import formats
from .formats import (
    CalibrationFileError,
    PathLike,
    atomic_write_bytes,
    atomic_write_text,
    read_yaml,
)
from .geometry import CalibrationGeometryError, check_geometry
from .model import StereoCalibration

__all__ = [
    "FORMAT_KEY",
    "FORMAT_VERSION",
    "CalibrationFileError",
    "atomic_write_bytes",
    "atomic_write_text",
    "calibration_text",
    "detect_format",
    "load_any",
    "load_calibration",
    "ros_paths",
    "save_as",
    "save_calibration",
]

FORMAT_KEY = "rigsync_calibration"
FORMAT_VERSION = 1


def save_calibration(path: Path | str, calib: StereoCalibration) -> None:
    atomic_write_text(path, calibration_text(calib))


def calibration_text(calib: StereoCalibration) -> str:
    """The YAML of rigsync's calibration file (what :func:`save_calibration`
    writes and :func:`load_calibration` reads): also what a recording attaches."""
    rect = calib.rectify(float(calib.meta.get("alpha", 0.0)))
    doc: dict[str, Any] = {
        FORMAT_KEY: FORMAT_VERSION,
        "created_at": calib.meta.get("created_at") or dt.datetime.now(dt.UTC).isoformat(),
        "rigsync_version": version(),
        "image_size": list(calib.image_size),
        "K1": calib.K1.tolist(),
        "D1": calib.D1.tolist(),
        "K2": calib.K2.tolist(),
        "D2": calib.D2.tolist(),
        "R": calib.R.tolist(),
        "T": calib.T.tolist(),
        "E": calib.E.tolist(),
        "F": calib.F.tolist(),
        "R1": rect.R1.tolist(),
        "R2": rect.R2.tolist(),
        "P1": rect.P1.tolist(),
        "P2": rect.P2.tolist(),
        "Q": rect.Q.tolist(),
        "rms": calib.rms,
        "per_view_errors": list(calib.per_view_errors),
        "board": calib.meta.get("board"),
    }
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)


def _expected(shape: tuple[int, ...] | None) -> str:
    if shape is None:
        return "expected a list of numbers"
    if len(shape) == 1:
        return f"expected a list of {shape[0]} numbers"
    return f"expected {shape[0]} rows of {shape[1]} numbers"


def _matrix(path: Path, doc: dict[str, Any], key: str, shape: tuple[int, ...] | None) -> np.ndarray:
    if key not in doc:
        raise CalibrationFileError(path, key, "missing")
    try:
        value = np.asarray(doc[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationFileError(path, key, f"{_expected(shape)}, got {doc[key]!r}") from None
    if shape is not None and value.shape != shape:
        raise CalibrationFileError(
            path, key, f"{_expected(shape)} (shape {list(shape)}), got {doc[key]!r}"
        )
    if not np.all(np.isfinite(value)):
        raise CalibrationFileError(path, key, "contains non-finite values")
    return value


def load_calibration(path: Path | str) -> StereoCalibration:
    path = Path(path)
    doc = read_yaml(path)
    if not isinstance(doc, dict) or FORMAT_KEY not in doc:
        raise CalibrationFileError(path, FORMAT_KEY, "missing: not a rigsync calibration file")
    if doc[FORMAT_KEY] != FORMAT_VERSION:
        raise CalibrationFileError(
            path, FORMAT_KEY, f"expected version {FORMAT_VERSION}, got {doc[FORMAT_KEY]!r}"
        )
    size = _matrix(path, doc, "image_size", (2,))
    if np.any(size <= 0) or np.any(size != np.round(size)):
        raise CalibrationFileError(
            path, "image_size", f"expected two positive integers, got {doc['image_size']}"
        )
    # in the file's order, so the first field reported is the first one wrong
    K1 = _matrix(path, doc, "K1", (3, 3))
    D1 = _coefficients(path, doc, "D1")
    K2 = _matrix(path, doc, "K2", (3, 3))
    D2 = _coefficients(path, doc, "D2")
    R = _matrix(path, doc, "R", (3, 3))
    T = _matrix(path, doc, "T", (3,))
    rms = doc.get("rms")
    if rms is not None and (isinstance(rms, bool) or not isinstance(rms, int | float)):
        raise CalibrationFileError(path, "rms", f"expected a number or null, got {rms!r}")
    per_view = doc.get("per_view_errors") or []
    if not isinstance(per_view, list) or not all(
        isinstance(e, int | float) and not isinstance(e, bool) for e in per_view
    ):
        raise CalibrationFileError(
            path, "per_view_errors", f"expected a list of numbers, got {per_view!r}"
        )
    try:
        return StereoCalibration(
            image_size=(int(size[0]), int(size[1])),
            K1=K1,
            D1=D1,
            K2=K2,
            D2=D2,
            R=R,
            T=T,
            rms=None if rms is None else float(rms),
            per_view_errors=tuple(float(e) for e in per_view),
            meta={k: doc[k] for k in ("created_at", "board", "rigsync_version") if k in doc},
        )
    except ValueError as exc:
        raise CalibrationFileError(path, None, str(exc)) from None


def _coefficients(path: Path, doc: dict[str, Any], key: str) -> np.ndarray:
    d = _matrix(path, doc, key, None).ravel()
    if d.size not in (4, 5, 8, 12, 14):
        raise CalibrationFileError(
            path, key, f"expected 4, 5, 8, 12 or 14 coefficients, got {d.size}: {doc[key]!r}"
        )
    return d


# --------------------------------------------------------------------------- any format

Format = Literal["rigsync", "opencv", "ros", "zed"]
_SNIFF_CHARS = 65536
_MAX_BYTES = 16 << 20  # calibration files are kilobytes (the service's upload cap too)


def detect_format(path: PathLike) -> Format:
    """The format of one calibration file, by these rules, first match wins:

    1. ``*.conf``: a ZED factory file.
    2. ``*.xml``, or text opening with an OpenCV header (``%YAML:1.0``, ``<?xml``) or
       holding an ``!!opencv-matrix``: OpenCV FileStorage.  Checked before parsing
       because PyYAML rejects both the header and the tag.
    3. A YAML mapping with ``rigsync_calibration``: rigsync; with ``camera_matrix``
       or ``projection_matrix``: ROS camera_info (one camera of a pair); with ``M1``
       or ``R``: OpenCV FileStorage without a header.
    """
    path = Path(path)
    if not path.is_file():
        if path.is_dir():
            raise CalibrationFileError(path, None, "is a folder, expected a calibration file")
        if path.exists():  # /dev/null, a FIFO: never read, one could block forever
            raise CalibrationFileError(path, None, "not a regular file")
        raise CalibrationFileError(path, None, "file not found")
    if path.stat().st_size > _MAX_BYTES:
        raise CalibrationFileError(
            path, None, f"is {path.stat().st_size} bytes, expected at most {_MAX_BYTES}"
        )
    suffix = path.suffix.lower()
    if suffix == ".conf":
        return "zed"
    if suffix == ".xml":
        return "opencv"
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise CalibrationFileError(path, None, "not a text calibration file") from None
    head = text.lstrip()[:_SNIFF_CHARS]
    if head.startswith(("%YAML:", "<?xml", "<opencv_storage>")) or "!!opencv-" in head:
        return "opencv"
    try:
        doc = yaml12.safe_load(text)
    except yaml.YAMLError as exc:
        raise CalibrationFileError(path, None, f"not valid YAML: {exc}") from None
    if isinstance(doc, dict):
        if FORMAT_KEY in doc:
            return "rigsync"
        if "camera_matrix" in doc or "projection_matrix" in doc:
            return "ros"
        if "M1" in doc or "R" in doc:
            return "opencv"
    raise CalibrationFileError(
        path,
        None,
        "unknown calibration format: expected rigsync_calibration (rigsync), "
        "M1/R (OpenCV FileStorage), camera_matrix (ROS camera_info) or a .conf (ZED)",
    )


def _check_size(path: Path, calib: StereoCalibration, given: tuple[int, int] | None) -> None:
    if given is not None and calib.image_size != given:
        w, h = calib.image_size
        raise CalibrationFileError(
            path, "image_size", f"expected {given[0]}x{given[1]} (the images), got {w}x{h}"
        )


def _load_folder(folder: Path, given: tuple[int, int] | None) -> StereoCalibration:
    ros, cv = formats.find_ros_pair(folder), formats.find_opencv_pair(folder)
    if ros and cv:
        raise CalibrationFileError(
            folder,
            None,
            "ambiguous: holds both left.yaml + right.yaml (ROS) and intrinsics.yml + "
            "extrinsics.yml (OpenCV); pass the files instead",
        )
    if ros:
        return formats.read_ros_pair(*ros, image_size=given)
    if cv:
        return formats.read_opencv_pair(*cv, image_size=given)
    raise CalibrationFileError(
        folder,
        None,
        "no calibration found: expected left.yaml + right.yaml (ROS camera_info) or "
        "intrinsics.yml + extrinsics.yml (OpenCV)",
    )


def _load_two(first: Path, second: Path, given: tuple[int, int] | None) -> StereoCalibration:
    kinds = (detect_format(first), detect_format(second))
    if kinds == ("ros", "ros"):
        return formats.read_ros_pair(first, second, image_size=given)
    if kinds == ("opencv", "opencv"):
        has_m1 = formats.opencv_is_intrinsics(first)
        intrinsics, extrinsics = (first, second) if has_m1 else (second, first)
        return formats.read_opencv_pair(intrinsics, extrinsics, image_size=given)
    raise CalibrationFileError(
        second,
        None,
        f"expected two ROS camera_info files or OpenCV intrinsics + extrinsics, "
        f"got {kinds[0]} and {kinds[1]}",
    )


def load_any(
    path_or_paths: PathLike | Sequence[PathLike],
    image_size: tuple[int, int] | None = None,
) -> StereoCalibration:
    """Read a calibration in any supported format, detected from the files.

    * Two paths: a ROS camera_info pair, given as (left, right); or OpenCV
      intrinsics + extrinsics, in either order.
    * A folder: ``left.yaml`` + ``right.yaml`` (ROS) or ``intrinsics.yml`` +
      ``extrinsics.yml`` (OpenCV); both at once is refused as ambiguous.
    * One file: see :func:`detect_format`.  A ROS file finds its partner by
      swapping left/right in its name; an OpenCV intrinsics or extrinsics file
      finds the other half beside it.

    ``image_size`` (width, height) of the calibrated images is required where the
    file does not state a size (a ZED ``.conf``, which holds every resolution and
    is read at this one, and OpenCV files without ``imageSize``), and checked
    against the file where it does.
    """
    given = formats.given_image_size(image_size)
    if isinstance(path_or_paths, str | os.PathLike):
        paths = [Path(path_or_paths)]
    else:
        paths = [Path(p) for p in path_or_paths]
    calib = _read_any(paths, given)
    return checked(calib, " + ".join(map(str, paths)), given)


def checked(
    calib: StereoCalibration, where: PathLike, image_size: tuple[int, int] | None = None
) -> StereoCalibration:
    """``calib`` if it describes a real pair of cameras (:func:`check_geometry`),
    else a :class:`CalibrationFileError` naming ``where`` and the field."""
    try:
        check_geometry(calib, image_size)
    except CalibrationGeometryError as exc:
        raise CalibrationFileError(os.fspath(where), exc.field, exc.message) from None
    return calib


def _read_any(paths: list[Path], given: tuple[int, int] | None) -> StereoCalibration:
    if len(paths) == 2:
        return _load_two(paths[0], paths[1], given)
    if len(paths) != 1:
        raise ValueError(f"expected one path or two, got {len(paths)}")
    path = paths[0]
    if path.is_dir():
        return _load_folder(path, given)
    fmt = detect_format(path)
    if fmt == "zed":
        if given is None:
            raise CalibrationFileError(
                path,
                "image size",
                "missing: a ZED file holds every resolution; pass image_size=(width, "
                "height) of one eye to pick one",
            )
        return formats.read_zed_conf(path, given)
    if fmt == "opencv":
        return formats.read_opencv(path, image_size=given)
    if fmt == "ros":
        pair = formats.ros_partner(path)
        if pair is None or not pair[0].is_file() or not pair[1].is_file():
            raise CalibrationFileError(
                path,
                None,
                "a ROS camera_info file holds one camera: pass both files, or name them "
                "*left* / *right* side by side",
            )
        return formats.read_ros_pair(*pair, image_size=given)
    calib = load_calibration(path)
    _check_size(path, calib, given)
    return calib


def ros_paths(out: PathLike) -> tuple[Path, Path]:
    """Where :func:`save_as` puts a ROS pair: ``out`` with a .yaml/.yml suffix gives
    ``<stem>_left<suffix>`` and ``<stem>_right<suffix>`` beside it (so the name the
    caller chose survives, and :func:`load_any` finds the partner by name);
    anything else is a folder receiving ``left.yaml`` and ``right.yaml``, the names
    ROS tools expect."""
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix in (".yaml", ".yml"):
        return (
            out.with_name(f"{out.stem}_left{out.suffix}"),
            out.with_name(f"{out.stem}_right{out.suffix}"),
        )
    return out / "left.yaml", out / "right.yaml"


def save_as(
    calib: StereoCalibration, out: PathLike, fmt: Literal["rigsync", "opencv", "ros"]
) -> list[Path]:
    """Write ``calib`` as ``fmt`` and return the files written.

    * ``rigsync``: the file ``out``.
    * ``opencv``: ``out`` with a .yml/.yaml/.xml suffix is one file; anything else is
      a folder receiving ``stereo_calib.cpp``'s ``intrinsics.yml`` + ``extrinsics.yml``.
    * ``ros``: two camera_info files placed as :func:`ros_paths` says.
    """
    out = Path(out)
    if fmt == "rigsync":
        save_calibration(out, calib)
        return [out]
    if fmt == "opencv":
        if out.suffix.lower() in formats.OPENCV_SUFFIXES:
            return [formats.write_opencv(calib, out)]
        return list(formats.write_opencv_pair(calib, out))
    if fmt == "ros":
        return list(formats.write_ros_pair(calib, *ros_paths(out)))
    raise ValueError(f"fmt must be 'rigsync', 'opencv' or 'ros', got {fmt!r}")


def load_source(source: CalibrationSource) -> StereoCalibration:
    """The calibration a device family says its rig uses: a file, a device's
    factory calibration (a ZED's ``SN<serial>.conf``, at the rig's per-eye
    size), or the exact geometry of a simulated rig."""
    if source.kind == "file":
        assert source.path is not None
        return load_any(source.path, image_size=source.image_size)
    if source.kind == "geometry":
        assert source.geometry is not None
        calib = StereoCalibration.of_geometry(source.geometry, source=source.description)
        return checked(calib, source.description, source.image_size)
    if source.kind == "factory":
        if source.path is None:
            raise ValueError(
                f"{source.description}: no factory calibration file to read (a family that "
                "knows only the serial must find its file first)"
            )
        calib = formats.read_zed_conf(source.path, source.image_size)
        calib.meta["source"] = source.description
        return checked(calib, source.path, source.image_size)
    raise ValueError(f"{source.description}: unknown calibration source kind {source.kind!r}")
