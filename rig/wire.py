"""A processed pair as one message between a rig agent and the service.

The agent (``rigsync agent``) publishes each result of a rig as one payload
under ``rigsync/<rig>/rigsync/result``; the service's ``kind: remote`` rig
decodes it once into a :class:`~rigsync.rig.result.RigResult`, which every
HTTP route, stream and sink of the service then reads, as it reads a local
rig's. The ROS 2 topics beside it (CDR, :mod:`rigsync.rig.zenoh_sink`) are for
other readers.

Layout: ``RSR1``, a 4-byte little-endian header length, a JSON header, then
the arrays one after the other. The header names each array's dtype, shape,
codec and byte length, so a reader needs nothing else (no pickle: a payload
from the network is data, never code). Codecs, chosen per part for the link
(:data:`CODECS`):

- ``raw``: the array's bytes;
- ``png`` / ``jpeg``: a view as an image file (JPEG is lossy);
- ``zstd``: 16 bits, then zstd: depth in millimetres (0 = no data, the
  depth-image convention), disparity in 1/16 px (the steps of OpenCV's
  matchers; -32768 = no match);
- ``off``: the shape only, no data at any pixel (a radio link's "scans
  only": depth and disparity read as no data).
"""

from __future__ import annotations

import dataclasses
import json
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import zstandard

MAGIC = b"RSR1"
NO_MATCH = -32768  # a pixel without disparity, in 1/16 px

#: the codecs each part of a result may travel in; the first is the default
CODECS: dict[str, tuple[str, ...]] = {
    "images": ("raw", "png", "jpeg"),
    "depth": ("raw", "zstd", "off"),
    "disparity": ("raw", "zstd", "off"),
}

_VIEWS = ("left", "right")


@dataclass(frozen=True)
class PartCodecs:
    """How a result's parts travel: ``images`` (both raw views), ``depth``
    (metres) and ``disparity`` (pixels); ``jpeg_quality`` for ``jpeg``."""

    images: str = "raw"
    depth: str = "raw"
    disparity: str = "raw"
    jpeg_quality: int = 90

    def __post_init__(self) -> None:
        for part, allowed in CODECS.items():
            value = getattr(self, part)
            if value not in allowed:
                raise ValueError(f"{part}: expected one of {', '.join(allowed)}, got {value!r}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality: expected 1..100, got {self.jpeg_quality}")


def _num(value: float) -> float | None:
    return None if not math.isfinite(value) else float(value)


def _encode(array: np.ndarray, codec: str, quality: int, *, depth: bool = False) -> bytes:
    if codec == "off":  # the shape only: no data at any pixel
        return b""
    if codec == "raw":
        return np.ascontiguousarray(array).tobytes()
    if codec == "png":
        ok, data = cv2.imencode(".png", array)
    elif codec == "jpeg":
        ok, data = cv2.imencode(".jpg", array, [cv2.IMWRITE_JPEG_QUALITY, quality])
    elif codec == "zstd":
        if depth:  # millimetres, 0 = no data: 16 bits hold 65.5 m
            mm = np.nan_to_num(array * 1000.0, nan=0.0, posinf=0.0, neginf=0.0)
            array = np.clip(np.rint(mm), 0, 65535).astype(np.uint16)
        else:  # disparity in 1/16 px, the matcher's own steps; no match = NO_MATCH
            sixteenths = np.rint(np.nan_to_num(array * 16.0, nan=NO_MATCH))
            array = np.clip(sixteenths, NO_MATCH, 32767).astype(np.int16)
        return zstandard.ZstdCompressor(level=3).compress(np.ascontiguousarray(array).tobytes())
    else:
        raise ValueError(f"codec: unknown {codec!r}")
    if not ok:
        raise ValueError(f"cannot encode a {array.dtype} {array.shape} array as {codec}")
    return bytes(data.tobytes())


def _decode(data: memoryview, spec: Mapping[str, Any]) -> np.ndarray:
    codec = spec["codec"]
    shape = tuple(spec["shape"])
    dtype = np.dtype(spec["dtype"])
    if codec == "off":
        return np.full(shape, np.nan, dtype=dtype)
    if codec == "raw":
        return np.frombuffer(data, dtype=dtype).reshape(shape).copy()
    if codec in ("png", "jpeg"):
        flags = cv2.IMREAD_UNCHANGED if codec == "png" else cv2.IMREAD_ANYCOLOR
        image = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
        if image is None:
            raise ValueError(f"array {spec['name']}: not a {codec} image")
        return image.reshape(shape)
    if codec == "zstd":
        raw = zstandard.ZstdDecompressor().decompress(bytes(data))
        if spec.get("mm"):
            mm = np.frombuffer(raw, dtype=np.uint16).reshape(shape).astype(np.float32)
            mm[mm == 0] = np.nan
            return mm / 1000.0
        steps = np.frombuffer(raw, dtype=np.int16).reshape(shape)
        disparity = steps.astype(np.float32) / 16.0
        disparity[steps == NO_MATCH] = np.nan
        return disparity
    raise ValueError(f"array {spec['name']}: unknown codec {codec!r}")


