"""Finding the calibration board in an image, or saying why not.

Chessboard inner corners ``cols x rows`` with a square size in metres
(:class:`rigsync.drivers.board.Board`, named ``BoardSpec`` here).
``findChessboardCornersSB`` (the sector-based detector: more robust and more
accurate) is tried first; the classic detector refined with ``cornerSubPix``
is the fallback. A view that cannot be used says why: the board is not there,
only part of it is in view, or it is too blurred to locate corners well.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from rigsync.drivers.board import Board

#: The board is described once, in drivers (the sim renders the same target
#: that calibration detects); ``BoardSpec`` is its name here.
BoardSpec = Board


@dataclass(frozen=True)
class Detection:
    found: bool
    corners: np.ndarray | None  # (N, 2) float32 pixels
    reason: str | None = None  # why the view was rejected
    method: str | None = None  # "sb" | "classic"
    sharpness_px: float | None = None  # mean edge width; small is sharp


SB_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE
CLASSIC_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)


def _gray(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image


def _square_centre_value(gray: np.ndarray, quad: np.ndarray) -> float:
    c = quad.mean(axis=0)
    return float(cv2.getRectSubPix(gray, (3, 3), (float(c[0]), float(c[1]))).mean())


def _orient(gray: np.ndarray, corners: np.ndarray, board: BoardSpec) -> np.ndarray:
    """Number the corners the same way in both cameras of a pair and in every view.

    The detectors may return a board's corners in either of two orders (the
    board turned by 180 degrees). Where ``cols + rows`` is odd the two are told
    apart by colour: the first and last inner squares differ, and the order
    whose first square is dark is kept, whatever the board's tilt (a rule by
    position, such as "first corner top-left", flips for a board held at 45
    degrees in one camera and not in the other). Boards whose squares are
    symmetric fall back to putting the first corner top-left."""
    c = board.cols
    if (board.cols + board.rows) % 2 == 1:
        first = corners[[0, 1, c + 1, c]]
        last = corners[[-1, -2, -c - 2, -c - 1]]
        if _square_centre_value(gray, first) > _square_centre_value(gray, last):
            corners = corners[::-1].copy()
        return corners
    if corners[0].sum() > corners[-1].sum():
        corners = corners[::-1].copy()
    return corners


def match_order(left: np.ndarray, right: np.ndarray, board: BoardSpec) -> np.ndarray:
    """The right camera's corners numbered as the left camera's are.

    Where the squares tell the two orders apart (``cols + rows`` odd) each
    camera already agrees with the board itself. Where they cannot, each
    camera's order is a rule of position (first corner top-left) that two
    cameras may settle differently for a board near 45 degrees, and one pair
    whose cameras disagree ruins the stereo fit: its board pose differs by
    half a turn between the cameras. The cameras of a rig look the same way
    up, so the board's first-to-last diagonal points the same way in both
    views; where it points the opposite way the right camera's order is
    reversed."""
    if (board.cols + board.rows) % 2 == 1:
        return right
    if float(np.dot(left[-1] - left[0], right[-1] - right[0])) < 0.0:
        return right[::-1].copy()
    return right


#: the sector detector runs on a copy whose longest side is at most this (px)
DETECT_MAX_SIDE = 1024


def _find(gray: np.ndarray, board: BoardSpec) -> tuple[np.ndarray | None, str | None]:
    """Unrefined corners ``(N, 1, 2)`` and the detector that found them.

    The sector detector's cost grows with the pixel count (2.3 s for one
    2048x1536 view, 0.4 s at 1024 px wide), and ``cornerSubPix`` at full
    resolution refines its corners afterwards anyway, so a large image is
    searched at a reduced size first and at full size only when that fails
    (a board whose squares the reduction made too small). For the same
    reason its accuracy flag is asked for only when the detector fails
    without it: it costs four times as much (0.2 s for a 752x480 view) and,
    after ``cornerSubPix``, moves no corner by more than 0.0002 px (50 real
    640x512 views); on small views (320 px) it finds a few boards the plain
    search misses. The classic detector comes last: its corners on a worn
    print, whose squares do not quite meet, are worse."""
    scale = DETECT_MAX_SIDE / max(gray.shape)
    if scale < 1.0:
        small = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        found, corners = cv2.findChessboardCornersSB(small, board.size, flags=SB_FLAGS)
        if found:
            # pixel centres: x_small = scale (x + 0.5) - 0.5
            return ((corners + 0.5) / scale - 0.5).astype(np.float32), "sb"
    for flags in (SB_FLAGS, SB_FLAGS | cv2.CALIB_CB_ACCURACY):
        found, corners = cv2.findChessboardCornersSB(gray, board.size, flags=flags)
        if found:
            return corners, "sb"
    found, corners = cv2.findChessboardCorners(gray, board.size, flags=CLASSIC_FLAGS)
    return (corners, "classic") if found else (None, None)


#: the widest edge (as a share of the square size in pixels) a usable view may have
MAX_BLUR_SHARE = 0.2
#: ... but never less than this: even a sharp edge measures about 2 px
MIN_BLUR_LIMIT_PX = 4.0


def detect(image: np.ndarray, board: BoardSpec, *, max_blur_px: float | None = None) -> Detection:
    """The board's inner corners in ``image``, or the reason it cannot be used.

    A view is too blurred when its edges are wider than ``max_blur_px``; by
    default a fifth of the board's square size in the image, and at least
    4 px (even a sharp edge measures about 2 px). A fixed width judges the
    camera rather than the view: OpenCV's own sample views measure 2.5-3.6 px,
    a slightly softer lens 4-5 px on 30 px squares, and such views still
    locate every corner; only blur that eats a good part of a square does not.
    """
    gray = _gray(image)
    corners, method = _find(gray, board)
    if corners is None:
        return Detection(False, None, _why_not(gray, board))
    # the sector detector finds boards robustly but its corners can be off by
    # 0.3-0.5 px; cornerSubPix brings both detectors under 0.1 px
    corners = _refine(gray, corners.reshape(-1, 1, 2).astype(np.float32), board)
    pts = _orient(gray, corners.reshape(-1, 2), board)
    sharpness = edge_width(gray, pts, board)
    if sharpness is None:
        # the width could not be measured even magnified: the corners were
        # found and refined, so the view is kept rather than judged on nothing
        return Detection(True, pts, None, method, None)
    if max_blur_px is None:
        squares = _spacing(pts.reshape(-1, 1, 2), board, np.median)
        limit = max(MIN_BLUR_LIMIT_PX, MAX_BLUR_SHARE * squares)
        why = f"a fifth of its {squares:.0f} px squares, at least {MIN_BLUR_LIMIT_PX:g} px"
    else:
        limit, why = max_blur_px, "the limit"
    if sharpness > limit:
        return Detection(
            False,
            pts,
            f"blurred (edge width {sharpness:.1f} px > {limit:.1f} px, {why})",
            method,
            sharpness,
        )
    return Detection(True, pts, None, method, sharpness)


#: what estimateChessboardSharpness answers when it cannot measure an edge
_NO_MEASURE = 9999.0
#: magnifications tried when the edges cannot be measured at the image's own scale
_MAGNIFY = (2, 4)


def _sharpness(gray: np.ndarray, board: BoardSpec, pts: np.ndarray) -> float:
    """The mean edge width estimateChessboardSharpness measures: the first value
    of the Scalar it answers (a 4-tuple; the stubs allow a bare float too)."""
    scalar = cv2.estimateChessboardSharpness(gray, board.size, pts)[0]
    return float(scalar if isinstance(scalar, float) else scalar[0])


def edge_width(gray: np.ndarray, corners: np.ndarray, board: BoardSpec) -> float | None:
    """Mean width (px of ``gray``) of the board's edges, or None if not measurable.

    OpenCV measures the rise of each edge a few pixels either side of it; on
    small squares (under about 10 px, as a 320x240 camera sees a board) it
    gives up and answers 9999, which read as a width would reject a sharp view
    as blurred. The image is then magnified (bicubic, which adds no blur of its
    own at the original scale) and the width measured there, in original pixels.
    """
    pts = corners.reshape(-1, 1, 2).astype(np.float32)
    width = _sharpness(gray, board, pts)
    if np.isfinite(width) and width < _NO_MEASURE:
        return width
    for k in _MAGNIFY:
        big = cv2.resize(gray, None, fx=k, fy=k, interpolation=cv2.INTER_CUBIC)
        # pixel centres: original x maps to k x + (k - 1) / 2
        scaled = (pts * k + (k - 1) / 2).astype(np.float32)
        width = _sharpness(big, board, scaled)
        if np.isfinite(width) and width < _NO_MEASURE:
            return width / k
    return None


def _spacing(corners: np.ndarray, board: BoardSpec, how: Callable[[np.ndarray], Any]) -> float:
    """``how`` (min, median) of the distances (px) between neighbouring corners:
    the size of the board's squares in this view."""
    grid = corners.reshape(board.rows, board.cols, 2)
    steps = np.concatenate(
        [
            np.linalg.norm(np.diff(grid, axis=0), axis=-1).ravel(),
            np.linalg.norm(np.diff(grid, axis=1), axis=-1).ravel(),
        ]
    )
    return float(how(steps))


def _refine(gray: np.ndarray, corners: np.ndarray, board: BoardSpec) -> np.ndarray:
    """cornerSubPix with a window as wide as one square (half a square each
    side: it reaches no other corner), up to OpenCV's own 11 each side.

    The window's pixels are what averages the corner's noise out: on a real
    25-pair 640x512 set (squares of 19-21 px) a window clipped to 7 each side
    left the held-out rectified row error 3-6 % above the one this gives."""
    half = int(np.clip(0.5 * _spacing(corners, board, np.min), 2, 11))
    return cv2.cornerSubPix(gray, corners, (half, half), (-1, -1), SUBPIX_CRITERIA)


def _why_not(gray: np.ndarray, board: BoardSpec) -> str:
    """Tell a board that is partly out of view from no board at all: with
    CALIB_CB_LARGER a small pattern grows to whatever chessboard is visible."""
    ok, corners = cv2.findChessboardCornersSB(
        gray, (3, 3), flags=cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_LARGER
    )
    if ok and corners is not None:
        n, total = len(corners.reshape(-1, 2)), board.cols * board.rows
        if n < total:
            return f"partial: only part of the board is in view ({n} of {total} corners)"
    return "not found"
