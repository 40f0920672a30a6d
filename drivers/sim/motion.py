"""Scripted camera motion through a textured room, with ground-truth poses.

Visual odometry can only be measured against a path that is known exactly,
so the sim rig here moves along a script (straight lines and arcs, with a
small roll/pitch wobble and a height bob such as a hand-held or swimming rig
has) through a room whose walls, floor, ceiling and pillars are textured, so
that a 10 m path with turns sees structure all the way.

The ground truth (:class:`Pose` per pair) is for tests and benchmarks only;
an estimator is given the rendered images and the calibration, never these.

World coordinates are the first left camera's optical frame (REP 103 optical:
x right, y down, z forward); a pose maps camera coordinates to the world,
``X_world = R @ X_cam + C``. Heading turns about the world's y axis, positive
towards +x (a turn to the right).
"""

from __future__ import annotations

import functools
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from .config import MotionConfig, SimConfig
from .scene import PinholeCamera, Scene, StereoGeometry, _Box, _Plane, _sample, make_texture


@dataclass(frozen=True)
class Pose:
    """A camera pose: ``X_world = R @ X_cam + C``."""

    R: np.ndarray
    C: np.ndarray

    def relative_to(self, origin: Pose) -> Pose:
        """This pose in ``origin``'s camera frame."""
        return Pose(origin.R.T @ self.R, origin.R.T @ (self.C - origin.C))


@dataclass(frozen=True)
class Straight:
    """Move ``length_m`` along the current heading."""

    length_m: float


@dataclass(frozen=True)
class Arc:
    """Turn ``angle_deg`` (positive to the right) on a circle of ``radius_m``."""

    radius_m: float
    angle_deg: float


Segment = Straight | Arc


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class ScriptedPath:
    """Segments driven one after the other from the world origin, heading +z.

    ``roll_deg``/``pitch_deg`` are the amplitudes of a slow wobble and
    ``bob_m`` of a vertical bob, all zero at the start (so the first pose is
    the world frame) and periodic over ``wobble_period_m`` of path."""

    segments: tuple[Segment, ...]
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    bob_m: float = 0.0
    wobble_period_m: float = 4.0

    @property
    def length_m(self) -> float:
        return float(
            sum(
                s.length_m if isinstance(s, Straight) else s.radius_m * np.radians(abs(s.angle_deg))
                for s in self.segments
            )
        )

    def _planar(self, dist: float) -> tuple[np.ndarray, float]:
        """(x, z) position and heading after ``dist`` metres of path."""
        pos = np.zeros(2)
        heading = 0.0
        left = dist
        for seg in self.segments:
            if isinstance(seg, Straight):
                step = min(left, seg.length_m)
                pos = pos + step * np.array([np.sin(heading), np.cos(heading)])
            else:
                full = seg.radius_m * np.radians(abs(seg.angle_deg))
                step = min(left, full)
                turn = np.sign(seg.angle_deg) * step / seg.radius_m
                # centre of the circle lies to the side the path turns to
                side = np.sign(seg.angle_deg)
                normal = side * np.array([np.cos(heading), -np.sin(heading)])
                centre = pos + seg.radius_m * normal
                end_heading = heading + turn
                end_normal = side * np.array([np.cos(end_heading), -np.sin(end_heading)])
                pos = centre - seg.radius_m * end_normal
                heading = end_heading
            left -= step
            if left <= 0.0:
                break
        return pos, heading

    def pose_at(self, dist: float) -> Pose:
        (x, z), heading = self._planar(dist)
        phase = 2.0 * np.pi * dist / self.wobble_period_m
        roll = np.radians(self.roll_deg) * np.sin(phase)
        pitch = np.radians(self.pitch_deg) * np.sin(0.5 * phase)
        y = -self.bob_m * np.sin(phase)
        R = _rot_y(heading) @ _rot_x(pitch) @ _rot_z(roll)
        return Pose(R, np.array([x, y, z]))

    def poses(self, n: int) -> list[Pose]:
        """``n`` poses spaced evenly along the whole path, first and last included."""
        if n < 2:
            raise ValueError(f"n must be at least 2 poses, got {n}")
        return [self.pose_at(d) for d in np.linspace(0.0, self.length_m, n)]