def _scan(scan: Any) -> dict[str, Any]:
    """A :class:`~rigsync.depth.scans.LaserScan`'s fields but its arrays, which
    travel as arrays."""
    values = {
        f.name: getattr(scan, f.name)
        for f in dataclasses.fields(scan)
        if f.name not in ("ranges", "intensities")
    }
    return {k: v.item() if isinstance(v, np.generic) else v for k, v in values.items()}


def encode_result(result: Any, codecs: PartCodecs = PartCodecs()) -> bytes:
    """One payload of a :class:`~rigsync.rig.result.RigResult`."""
    inner = result.result
    arrays: list[tuple[dict[str, Any], bytes]] = []

    def add(name: str, array: np.ndarray, codec: str, **extra: Any) -> None:
        data = _encode(array, codec, codecs.jpeg_quality, depth=bool(extra.get("mm")))
        spec = {
            "name": name,
            "dtype": str(array.dtype),
            "shape": list(array.shape),
            "codec": codec,
            "length": len(data),
            **extra,
        }
        arrays.append((spec, data))

    add("disparity", inner.disparity_roi.astype(np.float32, copy=False), codecs.disparity)
    add(
        "depth",
        inner.depth_roi.astype(np.float32, copy=False),
        codecs.depth,
        mm=codecs.depth == "zstd",
    )
    for which in ("horizontal", "vertical"):
        scan = getattr(inner, which)
        add(f"{which}.ranges", np.asarray(scan.ranges, np.float32), "raw")
        add(f"{which}.intensities", np.asarray(scan.intensities, np.float32), "raw")
    if inner.raw is not None:
        for side, view in zip(_VIEWS, inner.raw, strict=True):
            add(f"view.{side}", view, codecs.images)
    report = result.obstacle_report
    header = {
        "seq": int(result.seq),
        "stamp_ns": int(result.stamp_ns),
        "rig": result.rig,
        "roi": [int(v) for v in inner.roi],
        "image_size": [int(v) for v in inner.image_size],
        "num_disparities": int(inner.num_disparities),
        "timings_ms": {k: float(v) for k, v in inner.timings_ms.items()},
        "blind": inner.blind,
        "skew_ns": int(getattr(result.pair, "skew_ns", 0) or 0),
        "contrast": list(inner.contrast) if inner.contrast is not None else None,
        "scans": {w: _scan(getattr(inner, w)) for w in ("horizontal", "vertical")},
        "obstacles": (
            {
                "seq": int(report.seq),
                "stamp_ns": int(report.stamp_ns),
                "obstacles": [o.to_dict() for o in report.obstacles],
                "avoidance": report.avoidance,
                "persisted": bool(report.persisted),
                "age_s": float(report.age_s()),
            }
            if report is not None
            else None
        ),
        "arrays": [spec for spec, _ in arrays],
    }
    head = json.dumps(header, separators=(",", ":"), default=_num).encode()
    return b"".join([MAGIC, struct.pack("<I", len(head)), head, *(data for _, data in arrays)])


@dataclass(frozen=True)
class Decoded:
    """A payload's header and its arrays by name."""

    header: dict[str, Any]
    arrays: dict[str, np.ndarray]


def decode_payload(payload: bytes | memoryview) -> Decoded:
    """The header and arrays of one payload; ``ValueError`` for one that is
    not (a truncated or foreign message is refused, never guessed at)."""
    view = memoryview(payload)
    if len(view) < 8 or bytes(view[:4]) != MAGIC:
        raise ValueError("not a rigsync result payload (no RSR1 magic)")
    (length,) = struct.unpack("<I", view[4:8])
    if 8 + length > len(view):
        raise ValueError(f"header of {length} bytes runs past the payload's {len(view)}")
    header = json.loads(bytes(view[8 : 8 + length]))
    offset = 8 + length
    arrays: dict[str, np.ndarray] = {}
    for spec in header["arrays"]:
        end = offset + int(spec["length"])
        if end > len(view):
            raise ValueError(f"array {spec['name']} runs past the payload")
        arrays[spec["name"]] = _decode(view[offset:end], spec)
        offset = end
    return Decoded(header, arrays)
