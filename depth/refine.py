"""What SGBM leaves, refined: a left-right check, a noise-aware texture gate
and hole filling along rows.

Why. Measured on Middlebury 2003 teddy and cones (quarter size, 64
disparities, block 5; ``docs/tuning.md``), SGBM's own result is 87 % dense
with 6.1 % / 4.6 % of its pixels more than 2 px off, and a fixed grey-level
texture gate either cost 14 % of that density (threshold 2.0) or let a
uniform, noisy region through (threshold 1.0: 34 % of it). Three steps
change that:

* **Left-right check.** The right view's disparity, matched on the mirrored
  pair, must map each left pixel back to itself within ``lr_tolerance`` px
  (floats, so the tolerance is sub-pixel). It removes what occlusions and
  mismatches leave (bad 2.0 about 6.1 % -> 4.7 % on teddy, 4.6 % -> 3.5 % on
  cones), at the cost of a second match.
* **Noise-aware texture gate.** A pixel has no texture when its block's
  grey-level spread is what white sensor noise of the *same place* would
  give: the block's standard deviation is below ``noise_factor`` times the
  RMS of a noise-only high-pass (the 3x3 kernel of Immerkær's noise
  estimator, unit gain for white noise) over the block. Real texture, even
  faint, carries low frequencies the high-pass does not see, so its ratio is
  well above 1; white noise sits at 1 whatever its level. SGBM fills small
  flat patches between textured edges correctly from their borders, so a
  pixel is gated only where most of its neighbourhood (``5 x`` the block) is
  noise-like, and the gated region is grown by half a block and five
  pixels to reach its rim: large uniform regions, not the faint patch inside a
  textured object.
* **Filling.** A row gap of at most ``fill_gap`` px bounded on both sides
  takes the farther (smaller) of the two disparities, as an occlusion does;
  the pixels left of a row's first disparity, whose partner lies outside
  the right view, take that disparity for up to ``2 * fill_gap`` px.
"""

from __future__ import annotations

import cv2
import numpy as np

from .texture import grey

# Immerkær's kernel over 6: its response to white noise of std s has std s
_HIGH_PASS = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32) / 6.0
# below this spread (grey levels) a block is flat whatever the high-pass says
# (a noise-free uniform block has both at 0)
FLAT_FLOOR = 0.5
# a pixel is gated when at least this share of its neighbourhood, NOISE_REACH
# blocks wide, is noise-like: a wide neighbourhood leaves the faint patches
# inside textured objects to SGBM (teddy +0.6 % density at 3 blocks -> 5)
NOISE_SHARE = 0.6
NOISE_REACH = 5
# the gated mask grows by half a block and this many pixels over the rim the
# share leaves (about a tenth of the neighbourhood, plus the block's own reach)
RIM_PX = 5


def noise_level(view: np.ndarray, window: int) -> np.ndarray:
    """Per pixel, the RMS (grey levels) of the noise-only high-pass over the
    ``window`` x ``window`` block: the local noise a block's spread is
    compared with."""
    h = grey(view).astype(np.float32, order="C")  # C order: filter2D writes into it
    cv2.filter2D(h, -1, _HIGH_PASS, dst=h, borderType=cv2.BORDER_REFLECT)
    cv2.multiply(h, h, dst=h)  # in place, as texture.local_contrast says why
    cv2.boxFilter(h, -1, (window, window), dst=h)
    return cv2.sqrt(h, dst=h)


def untextured(view: np.ndarray, contrast: np.ndarray, window: int, factor: float) -> np.ndarray:
    """Where ``view`` (whose per-pixel block spread is ``contrast``,
    :func:`texture.local_contrast`) has no texture beyond its noise: a mask
    of the pixels whose neighbourhood of ``NOISE_REACH * window`` is mostly
    noise-like."""
    limit = noise_level(view, window)
    limit *= np.float32(factor)
    np.maximum(limit, np.float32(FLAT_FLOOR), out=limit)
    noise_like = cv2.compare(contrast, limit, cv2.CMP_LT)  # 255 where noise-like
    reach = NOISE_REACH * window
    # the count of noise-like pixels (times 255: exact in float32 up to 2^24 / 255)
    count = cv2.boxFilter(noise_like, cv2.CV_32F, (reach, reach), normalize=False)
    gated = (count >= np.float32(255 * NOISE_SHARE * reach * reach)).view(np.uint8)
    # the block's spread and the share both see textured neighbours, which leaves a
    # uniform region's rim (half a block and more) ungated: grow the mask back over it
    grow = 2 * (window // 2 + RIM_PX) + 1
    return cv2.dilate(gated, np.ones((grow, grow), np.uint8)).astype(bool)


def left_right_check(left: np.ndarray, right: np.ndarray, tolerance: float) -> None:
    """Set ``left``'s disparity NaN in place where the right view's disparity
    ``right`` (same columns) at the partner ``x - d`` differs by more than
    ``tolerance`` px. Partners outside the band are left unchecked."""
    w = left.shape[1]
    cols = np.arange(w, dtype=np.float32)[None, :]
    with np.errstate(invalid="ignore"):
        partner = np.rint(cols - left)
        inside = (partner >= 0) & (partner < w)
    idx = np.where(inside, partner, 0).astype(np.intp)
    seen = np.take_along_axis(right, idx, axis=1)
    with np.errstate(invalid="ignore"):
        agree = np.abs(seen - left) <= tolerance
    left[inside & ~agree] = np.nan


def fill_rows(disparity: np.ndarray, gap: int, first_column: int, block_size: int) -> None:
    """Fill holes along rows in place (see the module docstring): gaps of at
    most ``gap`` px bounded on both sides take the smaller neighbour; pixels
    left of a row's first disparity take it, for up to ``2 * gap`` px, when
    that disparity says their partner lies left of the right view (its
    column, ``first_column`` plus its index, minus half a block, is at most it).

    Worked on runs of holes, not pixels: each row gets one valid sentinel
    column, so no run crosses a row, and only the runs' ends are indexed."""
    if gap <= 0:
        return
    h, w = disparity.shape
    stride = w + 1
    valid = np.ones((h, stride), bool)
    valid[:, :w] = np.isfinite(disparity)
    flat = valid.ravel()
    edges = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    starts = edges[~flat[edges]]  # a hole after a valid pixel
    if not flat[0]:
        starts = np.concatenate(([0], starts))
    ends = edges[flat[edges]]  # a valid pixel after a hole
    ends = ends[ends > starts[0]] if starts.size else ends
    starts = starts[: ends.size]
    col_s, col_e = starts % stride, ends % stride
    values = np.concatenate([disparity, np.zeros((h, 1), disparity.dtype)], axis=1).ravel()
    after = values[ends]  # the run's right neighbour (col_e == w: the sentinel)
    inner = (col_s > 0) & (col_e < w) & (ends - starts <= gap)
    before = values[np.maximum(starts - 1, 0)]
    edge = (col_s == 0) & (col_e < w) & (after >= first_column + col_e - block_size // 2)
    fill_s = np.concatenate([starts[inner], np.maximum(starts[edge], ends[edge] - 2 * gap)])
    fill_e = np.concatenate([ends[inner], ends[edge]])
    fill_v = np.concatenate([np.minimum(before[inner], after[inner]), after[edge]])
    lengths = fill_e - fill_s
    if not lengths.size:
        return
    idx = np.repeat(fill_s - np.cumsum(np.concatenate(([0], lengths[:-1]))), lengths)
    idx += np.arange(int(lengths.sum()))
    values[idx] = np.repeat(fill_v, lengths)
    disparity[...] = values.reshape(h, stride)[:, :w]
