"""A ray-cast 3-D scene with known depth, seen through distorted pinhole cameras.

The simulated rig has to be a fair test of calibration, rectification and
matching, so its images are rendered the way real optics form them: every
raw pixel's ray comes from inverting the Brown–Conrady model (k1 k2 p1 p2 k3),
the right camera sits ``baseline`` to the right with a small rotation, and
texture is fixed to the world so both views see the same surface. Pixels are
supersampled and box-filtered, which keeps the texture from aliasing
differently in the two views.

World coordinates are the left camera's optical frame (REP 103: x right,
y down, z forward). The ray parameter of a ray ``C + t·d`` with
``d = R^T (x, y, 1)`` is the depth along the camera's own z axis, so ground
truth depth falls out of the intersection directly.

Static surfaces are rendered once per camera and cached; moving boxes are
ray-cast only inside their projected bounding box each frame. The static
render of a camera is also kept for the next view of the same scene through
the same camera (:data:`STATIC_RENDERS_KEPT`): a rig rebuilt after a settings
change, or started again, renders its world in no time instead of seconds.
"""

from __future__ import annotations

import functools
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from .config import BoxConfig, SimConfig

_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)


def undistort_points(pts: np.ndarray, K: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Normalized coordinates of distorted pixels, iterated to convergence
    (OpenCV 4 calls this ``undistortPointsIter``; OpenCV 5 folds it into
    ``undistortPoints``)."""
    iterate = getattr(cv2, "undistortPointsIter", None)
    if iterate is not None:
        return iterate(pts, K, D, None, None, _CRITERIA)
    return cv2.undistortPoints(pts, K, D, None, None, None, _CRITERIA)


@dataclass(frozen=True)
class PinholeCamera:
    """A camera with OpenCV's model: ``x_cam = R (X_world - C)``, then
    projection through ``K`` with distortion ``D`` (k1 k2 p1 p2 k3)."""

    K: np.ndarray
    D: np.ndarray
    width: int
    height: int
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    C: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def rvec_tvec(self) -> tuple[np.ndarray, np.ndarray]:
        rvec, _ = cv2.Rodrigues(self.R)
        return rvec.ravel(), -self.R @ self.C

    def rays(self, supersample: int = 1) -> np.ndarray:
        """World-frame ray directions (rows, cols, 3), float32, for sample
        points spread evenly inside each pixel; z-component 1 in camera frame."""
        s = supersample
        offsets = (np.arange(s) + 0.5) / s - 0.5
        us = (np.arange(self.width)[:, None] + offsets[None, :]).ravel()
        vs = (np.arange(self.height)[:, None] + offsets[None, :]).ravel()
        uu, vv = np.meshgrid(us, vs)
        pts = np.stack([uu.ravel(), vv.ravel()], axis=1).astype(np.float64).reshape(-1, 1, 2)
        norm = undistort_points(pts, self.K, self.D).reshape(-1, 2)
        dirs_cam = np.concatenate([norm, np.ones((norm.shape[0], 1))], axis=1)
        dirs_world = dirs_cam @ self.R  # row-vector form of R^T d
        return dirs_world.reshape(uu.shape[0], uu.shape[1], 3).astype(np.float32)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) of world points (N, 3), distortion included."""
        rvec, tvec = self.rvec_tvec
        px, _ = cv2.projectPoints(points.astype(np.float64), rvec, tvec, self.K, self.D)
        return px.reshape(-1, 2)

    def depth_of(self, points: np.ndarray) -> np.ndarray:
        return ((points - self.C) @ self.R.T)[:, 2]


@dataclass(frozen=True)
class EquirectCamera:
    """A catadioptric panoramic camera as its HDMI capture card delivers it: an
    equirectangular image, azimuth across the width (the full 360°, 0 at the
    centre column, positive to the left) and elevation down the rows
    (``vfov_deg`` in all, positive up). Rays are unit vectors, so the ray
    parameter of a hit is its range. Axes as the scene's: x right, y down, z
    forward."""

    width: int
    height: int
    vfov_deg: float
    C: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def angles(self, supersample: int = 1) -> tuple[np.ndarray, np.ndarray]:
        s = supersample
        offsets = (np.arange(s) + 0.5) / s - 0.5
        us = (np.arange(self.width)[:, None] + offsets[None, :]).ravel()
        vs = (np.arange(self.height)[:, None] + offsets[None, :]).ravel()
        azimuth = (self.width / 2.0 - 0.5 - us) * (2.0 * np.pi / self.width)
        elevation = (self.height / 2.0 - 0.5 - vs) * (np.radians(self.vfov_deg) / self.height)
        return azimuth, elevation

    def rays(self, supersample: int = 1) -> np.ndarray:
        az, el = self.angles(supersample)
        a, e = np.meshgrid(az, el)
        dirs = np.stack([-np.cos(e) * np.sin(a), -np.sin(e), np.cos(e) * np.cos(a)], axis=-1)
        return dirs.astype(np.float32)


@functools.lru_cache(maxsize=64)
def make_texture(seed: int, size: int = 512) -> np.ndarray:
    """A seamless band-limited noise tile in [0, 1]: octaves of Gaussian-filtered
    white noise, filtered in the Fourier domain so the tile wraps without seams.
    Read-only and shared: the same seed gives the same tile, made once."""
    rng = np.random.default_rng(seed)
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.fftfreq(size)[None, :]
    f2 = fx * fx + fy * fy
    tile = np.zeros((size, size))
    for sigma, weight in ((1.0, 1.0), (2.5, 0.9), (7.0, 0.7), (20.0, 0.5)):
        noise = np.fft.fft2(rng.standard_normal((size, size)))
        octave = np.fft.ifft2(noise * np.exp(-2.0 * (np.pi * sigma) ** 2 * f2)).real
        tile += weight * octave / octave.std()
    lo, hi = np.percentile(tile, [1.0, 99.0])
    return _frozen(np.clip((tile - lo) / (hi - lo) * 0.8 + 0.1, 0.0, 1.0).astype(np.float32))


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


def _sample(texture: np.ndarray, s_m: np.ndarray, r_m: np.ndarray, texel_m: float) -> np.ndarray:
    n = texture.shape[0]
    mx = np.mod(s_m / texel_m, n).astype(np.float32)
    my = np.mod(r_m / texel_m, n).astype(np.float32)
    return cv2.remap(texture, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)


@dataclass
class _Box:
    lo: np.ndarray
    hi: np.ndarray
    texture: np.ndarray
    texel_m: float

    def corners(self) -> np.ndarray:
        return np.array(
            [
                [x, y, z]
                for x in (self.lo[0], self.hi[0])
                for y in (self.lo[1], self.hi[1])
                for z in (self.lo[2], self.hi[2])
            ]
        )

    def intersect(self, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Slab test: ray parameter of the entry point (inf where missed), and
        the shaded texture value there."""
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / dirs
            t1 = (self.lo - origin) * inv
            t2 = (self.hi - origin) * inv
        tmin = np.minimum(t1, t2)
        tmax = np.maximum(t1, t2)
        axis = np.argmax(tmin, axis=-1)
        tnear = np.max(tmin, axis=-1)
        tfar = np.min(tmax, axis=-1)
        hit = (tnear <= tfar) & (tnear > 0)
        t = np.where(hit, tnear, np.inf).astype(np.float32)
        p = origin + np.where(hit, tnear, np.float32(0.0))[..., None] * dirs
        # texture coordinates on the face that was hit: (x, y) on z-faces,
        # (z, y) on x-faces, (x, z) on y-faces
        s = np.where(axis == 0, p[..., 2], p[..., 0])
        r = np.where(axis == 1, p[..., 2], p[..., 1])
        shade = np.choose(axis, [np.float32(0.7), np.float32(0.85), np.float32(1.0)])
        value = _sample(self.texture, s, r, self.texel_m) * shade
        return t, value


@dataclass
class _Plane:
    """An infinite plane ``X[axis] = offset`` (the wall is z, the ground y)."""

    axis: int
    offset: float
    texture: np.ndarray
    texel_m: float
    shade: float = 1.0

    def intersect(self, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = dirs[..., self.axis]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (np.float32(self.offset) - origin[self.axis]) / d
        t = np.where(np.isfinite(t) & (t > 0), t, np.float32(np.inf))
        tt = np.where(np.isfinite(t), t, np.float32(0.0))[..., None]
        p = origin + tt * dirs
        s, r = (p[..., 0], p[..., 1]) if self.axis == 2 else (p[..., 0], p[..., 2])
        return t, _sample(self.texture, s, r, self.texel_m) * np.float32(self.shade)


class Scene:
    """The world of a :class:`SimConfig`: static wall, ground and box, plus boxes
    that approach over time."""

    def __init__(self, config: SimConfig) -> None:
        self.config = config
        seed = config.seed
        self.static: list[_Box | _Plane] = []
        if config.wall_distance_m is not None:
            self.static.append(_Plane(2, config.wall_distance_m, make_texture(seed * 7 + 1), 0.03))
        if config.ground:
            self.static.append(
                _Plane(1, config.ground_height_m, make_texture(seed * 7 + 2), 0.02, shade=0.9)
            )
        if config.box is not None:
            self.static.append(self._box(config.box, make_texture(seed * 7 + 3)))
        self._moving = list(config.moving_boxes)
        self._moving_textures = [make_texture(seed * 7 + 4 + i) for i in range(len(self._moving))]
        # what the static surfaces are made of, for reusing a camera's static render
        # (None once surfaces are added by hand: they are not described by the config)
        fields = {"seed", "wall_distance_m", "ground", "ground_height_m", "box"}
        self.static_key: str | None = config.model_dump_json(include=fields)

    def add_static(self, surfaces: list[_Box | _Plane]) -> None:
        """More static surfaces (a room around a scripted path, say)."""
        self.static.extend(surfaces)
        self.static_key = None

    @staticmethod
    def _box(box: BoxConfig, texture: np.ndarray) -> _Box:
        lo = np.array([box.x[0], box.y[0], box.z], dtype=np.float32)
        hi = np.array([box.x[1], box.y[1], box.z + box.depth_m], dtype=np.float32)
        return _Box(lo, hi, texture, 0.01)

    @property
    def is_static(self) -> bool:
        return not self._moving

    def moving_box_z(self, index: int, t_s: float) -> float:
        """Front-face distance of moving box ``index`` at scene time ``t_s``."""
        m = self._moving[index]
        period = (m.z_start - m.z_end) / m.speed_mps
        return m.z_start - m.speed_mps * (t_s % period)

    def moving(self, t_s: float) -> list[_Box]:
        boxes = []
        for i, (m, tex) in enumerate(zip(self._moving, self._moving_textures, strict=True)):
            z = self.moving_box_z(i, t_s)
            lo = np.array([m.x[0], m.y[0], z], dtype=np.float32)
            hi = np.array([m.x[1], m.y[1], z + m.depth_m], dtype=np.float32)
            boxes.append(_Box(lo, hi, tex, 0.01))
        return boxes

    @staticmethod
    def cast(
        surfaces: list[_Box | _Plane] | list[_Box], origin: np.ndarray, dirs: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Nearest hit over ``surfaces``: (value, depth), depth inf where nothing."""
        depth = np.full(dirs.shape[:-1], np.inf, dtype=np.float32)
        value = np.zeros(dirs.shape[:-1], dtype=np.float32)
        for surface in surfaces:
            t, v = surface.intersect(origin, dirs)
            nearer = t < depth
            depth = np.where(nearer, t, depth)
            value = np.where(nearer, v, value)
        return value, depth


class SceneView:
    """One camera's view of a scene, with the static part cached.

    ``render(t)`` returns the radiance image (float32, 0..1) and the true
    depth along the camera's z axis (float32 metres, inf where no surface);
    for an :class:`EquirectCamera`, the true range.
    """

    def __init__(
        self, scene: Scene, camera: PinholeCamera | EquirectCamera, supersample: int
    ) -> None:
        self.scene = scene
        self.camera = camera
        self.s = supersample
        self._origin = camera.C.astype(np.float32)
        (
            self._rays_hi,
            self._rays_1,
            self._static_hi,
            self._static_depth_hi,
            self._static_depth,
            self._static_image,
        ) = _static_render(scene, camera, supersample, self._render_static)

    def _render_static(self) -> _StaticRender:
        """The rays and the static part of the image: seconds at 752x480."""
        origin, s, camera = self._origin, self.s, self.camera
        rays_hi = camera.rays(s)
        rays_1 = rays_hi if s == 1 else camera.rays(1)
        static_hi, static_depth_hi = Scene.cast(self.scene.static, origin, rays_hi)
        _, static_depth = Scene.cast(self.scene.static, origin, rays_1)
        image = self._downsample(static_hi)
        arrays = (rays_hi, rays_1, static_hi, static_depth_hi, static_depth, image)
        return tuple(_frozen(a) for a in arrays)  # type: ignore[return-value]

    def _downsample(self, hi: np.ndarray) -> np.ndarray:
        if self.s == 1:
            return hi.copy()
        return cv2.resize(hi, (self.camera.width, self.camera.height), interpolation=cv2.INTER_AREA)

    def _window(self, box: _Box) -> tuple[int, int, int, int] | None:
        """Pixel window (u0, v0, u1, v1) that holds the box, or None if the box
        cannot be seen; the whole image when the box reaches behind the camera."""
        w, h = self.camera.width, self.camera.height
        corners = box.corners()
        if not isinstance(self.camera, PinholeCamera) or np.any(
            self.camera.depth_of(corners) < 0.05
        ):
            return 0, 0, w, h
        px = self.camera.project(corners)
        margin = 4 + 0.05 * (px.max(axis=0) - px.min(axis=0))
        u0, v0 = np.floor(px.min(axis=0) - margin).astype(int)
        u1, v1 = np.ceil(px.max(axis=0) + margin).astype(int)
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, w), min(v1, h)
        if u0 >= u1 or v0 >= v1:
            return None
        return u0, v0, u1, v1

    def render(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        if self.scene.is_static:
            return self._static_image, self._static_depth
        hi = self._static_hi.copy()
        depth_hi = self._static_depth_hi.copy()
        depth = self._static_depth.copy()
        s = self.s
        for box in self.scene.moving(t_s):
            win = self._window(box)
            if win is None:
                continue
            u0, v0, u1, v1 = win
            hs, ws = slice(v0 * s, v1 * s), slice(u0 * s, u1 * s)
            t, v = box.intersect(self._origin, self._rays_hi[hs, ws])
            nearer = t < depth_hi[hs, ws]
            hi[hs, ws] = np.where(nearer, v, hi[hs, ws])
            depth_hi[hs, ws] = np.where(nearer, t, depth_hi[hs, ws])
            t1, _ = box.intersect(self._origin, self._rays_1[v0:v1, u0:u1])
            depth[v0:v1, u0:u1] = np.minimum(depth[v0:v1, u0:u1], t1)
        return self._downsample(hi), depth


_StaticRender = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
STATIC_RENDERS_KEPT = 4  # cameras (two rigs' pairs); about 36 MB each at 752x480, supersample 2
_static_renders: OrderedDict[tuple, _StaticRender] = OrderedDict()
_static_lock = threading.Lock()


def _camera_key(camera: PinholeCamera | EquirectCamera) -> tuple:
    if isinstance(camera, PinholeCamera):
        arrays = (camera.K, camera.D, camera.R, camera.C)
        return (
            "pinhole",
            camera.width,
            camera.height,
            *(np.asarray(a, np.float64).tobytes() for a in arrays),
        )
    return (
        "equirect",
        camera.width,
        camera.height,
        camera.vfov_deg,
        np.asarray(camera.C, np.float64).tobytes(),
    )


def _static_render(
    scene: Scene,
    camera: PinholeCamera | EquirectCamera,
    supersample: int,
    render: Callable[[], _StaticRender],
) -> _StaticRender:
    """``render()``, or what it gave for the same static scene, camera and
    supersampling (the arrays are read-only, so views may share them)."""
    if scene.static_key is None:
        return render()
    key = (scene.static_key, _camera_key(camera), supersample)
    with _static_lock:
        if key in _static_renders:
            _static_renders.move_to_end(key)
            return _static_renders[key]
    arrays = render()
    with _static_lock:
        _static_renders[key] = arrays
        while len(_static_renders) > STATIC_RENDERS_KEPT:
            _static_renders.popitem(last=False)
    return arrays


@dataclass(frozen=True)
class StereoGeometry:
    """The exact calibration of the simulated pair in OpenCV's convention:
    ``X_right = R X_left + T``."""

    left: PinholeCamera
    right: PinholeCamera

    @property
    def R(self) -> np.ndarray:
        return self.right.R @ self.left.R.T

    @property
    def T(self) -> np.ndarray:
        return self.right.R @ (self.left.C - self.right.C)


def stereo_geometry(config: SimConfig, width: int, height: int) -> StereoGeometry:
    """Both cameras of the sim rig: the same intrinsics (focal length from the
    horizontal field), the right one ``baseline`` to the right, slightly rotated."""
    f = (width / 2.0) / np.tan(np.radians(config.hfov_deg) / 2.0)
    K = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
    D = np.asarray(config.distortion, dtype=np.float64)
    rvec = np.radians(np.asarray(config.right_rotation_deg, dtype=np.float64))
    R_right, _ = cv2.Rodrigues(rvec)
    left = PinholeCamera(K, D, width, height)
    right = PinholeCamera(
        K.copy(), D.copy(), width, height, R_right, np.array([config.baseline_m, 0, 0])
    )
    return StereoGeometry(left, right)