def turning_path() -> ScriptedPath:
    """About 10 m: straight, a right turn, straight, a left turn, straight,
    with 2° of roll, 1.5° of pitch and 3 cm of bob."""
    return ScriptedPath(
        (Straight(2.5), Arc(2.0, 60.0), Straight(2.0), Arc(2.0, -60.0), Straight(1.3)),
        roll_deg=2.0,
        pitch_deg=1.5,
        bob_m=0.03,
    )


@dataclass(frozen=True)
class ScriptedMotion:
    """A path driven at a constant speed in scene time: what a live sim rig
    with a ``motion`` block does. ``loop`` starts over at the path's start
    after its end; without it the rig stops at the end."""

    path: ScriptedPath
    speed_mps: float
    loop: bool = True

    def distance(self, t_s: float) -> float:
        """Metres of path driven at scene time ``t_s`` (none before 0)."""
        d = self.speed_mps * max(t_s, 0.0)
        length = self.path.length_m
        return d % length if self.loop else min(d, length)

    def pose(self, t_s: float) -> Pose:
        """The left camera's true pose at scene time ``t_s``."""
        return self.path.pose_at(self.distance(t_s))


def path_of(config: MotionConfig) -> ScriptedPath:
    """The scripted path a ``motion`` block names."""
    wobble = dict(
        roll_deg=config.roll_deg,
        pitch_deg=config.pitch_deg,
        bob_m=config.bob_m,
        wobble_period_m=config.wobble_period_m,
    )
    if config.path == "straight":
        return ScriptedPath((Straight(config.length_m),), **wobble)
    if config.path == "arc":
        return ScriptedPath((Arc(config.radius_m, config.angle_deg),), **wobble)
    return ScriptedPath(turning_path().segments, **wobble)


def scripted_motion(config: MotionConfig) -> ScriptedMotion:
    return ScriptedMotion(path_of(config), config.speed_mps, config.loop)


@functools.lru_cache(maxsize=4)
def _room_textures(seed: int) -> tuple[np.ndarray, ...]:
    """Four tiles (walls, floor, ceiling, pillars), made once per seed: each
    costs a few FFTs of 512x512. Surfaces sharing a tile sample different
    parts of it (a tile spans 5-10 m), so no two look alike."""
    return tuple(make_texture(seed * 11 + k) for k in range(4))


def room_around(path: ScriptedPath, seed: int = 0, margin_m: float = 2.5) -> Scene:
    """A textured room enclosing ``path``: four walls ``margin_m`` beyond its
    extent, a floor 1.2 m below the camera, a ceiling 1.8 m above, and pillars
    beside the path every couple of metres (kept 0.8 m clear of it)."""
    pts = np.array([path.pose_at(d).C for d in np.linspace(0.0, path.length_m, 200)])
    lo = pts.min(axis=0) - margin_m
    hi = pts.max(axis=0) + margin_m
    scene = Scene(SimConfig(seed=seed, box=None, wall_distance_m=None, ground=False))
    walls_tex, floor_tex, ceiling_tex, pillar_tex = _room_textures(seed)
    t = 0.25  # wall thickness
    y0, y1 = -1.8, 1.2
    walls = [
        ((lo[0] - t, y0, lo[2]), (lo[0], y1, hi[2])),
        ((hi[0], y0, lo[2]), (hi[0] + t, y1, hi[2])),
        ((lo[0], y0, lo[2] - t), (hi[0], y1, lo[2])),
        ((lo[0], y0, hi[2]), (hi[0], y1, hi[2] + t)),
    ]
    surfaces: list[_Box | _Plane] = [
        _Box(np.array(a, np.float32), np.array(b, np.float32), walls_tex, 0.02) for a, b in walls
    ]
    surfaces.append(_Plane(1, y1, floor_tex, 0.015, shade=0.9))
    surfaces.append(_Plane(1, y0, ceiling_tex, 0.02, shade=0.75))
    rng = np.random.default_rng(seed)
    for d in np.arange(1.0, path.length_m, 1.6):
        p = path.pose_at(d)
        side = 1.0 if rng.random() < 0.5 else -1.0
        offset = side * rng.uniform(1.0, 1.8)
        centre = p.C + p.R @ np.array([offset, 0.0, rng.uniform(0.5, 1.5)])
        if np.min(np.linalg.norm((pts - centre)[:, [0, 2]], axis=1)) < 0.8:
            continue
        half = rng.uniform(0.15, 0.3)
        top = rng.uniform(-1.5, 0.3)
        a = np.array([centre[0] - half, top, centre[2] - half], np.float32)
        b = np.array([centre[0] + half, y1, centre[2] + half], np.float32)
        surfaces.append(_Box(a, b, pillar_tex, 0.01))
    scene.add_static(surfaces)
    return scene


