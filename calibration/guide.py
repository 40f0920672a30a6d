"""Guided capture: what makes a board view new, and which regions of the image
the board has not reached yet, so a person holding it can be told where to go."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

GRID = 3
CELL_NAMES = [
    [f"{v}-{h}" for h in ("left", "centre", "right")] for v in ("top", "middle", "bottom")
]
MIN_DISTANCE = 0.12  # signature distance under which a view is "like one we have"


def signature(corners: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Where the board is, how big and how tilted: what makes views different."""
    w, h = size
    hull = cv2.convexHull(corners.astype(np.float32))
    area = cv2.contourArea(hull) / (w * h)
    x0, y0 = corners.min(axis=0)
    x1, y1 = corners.max(axis=0)
    aspect = (x1 - x0) / max(y1 - y0, 1.0)
    c = corners.mean(axis=0)
    return np.array([c[0] / w, c[1] / h, 2.0 * np.sqrt(area), 0.25 * np.log(aspect)])


def cell(sig: np.ndarray) -> tuple[int, int]:
    """The (row, column) of the 3x3 grid of image regions a view's centre is in."""
    return min(int(sig[1] * GRID), GRID - 1), min(int(sig[0] * GRID), GRID - 1)


@dataclass
class Coverage:
    """The views accepted so far and the regions they reached."""

    size: tuple[int, int]
    signatures: list[np.ndarray] = field(default_factory=list)
    cells: set[tuple[int, int]] = field(default_factory=set)

    def add(self, corners: np.ndarray) -> bool:
        """Accept a view unless it is too like one already taken."""
        sig = signature(corners, self.size)
        if (
            self.signatures
            and min(float(np.linalg.norm(sig - s)) for s in self.signatures) < MIN_DISTANCE
        ):
            return False
        self.signatures.append(sig)
        self.cells.add(cell(sig))
        return True

    def missing(self) -> list[str]:
        return [
            CELL_NAMES[r][c] for r in range(GRID) for c in range(GRID) if (r, c) not in self.cells
        ]

    def hint(self) -> str:
        """What to do next, in words."""
        missing = self.missing()
        sizes = [s[2] for s in self.signatures]
        extra = "" if max(sizes) - min(sizes) > 0.25 else "; vary the distance too"
        where = f"not yet: {', '.join(missing)}" if missing else "every region seen"
        return where + extra
