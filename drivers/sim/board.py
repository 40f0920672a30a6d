"""A simulated calibration target: a chessboard seen through the sim cameras.

The board is a plane, so through a distortion-free camera it maps to the
image by a homography. The renderer warps a sharp board texture by that
homography into an ideal image at ``supersample`` times the resolution, then
moves every raw pixel to where the lens (Brown–Conrady, the same model the
scene renderer inverts) would have imaged it, and box-filters down. Edges
come out anti-aliased the way a real sensor integrates them, so detected
corners are as precise as on good real images, at a fraction of the cost of
ray-casting the board.

The board itself (corners, square size, margin, frame) is
:class:`rigsync.drivers.board.Board`, the one calibration detects; this module
adds only what rendering needs: its printed extent on whole texels, its
texture, the renderer and the poses.
"""

from __future__ import annotations

from functools import cache

import cv2
import numpy as np

from ..board import Board
from .scene import PinholeCamera, undistort_points

__all__ = [
    "TEXELS_PER_SQUARE",
    "Board",
    "BoardRenderer",
    "board_poses",
    "outline",
    "pose_from",
    "printed_extent",
    "render_pair",
]

TEXELS_PER_SQUARE = 48


def printed_extent(board: Board) -> tuple[float, float, float, float]:
    """x0, y0, x1, y1 of the printed board (squares plus margin) in board
    metres, on whole texels of the rendered texture so that every square edge
    falls exactly on a texel boundary."""
    a = board.square_m / TEXELS_PER_SQUARE
    m = round((1.0 + board.margin_squares) * TEXELS_PER_SQUARE) * a
    s = board.square_m
    return -m, -m, (board.cols - 1) * s + m, (board.rows - 1) * s + m


def outline(board: Board) -> np.ndarray:
    """The printed board's four corners in the board frame, (4, 3)."""
    x0, y0, x1, y1 = printed_extent(board)
    return np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], dtype=np.float64)


@cache
def _texture(board: Board) -> tuple[np.ndarray, np.ndarray]:
    """The printed board as an image, and the map from its pixels to board metres."""
    t = TEXELS_PER_SQUARE
    x0, y0, x1, y1 = printed_extent(board)
    w = round((x1 - x0) / board.square_m * t)
    h = round((y1 - y0) / board.square_m * t)
    xs = x0 + (np.arange(w) + 0.5) * board.square_m / t
    ys = y0 + (np.arange(h) + 0.5) * board.square_m / t
    inside_x = (xs > -board.square_m) & (xs < board.cols * board.square_m)
    inside_y = (ys > -board.square_m) & (ys < board.rows * board.square_m)
    cell = np.floor(ys / board.square_m)[:, None] + np.floor(xs / board.square_m)[None, :]
    dark = (cell % 2 == 0) & inside_y[:, None] & inside_x[None, :]
    image = np.where(dark, 0.08, 0.92).astype(np.float32)
    # texel (u, v) -> board (x, y): pixel centres at (u + 0.5) texels
    a = board.square_m / t
    to_board = np.array([[a, 0.0, x0 + 0.5 * a], [0.0, a, y0 + 0.5 * a], [0.0, 0.0, 1.0]])
    return image, to_board


