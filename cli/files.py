"""Files the ``rigsync`` commands read and write, with errors that name the
option, the path and what was wrong, and nothing from OpenCV's own log.

``cv2.imread`` prints ``[ WARN ] findDecoder ...`` for a missing file before
returning None, and says nothing of why; reading the bytes ourselves gives
the operating system's reason (no such file, a folder, permission denied)
and decoding them with ``cv2.imdecode`` is silent.
"""

from __future__ import annotations

import glob
import os
from pathlib import Path

import cv2
import numpy as np
from rigsync.calibration.io import load_any
from rigsync.calibration.model import StereoCalibration

from .console import fail


class ImageReadError(ValueError):
    """An image that could not be read; the message names the path and why."""


def read_image(path: Path | str, flags: int = cv2.IMREAD_GRAYSCALE) -> np.ndarray:
    """Decode one image file (8-bit grey by default)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except IsADirectoryError:
        raise ImageReadError(f"{p}: is a folder, not an image") from None
    except FileNotFoundError:
        raise ImageReadError(f"{p}: no such file") from None
    except OSError as exc:
        raise ImageReadError(f"{p}: cannot read: {exc.strerror or exc}") from None
    image = cv2.imdecode(np.frombuffer(data, np.uint8), flags) if data else None
    if image is None:
        raise ImageReadError(f"{p}: not an image OpenCV can decode ({len(data)} bytes)")
    return image


def read_pair(left: Path | str, right: Path | str) -> tuple[np.ndarray, np.ndarray]:
    """The two raw views of one pair, as ``--left`` and ``--right`` give them:
    8-bit grey and of one size, or an error naming the option."""
    views = []
    for option, path in (("--left", left), ("--right", right)):
        try:
            views.append(read_image(path))
        except ImageReadError as exc:
            raise ImageReadError(f"{option} {exc}") from None
    (lh, lw), (rh, rw) = views[0].shape[:2], views[1].shape[:2]
    if (lh, lw) != (rh, rw):
        raise ImageReadError(f"--left is {lw}x{lh} but --right is {rw}x{rh}")
    return views[0], views[1]


def expand_glob(pattern: str, option: str) -> list[str]:
    """The files a ``--left``/``--right`` glob names, in name order; a folder
    whose name holds glob characters (``[x]``) is taken literally when the
    pattern as a whole matches nothing. None at all: the command fails
    naming the option."""
    expanded = os.path.expanduser(pattern)
    files = sorted(glob.glob(expanded))
    if not files:
        folder, name = os.path.split(expanded)
        files = sorted(glob.glob(os.path.join(glob.escape(folder), name)))
    if not files:
        raise fail(f"{option} {pattern!r} matches no files")
    return files


def pair_or_fail(left: Path | str, right: Path | str) -> tuple[np.ndarray, np.ndarray]:
    """:func:`read_pair` for a command: a bad image ends it, naming the option."""
    try:
        return read_pair(left, right)
    except ImageReadError as exc:
        raise fail(str(exc)) from None


def calibration_or_fail(
    path: Path | str, image_size: tuple[int, int] | None, option: str = "--calib"
) -> StereoCalibration:
    """A calibration file in any format rigsync reads, for a command: one it
    cannot read ends it, naming the option (the reader's error names the file)."""
    try:
        return load_any(path, image_size=image_size)
    except (OSError, ValueError) as exc:
        raise fail(f"{option} {exc}") from None