def _wrapped_texels(coord_m: np.ndarray, texel_m: float, size: int) -> np.ndarray:
    """``np.mod(coord_m / texel_m, size)`` as float32, for a power-of-two
    ``size``: ``u - size * floor(u / size)`` is then the same number (the
    division and product are exact, the one subtraction rounds as fmod's
    correction does) at a tenth of the cost of numpy's float modulo, which
    was a third of a moving view's render. Only subnormal coordinates
    (below 1e-300 m) would differ."""
    u = coord_m / texel_m
    k = np.multiply(u, 1.0 / size)
    np.floor(k, out=k)
    k *= size
    np.subtract(u, k, out=u)
    return u.astype(np.float32)


def _sample_flat(texture: np.ndarray, s: np.ndarray, r: np.ndarray, texel_m: float) -> np.ndarray:
    """:func:`_sample` of a flat list of points (remap takes under 32k columns)."""
    n = s.size
    cols = 1024
    rows = -(-n // cols)
    pad = rows * cols - n
    size = texture.shape[0]
    if size & (size - 1):  # not a power of two: the plain modulo
        s2 = np.pad(s, (0, pad)).reshape(rows, cols)
        r2 = np.pad(r, (0, pad)).reshape(rows, cols)
        return _sample(texture, s2, r2, texel_m).ravel()[:n]
    mx = np.zeros(rows * cols, np.float32)  # padding samples texel 0, as _sample's would
    my = np.zeros(rows * cols, np.float32)
    mx[:n] = _wrapped_texels(s, texel_m, size)
    my[:n] = _wrapped_texels(r, texel_m, size)
    out = cv2.remap(
        texture,
        mx.reshape(rows, cols),
        my.reshape(rows, cols),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_WRAP,
    )
    return out.ravel()[:n]


# a box face's shade by the axis it faces
_SHADE = (np.float32(0.7), np.float32(0.85), np.float32(1.0))
# the 12 edges of a box, as pairs of indices into _Box.corners() (index 4x + 2y + z)
_EDGES = tuple((i, i ^ b) for i in range(8) for b in (1, 2, 4) if i < i ^ b)


class _Caster:
    """A fast ray caster for a moving camera: the camera-frame rays (which
    carry the lens distortion, and cost an iterative undistortion) are built
    once per camera; each pose only rotates them. Every surface's hit distance
    is found first and the texture sampled only where that surface is the
    nearest, which keeps a room of a dozen surfaces cheap to render.

    A box is tested only on the pixels that can see it: the rows and columns
    whose rays reach the bounding rectangle of its part in front of the
    camera (projected), a pixel wider on every side. The walls of a room are
    boxes too, so each costs the band of the image it fills, not the whole
    image (a quarter off a 752x480 render)."""

    NEAR = 1e-3  # the clip plane (camera z, metres) of the windows

    def __init__(self, scene: Scene, camera: PinholeCamera) -> None:
        self.surfaces = scene.static
        at_origin = PinholeCamera(camera.K, camera.D, camera.width, camera.height)
        self.shape = (camera.height, camera.width)
        grid = at_origin.rays(1)  # (H, W, 3), z = 1: (x, y) are normalized coordinates
        rays = grid.reshape(-1, 3)
        self.rays = np.ascontiguousarray(rays.T, dtype=np.float32)  # (3, N)
        self.bounds = (rays[:, :2].min(axis=0), rays[:, :2].max(axis=0))
        # per column the extent of its rays' x, per row of their y (the lens bends the grid)
        self._col_x = (grid[:, :, 0].min(axis=0), grid[:, :, 0].max(axis=0))
        self._row_y = (grid[:, :, 1].min(axis=1), grid[:, :, 1].max(axis=1))
        self._flat = np.arange(rays.shape[0]).reshape(self.shape)  # each pixel's flat index
        # a hit nearer than NEAR (camera z) lies within this distance of the camera
        self._near_reach = self.NEAR * float(np.linalg.norm(rays, axis=1).max())

    def _out_of_view(self, box: _Box, R: np.ndarray, C: np.ndarray) -> bool:
        """True when the box is wholly behind the camera or beside its field
        (its corners' projected extent misses the rays' extent)."""
        cam = (box.corners() - C) @ R  # rows: R^T (X - C)
        z = cam[:, 2]
        if np.all(z < 0.01):
            return True
        if np.any(z < 0.01):
            return False
        xy = cam[:, :2] / z[:, None]
        lo, hi = self.bounds
        return bool(np.any(xy.max(axis=0) < lo) or np.any(xy.min(axis=0) > hi))

    def _window(self, box: _Box, R: np.ndarray, C: np.ndarray) -> tuple[slice, slice] | None:
        """The rows and columns whose rays can hit ``box`` (None: none can).
        The box is clipped to z >= NEAR in the camera frame (its corners in
        front and its edges' crossings of that plane), and a pixel's ray can
        only hit it if the ray's (x, y) falls in the clipped part's projected
        rectangle. A box within reach of a hit nearer than NEAR gets the
        whole image."""
        h, w = self.shape
        gap = np.maximum(np.maximum(box.lo - C, C - box.hi), 0.0)
        if float(np.linalg.norm(gap)) <= self._near_reach:
            return slice(0, h), slice(0, w)
        cam = (box.corners() - C) @ R  # rows: R^T (X - C)
        z = cam[:, 2]
        points = [cam[z >= self.NEAR]]
        for i, j in _EDGES:
            if (z[i] - self.NEAR) * (z[j] - self.NEAR) < 0.0:
                a = (self.NEAR - z[i]) / (z[j] - z[i])
                points.append((cam[i] + a * (cam[j] - cam[i]))[None, :])
        front = np.concatenate(points)
        if front.shape[0] == 0:
            return None  # wholly behind the camera
        xy = front[:, :2] / front[:, 2:3]
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        cols = np.flatnonzero((self._col_x[1] >= lo[0]) & (self._col_x[0] <= hi[0]))
        rows = np.flatnonzero((self._row_y[1] >= lo[1]) & (self._row_y[0] <= hi[1]))
        if cols.size == 0 or rows.size == 0:
            return None
        return (
            slice(max(int(rows[0]) - 1, 0), min(int(rows[-1]) + 2, h)),
            slice(max(int(cols[0]) - 1, 0), min(int(cols[-1]) + 2, w)),
        )

    def render(self, R: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Radiance and true depth along the camera's z axis (H, W) float32
        (inf where nothing) of the camera at ``X_world = R X_cam + C``."""
        # world directions (3, N), unit camera z: R @ ray, as nine scaled sums
        # (a (N, 3) @ (3, 3) product is ten times slower on a busy machine)
        c = self.rays
        d = np.empty_like(c)
        tmp3 = np.empty_like(c[0])
        for i in range(3):
            np.multiply(c[0], np.float32(R[i, 0]), out=d[i])
            for j in (1, 2):
                d[i] += np.multiply(c[j], np.float32(R[i, j]), out=tmp3)
        o = np.asarray(C, np.float64)
        n = d.shape[1]
        h, w = self.shape
        best_t = np.full(n, np.inf, dtype=np.float32)
        best = np.full(n, -1, dtype=np.int32)
        windows: list[tuple[slice, slice] | None] = []
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.float32(1.0) / d
            inv3 = inv.reshape(3, h, w)
            best_t2, best2 = best_t.reshape(h, w), best.reshape(h, w)
            for k, surf in enumerate(self.surfaces):
                if isinstance(surf, _Box):
                    win = None if self._out_of_view(surf, R, o) else self._window(surf, R, o)
                    windows.append(win)
                    if win is None:
                        continue
                    rs, cs = win
                    t = self._slab(surf, inv3[:, rs, cs], o)
                    bt, bk = best_t2[rs, cs], best2[rs, cs]
                else:
                    windows.append((slice(0, h), slice(0, w)))
                    t = np.multiply(inv[surf.axis], np.float32(surf.offset - o[surf.axis]))
                    np.putmask(t, ~(t > 0), np.float32(np.inf))  # nan (parallel), behind
                    bt, bk = best_t, best
                nearer = t < bt
                np.putmask(bk, nearer, k)
                np.minimum(t, bt, out=bt)
        value = np.zeros(n, dtype=np.float32)
        for k, surf in enumerate(self.surfaces):
            win = windows[k]
            if win is None:
                continue
            rs, cs = win
            idx = self._flat[rs, cs][best2[rs, cs] == k]  # the pixels where surf is nearest
            if idx.size == 0:
                continue
            # the hit point, in float64 (texture coordinates of metres-wide tiles), one
            # coordinate at a time and only those the surface's texture needs
            t_hit = best_t[idx].astype(np.float64)

            def p(a: int, t_hit: np.ndarray = t_hit, idx: np.ndarray = idx) -> np.ndarray:
                return o[a] + t_hit * d[a, idx]

            if isinstance(surf, _Box):
                x, y, z = p(0), p(1), p(2)
                on_x = np.minimum(abs(x - surf.lo[0]), abs(x - surf.hi[0])) < 1e-4
                on_y = np.minimum(abs(y - surf.lo[1]), abs(y - surf.hi[1])) < 1e-4
                on_y &= ~on_x  # the faces as one axis each: x, else y, else z
                s = np.where(on_x, z, x)
                r = np.where(on_y, z, y)
                shade: np.ndarray | np.float32 = np.where(
                    on_x, _SHADE[0], np.where(on_y, _SHADE[1], _SHADE[2])
                )
            else:
                s, r = (p(0), p(1)) if surf.axis == 2 else (p(0), p(2))
                shade = np.float32(surf.shade)
            value[idx] = _sample_flat(surf.texture, s, r, surf.texel_m) * shade
        return value.reshape(self.shape), best_t.reshape(self.shape)

    @staticmethod
    def _slab(box: _Box, inv: np.ndarray, o: np.ndarray) -> np.ndarray:
        """Entry distance of rays with inverse directions ``inv`` (3, ...)
        into ``box`` (inf: a miss, or behind)."""
        shape = inv.shape[1:]
        t = np.full(shape, -np.inf, np.float32)
        tfar = np.full(shape, np.inf, np.float32)
        t1, t2, tmp = (np.empty(shape, np.float32) for _ in range(3))
        for a in range(3):
            np.multiply(inv[a], np.float32(box.lo[a] - o[a]), out=t1)
            np.multiply(inv[a], np.float32(box.hi[a] - o[a]), out=t2)
            np.minimum(t1, t2, out=tmp)
            np.maximum(t, tmp, out=t)
            np.maximum(t1, t2, out=tmp)
            np.minimum(tfar, tmp, out=tfar)
        # a miss (tnear > tfar) or behind: inf
        np.putmask(t, tfar < t, np.float32(np.inf))
        np.putmask(t, ~(t > 0), np.float32(np.inf))
        return t


@dataclass(frozen=True)
class StereoFrame:
    seq: int
    left: np.ndarray
    right: np.ndarray
    pose: Pose  # the left camera's ground truth
    left_depth: np.ndarray  # true depth (m) of the raw left image, inf where nothing


def render_sequence(
    scene: Scene,
    geometry: StereoGeometry,
    poses: Sequence[Pose],
    noise_std: float = 1.5,
    seed: int = 0,
) -> Iterator[StereoFrame]:
    """8-bit raw (distorted, unrectified) pairs of the rig with its left camera
    at each pose, as its sensors record them (gain 200, Gaussian noise), with
    the left view's true depth."""
    cams = (geometry.left, geometry.right)
    casters = [_Caster(scene, cam) for cam in cams]
    for seq, pose in enumerate(poses):
        images = []
        for side, (cam, caster) in enumerate(zip(cams, casters, strict=True)):
            # the rig's camera ``cam`` (x_cam = cam.R (X_left - cam.C)) carried by the pose
            radiance, depth = caster.render(pose.R @ cam.R.T, pose.C + pose.R @ cam.C)
            signal = radiance * np.float32(200.0)
            if noise_std > 0.0:
                cv2.setRNGSeed(hash((seed, side, seq)) & 0x7FFFFFFF)
                noise = np.empty_like(signal)
                cv2.randn(noise, 0.0, noise_std)  # type: ignore[call-overload]  # scalars: see devices
                signal += noise
            images.append(np.clip(signal + 0.5, 0, 255).astype(np.uint8))
            if side == 0:
                left_depth = depth
        yield StereoFrame(seq, images[0], images[1], pose, left_depth)
