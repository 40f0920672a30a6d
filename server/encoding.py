"""Results encoded once, off the rig's threads and off the event loop.

Why. Every request for ``/depth/latest`` used to encode its own PNG in the
request's thread: 20 clients polling it (about 120 requests/s) took the sim rig
from 20 to 7 pairs/s, since each encode (and the full-frame copies before it:
millimetres, side-by-side views, an ``.npy`` buffer) competed with matching for
the cores. And each of the server's forty request threads kept a glibc malloc
arena of its own, holding the freed full-frame buffers: bursts of 200
concurrent requests grew the process by hundreds of megabytes it never gave
back.

So an encoding is keyed by (rig, result, what, parameters) and made once, in a
small pool of its own: concurrent requests for the same key share one future
(the first starts the encoder, the others wait for it), later requests for
the same result get the stored bytes, and only the newest result of each rig
is kept (an older one's encodings are dropped when a newer result is first
encoded). A result is named by its sequence number and the monotonic time it
was published, so a restarted rig whose sequence begins again never gets the
bytes of the previous run.

The pool has :data:`ENCODE_WORKERS` threads, so encoding takes at most that
many cores from the rig however many clients ask, and at most that many
threads hold malloc arenas for it. :func:`tune_malloc` makes glibc map big
blocks on their own (so they go back when freed) and caps its arenas, and
the pool hands freed heap pages back to the system (``malloc_trim``) when a
burst of encodes ends.
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import io
import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Hashable
from concurrent.futures import Future, ThreadPoolExecutor

import cv2
import numpy as np
from rigsync.depth.depth import disparity_colour, to_millimetres
from rigsync.depth.pipeline import Result
from rigsync.rig.managed import RigResult

log = logging.getLogger(__name__)

ENCODE_WORKERS = 2
PER_RIG = 32  # encodings kept of one rig's newest result (views x formats x qualities)
ARENA_MAX = 4  # glibc malloc arenas for the whole process (glibc's default: 8 per core)
TRIM_AFTER_BYTES = 32 << 20  # encoded since the last trim before an idle pool trims
TRIM_EVERY_S = 1.0

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD, M_ARENA_MAX = -1, -3, -8  # mallopt parameters (malloc.h)
MMAP_THRESHOLD = 256 << 10  # blocks from this size are mapped on their own, unmapped when freed
TRIM_THRESHOLD = 16 << 20  # free top of a heap beyond this goes back to the system

Encoder = Callable[[], bytes]


def _libc() -> ctypes.CDLL | None:
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError:
        return None


_LIBC = _libc()


def tune_malloc() -> bool:
    """Make glibc give full-frame buffers back when they are freed.

    A served image passes through buffers of hundreds of kilobytes (the
    encoded body, the socket's unsent remainder). glibc maps such a block on
    its own, but after freeing one it raises its mapping threshold to that
    size, so from then on they come from the heaps, whose freed pages stay
    with the process: each burst of clients left it bigger. A fixed
    threshold keeps big blocks mapped (one mmap/munmap each: negligible at
    a pair rate), and the arena cap bounds the heaps of threads started
    later. Returns whether glibc took the settings (False off glibc)."""
    if _LIBC is None or not hasattr(_LIBC, "mallopt"):
        return False
    ok = all(
        _LIBC.mallopt(param, value)
        for param, value in (
            (M_MMAP_THRESHOLD, MMAP_THRESHOLD),
            (M_TRIM_THRESHOLD, TRIM_THRESHOLD),
            (M_ARENA_MAX, ARENA_MAX),
        )
    )
    if not ok:
        log.warning("mallopt refused the service's malloc settings; memory may not shrink")
    return ok


def malloc_trim() -> bool:
    """Give free heap pages of every arena back to the system (glibc only)."""
    if _LIBC is None or not hasattr(_LIBC, "malloc_trim"):
        return False
    return bool(_LIBC.malloc_trim(0))


class EncodeCache:
    """The encoded bytes of each rig's newest result, made once per key.

    ``future()`` is for threads, ``get()`` for the event loop; both start the
    encoder in the pool at most once per key while the key is kept."""

    def __init__(self, workers: int = ENCODE_WORKERS, per_rig: int = PER_RIG) -> None:
        self.per_rig = per_rig
        self._workers = workers
        self._pool: ThreadPoolExecutor | None = self._new_pool()
        self._lock = threading.Lock()
        self._idle_timer: threading.Timer | None = None
        self._entries: dict[str, OrderedDict[Hashable, Future[bytes]]] = {}
        self._newest: dict[str, tuple[float, int]] = {}  # rig -> (published, seq) kept
        self._running = 0
        self._since_trim = 0
        self._trimmed_at = 0.0
        self.encodes = 0  # encoder calls: what the cache exists to keep down
        self.shared = 0  # requests answered by an encoding started for another

    def future(
        self, rig: str, latest: RigResult, what: str, params: Hashable, encode: Encoder
    ) -> Future[bytes]:
        """The encoding of ``what`` with ``params`` for ``latest``: the one
        already made or being made, else a new one started in the pool."""
        key = (latest.seq, latest.published, what, params)
        with self._lock:
            entries = self._entries.setdefault(rig, OrderedDict())
            found = entries.get(key)
            if found is not None:
                self.shared += 1
                entries.move_to_end(key)
                return found
            if self._pool is None:  # closed with its app, and the app is serving again
                self._pool = self._new_pool()
            fut = self._pool.submit(self._run, encode)
            kept = self._newest.get(rig)
            result = (latest.published, latest.seq)
            if kept is None or result > kept:  # a newer result: the older one's go
                entries.clear()  # (their waiters hold their own futures)
                self._newest[rig] = result
                kept = result
            if result == kept:
                entries[key] = fut
                while len(entries) > self.per_rig:
                    entries.popitem(last=False)
            # else: an older result than the one kept, encoded for this request alone
        fut.add_done_callback(lambda f: self._forget_failed(rig, key, f))
        return fut

    async def get(
        self, rig: str, latest: RigResult, what: str, params: Hashable, encode: Encoder
    ) -> bytes:
        """``future()`` awaited; a client that goes away cancels only its own
        wait, never the encoding others wait for."""
        fut = self.future(rig, latest, what, params, encode)
        return await asyncio.shield(asyncio.wrap_future(fut))

    async def view(
        self,
        rig: str,
        latest: RigResult,
        view: str,
        fmt: str,
        quality: int = 90,
        rectified: bool = False,
        min_disparity: int = 0,
    ) -> bytes:
        """One view of ``latest`` as PNG or JPEG: ``left``, ``right``, ``pair``,
        ``rectified`` (``rectified`` also turns a camera view into its rectified
        one) or ``disparity`` (colour-mapped from ``min_disparity``). The one key
        of every image, so ``GET /images/{view}/latest?format=jpeg`` and any
        number of MJPEG viewers of that view share one encoding."""
        q = quality if fmt == "jpeg" else 0  # PNG ignores the quality: one key for all
        result = latest.result
        if view == "disparity":
            return await self.get(
                rig,
                latest,
                "disparity",
                (fmt, q, min_disparity),
                lambda: disparity_image(result, min_disparity, fmt, quality),
            )
        rect = rectified or view == "rectified"
        return await self.get(
            rig,
            latest,
            "image",
            (view, rect, fmt, q),
            lambda: image_bytes(view_image(latest, view, rect), fmt, quality),
        )

    def forget(self, rig: str) -> None:
        """Drop a rig's encodings (the rig was removed)."""
        with self._lock:
            self._entries.pop(rig, None)
            self._newest.pop(rig, None)

    def kept_bytes(self) -> int:
        """Bytes held by finished encodings."""
        with self._lock:
            futures = [f for e in self._entries.values() for f in e.values()]
        return sum(
            len(f.result()) for f in futures if f.done() and not f.cancelled() and not f.exception()
        )

    def _new_pool(self) -> ThreadPoolExecutor:
        return ThreadPoolExecutor(max_workers=self._workers, thread_name_prefix="rigsync-encode")

    def close(self) -> None:
        """Stop the encoder threads (the app is shutting down); a later request
        starts a new pool, as an app served again needs."""
        with self._lock:
            pool, self._pool = self._pool, None
            timer, self._idle_timer = self._idle_timer, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
        if timer is not None:
            timer.cancel()

    def _trim_when_idle(self) -> None:
        """Runs :data:`TRIM_EVERY_S` after the encoders fell idle with freed
        encodings not yet given back: the end of a burst that was too small,
        or came too soon after the last trim, to trim at once."""
        with self._lock:
            self._idle_timer = None
            if self._running or self._since_trim == 0:
                return
            self._since_trim = 0
            self._trimmed_at = time.monotonic()
        malloc_trim()

    def _run(self, encode: Encoder) -> bytes:
        with self._lock:
            self.encodes += 1
            self._running += 1
        data = b""
        try:
            data = encode()
            return data
        finally:
            with self._lock:
                self._running -= 1
                self._since_trim += len(data)
                trim = (
                    self._running == 0
                    and self._since_trim >= TRIM_AFTER_BYTES
                    and time.monotonic() - self._trimmed_at >= TRIM_EVERY_S
                )
                if trim:
                    self._since_trim = 0
                    self._trimmed_at = time.monotonic()
                elif self._running == 0 and self._since_trim and self._idle_timer is None:
                    self._idle_timer = threading.Timer(TRIM_EVERY_S, self._trim_when_idle)
                    self._idle_timer.daemon = True
                    self._idle_timer.start()
            if trim:  # a burst has ended: its freed buffers go back to the system
                malloc_trim()

    def _forget_failed(self, rig: str, key: Hashable, fut: Future[bytes]) -> None:
        if fut.cancelled() or fut.exception() is not None:
            with self._lock:
                entries = self._entries.get(rig)
                if entries is not None and entries.get(key) is fut:
                    del entries[key]


# -- encoders: pure functions of a result, run in the pool ---------------------------------


class EncodeError(RuntimeError):
    """OpenCV could not encode an image."""


def image_bytes(image: np.ndarray, fmt: str, quality: int = 90) -> bytes:
    """PNG (8 or 16 bit, lossless) or JPEG at ``quality`` (1-100)."""
    if fmt == "png":
        ok, buf = cv2.imencode(".png", image)
    elif fmt == "jpeg":
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    else:
        raise ValueError(f"format must be png or jpeg, got {fmt!r}")
    if not ok:
        raise EncodeError(f"{fmt} encoding of a {image.shape} {image.dtype} image failed")
    return buf.tobytes()


def npy_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getbuffer().tobytes()


def depth_png16(result: Result) -> bytes:
    """16-bit PNG in millimetres, 0 = no data."""
    return image_bytes(to_millimetres(result.depth), "png")


def depth_npy(result: Result) -> bytes:
    """float32 metres, NaN/inf where there is no depth."""
    return npy_bytes(np.ascontiguousarray(result.depth, dtype=np.float32))


def disparity_image(result: Result, min_disparity: int, fmt: str, quality: int) -> bytes:
    """JET colour map over the searched range, black where nothing matched."""
    colour = disparity_colour(
        result.disparity, min_disparity, min_disparity + result.num_disparities
    )
    return image_bytes(colour, fmt, quality)


VIEWS = ("left", "right", "pair", "rectified")


def view_image(latest: RigResult, view: str, rectified: bool = False) -> np.ndarray:
    """One view of the pair; ``pair`` both side by side; ``rectified`` both
    rectified side by side (``rectified=True`` rectifies the others too)."""
    if view == "rectified" or rectified:
        left, right = latest.result.rectified()
    else:
        left, right = latest.left_raw, latest.right_raw
    if view == "left":
        return left
    if view == "right":
        return right
    if view in ("pair", "rectified"):
        return np.hstack([left, right])
    raise ValueError(f"view must be one of {', '.join(VIEWS)}, got {view!r}")


def cloud_points(result: Result) -> np.ndarray:
    """The valid points (N, 3) float32 of the result's organized cloud, in
    raster order, rectified left optical frame (x right, y down, z forward)."""
    cloud = result.organized_cloud()
    return np.ascontiguousarray(cloud[np.isfinite(cloud[..., 2])], dtype=np.float32)


def ply_bytes(points: np.ndarray, comment: str = "") -> bytes:
    """Binary little-endian PLY of float32 x, y, z vertices."""
    pts = np.ascontiguousarray(points, dtype="<f4").reshape(-1, 3)
    lines = ["ply", "format binary_little_endian 1.0"]
    if comment:
        lines.append(f"comment {comment}")
    lines += [
        f"element vertex {len(pts)}",
        "property float x",
        "property float y",
        "property float z",
        "end_header",
    ]
    return ("\n".join(lines) + "\n").encode("ascii") + pts.tobytes()
