"""The calibration board: one definition for the sim that renders it and the
calibration that detects it, its validation and its corner numbering."""

from __future__ import annotations

import numpy as np
import pytest
from rigsync.calibration.board import BoardSpec
from rigsync.drivers.board import Board
from rigsync.drivers.sim import board as sim_board


def test_calibration_and_the_sim_share_one_board() -> None:
    assert BoardSpec is Board and sim_board.Board is Board
    # so a board built on one side is equal (and hashes equal) on the other
    assert BoardSpec(9, 6, 0.06) == sim_board.Board(9, 6, 0.06)
    assert len({BoardSpec(9, 6, 0.06), Board(9, 6, 0.06)}) == 1


def test_object_points_numbered_row_by_row() -> None:
    """Corner k is (k mod cols, k div cols) squares from the first, in the
    board plane: the order OpenCV's detectors return corners in."""
    board = Board(4, 3, 0.025)
    pts = board.object_points()
    assert pts.dtype == np.float32 and pts.shape == (12, 3)
    k = np.arange(12)
    expected = np.stack([k % 4, k // 4, np.zeros(12)], axis=1) * 0.025
    np.testing.assert_allclose(pts, expected, atol=1e-7)
    assert board.size == (4, 3)


def test_parse_reads_cols_then_rows() -> None:
    board = BoardSpec.parse(" 10 X 7 ", 0.03)
    assert (board.cols, board.rows, board.square_m) == (10, 7, 0.03)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((1, 6, 0.06), "at least 2x2 inner corners, got 1x6"),
        ((9, 0, 0.06), "at least 2x2 inner corners, got 9x0"),
        ((9.0, 6, 0.06), "board cols must be a whole number, got 9.0"),
        ((9, True, 0.06), "board rows must be a whole number, got True"),
        ((9, 6, 0.0), "square size must be positive, got 0.0"),
        ((9, 6, float("nan")), "square size must be positive, got nan"),
        ((9, 6, 0.06, -0.1), "margin_squares must be a finite number >= 0, got -0.1"),
    ],
)
def test_bad_boards_are_refused_with_the_value(args: tuple, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Board(*args)


def test_parse_refuses_other_shapes() -> None:
    for text in ("9-6", "9x", "x6", "9x6x2", "nine by six"):
        with pytest.raises(ValueError, match=f"COLSxROWS inner corners like 9x6, got '{text}'"):
            BoardSpec.parse(text, 0.025)