class BoardRenderer:
    """Renders a board pose as one camera sees it (raw, distorted pixels)."""

    def __init__(self, camera: PinholeCamera, supersample: int = 4) -> None:
        self.camera = camera
        self.s = supersample
        w, h = camera.width, camera.height
        # where each raw pixel's ray lands in the ideal (distortion-free) image:
        # exact on a coarse grid, linearly interpolated in between (the lens
        # model is smooth: under 0.01 px error at a 4 px step). Interpolation
        # is done in float64 with weight matrices; cv2.remap would quantize
        # positions to 1/32 of a grid step.
        step = 4
        s = supersample
        us = np.arange(0, w + step, step, dtype=np.float64)
        vs = np.arange(0, h + step, step, dtype=np.float64)
        uu, vv = np.meshgrid(us, vs)
        pts = np.stack([uu.ravel(), vv.ravel()], axis=1).reshape(-1, 1, 2)
        norm = undistort_points(pts, camera.K, camera.D).reshape((*uu.shape, 2))
        K = camera.K
        ideal_u = K[0, 0] * norm[..., 0] + K[0, 2]
        ideal_v = K[1, 1] * norm[..., 1] + K[1, 2]
        # hi-res sample k of pixel u sits at u + (k + 0.5)/s - 0.5
        wx = _linear_weights(us, (np.arange(w * s) + 0.5) / s - 0.5)
        wy = _linear_weights(vs, (np.arange(h * s) + 0.5) / s - 0.5)
        # the ideal image is rendered at s x: pixel u -> s·u + (s - 1)/2
        self._map_u = ((wy @ ideal_u @ wx.T) * s + (s - 1) / 2).astype(np.float32)
        self._map_v = ((wy @ ideal_v @ wx.T) * s + (s - 1) / 2).astype(np.float32)
        self._scale = np.array([[s, 0, (s - 1) / 2], [0, s, (s - 1) / 2], [0, 0, 1]])

    def homography(self, board: Board, R_board: np.ndarray, t_board: np.ndarray) -> np.ndarray:
        """Board metres -> ideal pixels of this camera, for a board pose in the world."""
        cam = self.camera
        R = cam.R @ R_board
        t = cam.R @ (t_board - cam.C)
        return cam.K @ np.column_stack([R[:, 0], R[:, 1], t])

    def render(
        self, board: Board, R_board: np.ndarray, t_board: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The board's radiance (float32 0..1) and coverage (0..1) in raw pixels."""
        texture, to_board = _texture(board)
        H = self._scale @ self.homography(board, R_board, t_board) @ to_board
        w, h = self.camera.width * self.s, self.camera.height * self.s
        ideal = cv2.warpPerspective(
            texture,
            H,
            (w, h),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0.0,
        )
        mask = cv2.warpPerspective(
            np.ones_like(texture),
            H,
            (w, h),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0.0,
        )
        size = (self.camera.width, self.camera.height)
        raw = cv2.remap(ideal, self._map_u, self._map_v, cv2.INTER_LINEAR)
        raw_mask = cv2.remap(mask, self._map_u, self._map_v, cv2.INTER_LINEAR)
        return (
            cv2.resize(raw, size, interpolation=cv2.INTER_AREA),
            cv2.resize(raw_mask, size, interpolation=cv2.INTER_AREA),
        )


def _linear_weights(grid: np.ndarray, at: np.ndarray) -> np.ndarray:
    """(len(at), len(grid)) matrix of linear interpolation weights."""
    i = np.clip(np.searchsorted(grid, at, side="right") - 1, 0, len(grid) - 2)
    f = (at - grid[i]) / (grid[i + 1] - grid[i])
    weights = np.zeros((len(at), len(grid)))
    rows = np.arange(len(at))
    weights[rows, i] = 1.0 - f
    weights[rows, i + 1] = f
    return weights


def pose_from(
    rvec_deg: tuple[float, float, float], center_m: tuple[float, float, float], board: Board
) -> tuple[np.ndarray, np.ndarray]:
    """Board rotation and translation that put the board's centre at ``center_m``."""
    R, _ = cv2.Rodrigues(np.radians(np.asarray(rvec_deg, dtype=np.float64)))
    x0, y0, x1, y1 = printed_extent(board)
    centre_board = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    return R, np.asarray(center_m, dtype=np.float64) - R @ centre_board


def board_poses(
    board: Board,
    cameras: list[PinholeCamera],
    count: int,
    seed: int = 0,
    distance_m: tuple[float, float] = (0.7, 1.6),
    max_tilt_deg: float = 35.0,
    spread: float = 1.0,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``count`` poses that keep the whole board inside every camera, spread
    over a 3x3 grid of image regions and tilted in turn, as a careful person
    holds a board for calibration. ``spread`` scales the grid about the image
    centre: 1 reaches the image's corners, 0 puts every board in the middle,
    as a hurried person does (views that leave the lens edges unseen)."""
    rng = np.random.default_rng(seed)
    poses: list[tuple[np.ndarray, np.ndarray]] = []
    cam = cameras[0]
    K = cam.K
    attempts = 0
    while len(poses) < count:
        attempts += 1
        if attempts > 100 * count:
            raise RuntimeError("cannot place the board in view; is it too large for the field?")
        k = len(poses)
        gx, gy = (k % 3), (k // 3) % 3
        z = rng.uniform(*distance_m)
        tilt = rng.uniform(-max_tilt_deg, max_tilt_deg, size=2)
        rvec = (tilt[0], tilt[1], rng.uniform(-15.0, 15.0))
        # aim at one cell of a 3x3 grid; pull towards the centre until the board fits
        u = cam.width * (0.15 + 0.35 * gx + rng.uniform(-0.05, 0.05))
        v = cam.height * (0.15 + 0.35 * gy + rng.uniform(-0.05, 0.05))
        u = K[0, 2] + spread * (u - K[0, 2])
        v = K[1, 2] + spread * (v - K[1, 2])
        for pull in np.linspace(0.0, 1.0, 8):
            uu = u + pull * (K[0, 2] - u)
            vv = v + pull * (K[1, 2] - v)
            centre = (
                (uu - K[0, 2]) / K[0, 0] * z,
                (vv - K[1, 2]) / K[1, 1] * z,
                z,
            )
            R, t = pose_from(rvec, centre, board)
            printed = outline(board) @ R.T + t
            if all(_inside(c, printed, margin=6.0) for c in cameras):
                poses.append((R, t))
                break
    return poses


def _inside(cam: PinholeCamera, points: np.ndarray, margin: float) -> bool:
    if np.any(cam.depth_of(points) < 0.1):
        return False
    px = cam.project(points)
    return bool(
        np.all(
            (px[:, 0] > margin)
            & (px[:, 0] < cam.width - 1 - margin)
            & (px[:, 1] > margin)
            & (px[:, 1] < cam.height - 1 - margin)
        )
    )


def render_pair(
    board: Board,
    pose: tuple[np.ndarray, np.ndarray],
    renderers: tuple[BoardRenderer, BoardRenderer],
    *,
    background: float = 0.45,
    noise_std: float = 1.5,
    blur_sigma: float = 0.0,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """8-bit left and right images of the board in front of a plain background."""
    rng = np.random.default_rng(seed)
    out = []
    for r in renderers:
        value, mask = r.render(board, *pose)
        img = value * mask + background * (1.0 - mask)
        if blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
        img = img * 230.0 + rng.standard_normal(img.shape).astype(np.float32) * noise_std
        out.append(np.clip(img + 0.5, 0, 255).astype(np.uint8))
    return out[0], out[1]
