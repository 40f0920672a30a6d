"""The trigger sequence number burnt into every raw sim image.

32 bits, most significant first; bit i is an 8x8 block at rows 0-7, columns
8i..8i+7, 255 for 1 and 0 for 0. The pairing code never reads it: it lets a
test (or a person looking at a frame) check from outside which trigger
exposed an image.
"""

from __future__ import annotations

import numpy as np

BITS = 32
BLOCK = 8
WIDTH = BITS * BLOCK  # the narrowest image the code fits in
_WEIGHTS = (1 << np.arange(BITS - 1, -1, -1, dtype=np.uint64)).astype(np.uint64)


def stamp(image: np.ndarray, seq: int) -> None:
    """Write ``seq`` (mod 2**32) into the top-left corner of ``image`` in place."""
    value = seq & 0xFFFFFFFF
    bits = (value >> np.arange(BITS - 1, -1, -1)) & 1
    row = np.repeat(bits.astype(np.uint8) * 255, BLOCK)
    image[:BLOCK, : BITS * BLOCK] = row[None, :]


def decode(image: np.ndarray) -> int:
    """The sequence number stamped into ``image``: each block read at its
    centre pixel against mid-grey, so noise on the block does not matter."""
    centres = image[BLOCK // 2, BLOCK // 2 : BITS * BLOCK : BLOCK]
    bits = (centres.astype(np.int32) > 127).astype(np.uint64)
    return int((bits * _WEIGHTS).sum())
