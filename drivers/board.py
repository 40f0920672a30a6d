"""The calibration target: a printed chessboard, described once.

A board is a physical thing held in front of a rig, like a device: the sim
renders it (drivers/sim/board.py) and calibration finds it in images and
calibrates against its corners (calibration/board.py re-exports it as
``BoardSpec``). Both need the same corner count, square size and corner
numbering, so they share this one definition; it lives in ``drivers``
because ``drivers`` imports none of the other packages.

Board frame: x along the ``cols`` inner corners, y along the ``rows``, z into
the board; inner corner (i, j) at (i·square, j·square, 0), numbered row by
row as OpenCV's detectors number them.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

__all__ = ["Board"]


@dataclass(frozen=True)
class Board:
    """``cols x rows`` inner corners (not squares: a 10x7-square board has
    9x6 inner corners), ``square_m`` the side of one square in metres and
    ``margin_squares`` the white border around the squares, in squares (the
    detectors want a light border to find the board's outer edge)."""

    cols: int  # inner corners along the board's width (x)
    rows: int  # inner corners along its height (y)
    square_m: float
    margin_squares: float = 0.8

    def __post_init__(self) -> None:
        for name in ("cols", "rows"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise ValueError(f"board {name} must be a whole number, got {value!r}")
        if self.cols < 2 or self.rows < 2:
            raise ValueError(f"board needs at least 2x2 inner corners, got {self.cols}x{self.rows}")
        if not (math.isfinite(self.square_m) and self.square_m > 0):
            raise ValueError(f"square size must be positive, got {self.square_m}")
        if not (math.isfinite(self.margin_squares) and self.margin_squares >= 0):
            raise ValueError(
                f"board margin_squares must be a finite number >= 0, got {self.margin_squares}"
            )

    @classmethod
    def parse(cls, text: str, square_m: float) -> Board:
        """``"9x6"`` -> 9 by 6 inner corners."""
        m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
        if not m:
            raise ValueError(f"board must be COLSxROWS inner corners like 9x6, got {text!r}")
        return cls(int(m.group(1)), int(m.group(2)), square_m)

    @property
    def size(self) -> tuple[int, int]:
        """``(cols, rows)``, the pattern size OpenCV's detectors take."""
        return self.cols, self.rows

    def object_points(self) -> np.ndarray:
        """Inner corners in the board frame (N, 3) float32, row by row, as
        OpenCV orders them."""
        j, i = np.mgrid[0 : self.rows, 0 : self.cols]
        pts = np.stack([i.ravel(), j.ravel(), np.zeros(i.size)], axis=1)
        return (pts * self.square_m).astype(np.float32)
