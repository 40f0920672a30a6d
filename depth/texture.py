"""Local contrast: where a view has texture to match, and whether it has any.

Why. A block matcher always finds *some* best disparity. On a uniform view
(a covered lens, a camera sending black frames, a saturated sensor, fog, a
blank wall) every candidate costs the same, SGBM's smoothness terms settle
on one value everywhere, and the result looks like a dense, perfectly flat
surface: before this check an all-black pair read as 99 % valid pixels at
29.5 m and the avoidance hint steered into it. A pixel whose block has no
contrast carries no information, so its disparity is invalid (NaN), whatever
the algorithm; a pair whose views are (nearly) uniform, or whose valid share
collapses, is *blind*: nothing it says is a measurement.

The measure is the standard deviation of the grey levels in the matcher's
block around each pixel (``sqrt(E[x²] - E[x]²)`` with two box filters): it
is what the block's matching cost can see, it is zero on a uniform block
and about the sensor noise on a featureless surface (the sim rig's noise is
1.5 grey levels; its scenes have at least 6 everywhere). Which pixels it
gates is :mod:`depth.refine`'s rule: against the block's own noise, or a
fixed ``min_contrast``.
"""

from __future__ import annotations

import cv2
import numpy as np

from .params import MatcherParams


def grey(view: np.ndarray) -> np.ndarray:
    """A single-channel view (BGR converted; grey views as they are)."""
    return cv2.cvtColor(view, cv2.COLOR_BGR2GRAY) if view.ndim == 3 else view


def contrast_window(p: MatcherParams) -> int:
    """The block the contrast is measured on: the matcher's, at least 3x3 (a
    single pixel has no spread)."""
    return max(3, p.block_size)


def local_contrast(view: np.ndarray, window: int) -> np.ndarray:
    """Per pixel, the standard deviation (grey levels, float32) of the
    ``window`` x ``window`` block around it; borders reflected."""
    g = grey(view)
    size = (window, window)
    mean = cv2.boxFilter(g, cv2.CV_32F, size)
    sq = cv2.sqrBoxFilter(g, cv2.CV_32F, size)
    # in place: each fresh full-frame array costs its page faults (a 1080p view
    # took 13 ms with a new array per step, 6 ms like this)
    cv2.multiply(mean, mean, dst=mean)
    cv2.subtract(sq, mean, dst=sq)
    cv2.max(sq, 0.0, dst=sq)  # rounding can make the variance slightly < 0
    return cv2.sqrt(sq, dst=sq)


def view_contrast(contrast: np.ndarray) -> float:
    """One figure for a whole view: the mean of its local contrast."""
    return float(cv2.mean(contrast)[0])


def blind_reason(
    contrast: tuple[float, float] | None, valid_fraction: float, p: MatcherParams
) -> str | None:
    """Why a pair carries no information (None when it does): a view whose
    mean local contrast (``contrast``: left, right; None when not measured)
    is below ``p.blind_contrast``, or a share of matched pixels below
    ``p.blind_valid_fraction``; the first that applies."""
    for side, c in zip(("left", "right"), contrast or (), strict=False):
        if c < p.blind_contrast:
            return f"{side} view uniform (contrast {c:.1f} < {p.blind_contrast:g})"
    if valid_fraction < p.blind_valid_fraction:
        return f"valid share {100 * valid_fraction:.0f} % < {100 * p.blind_valid_fraction:g} %"
    return None
