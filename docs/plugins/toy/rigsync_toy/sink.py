"""``kind: jsonl``: one JSON line per result, written against the sink
contract alone (docs/plugins.md): it imports nothing of rigsync."""

from __future__ import annotations

import json
import math
import threading
from typing import Any


class JsonLinesSink:
    """``sinks: [{kind: jsonl, path: FILE}]``: seq, stamp and a summary of each
    result, appended to ``path``; a last line ``{"closed": true}`` on close."""

    def __init__(self, rig: str, options: dict[str, Any]) -> None:
        unknown = set(options) - {"path"}
        if "path" not in options or unknown:
            raise ValueError(f"a jsonl sink takes path: FILE, got {sorted(options)}")
        self.rig = rig
        self._file = open(options["path"], "a", encoding="utf-8")  # noqa: SIM115
        self._lock = threading.Lock()

    def _line(self, doc: dict[str, Any]) -> None:
        with self._lock:
            self._file.write(json.dumps(doc) + "\n")
            self._file.flush()

    def write(self, result: Any) -> None:
        depth = result.depth
        ranges = [r for r in result.horizontal.ranges.tolist() if math.isfinite(r)]
        self._line(
            {
                "rig": self.rig,
                "seq": result.seq,
                "stamp_ns": result.stamp_ns,
                "depth_shape": list(depth.shape),
                "depth_dtype": str(depth.dtype),
                "horizontal_rays": len(result.horizontal.ranges),
                "nearest_m": min(ranges) if ranges else None,
                "angle_min": result.horizontal.angle_min,
            }
        )

    def write_settings(self, settings: dict[str, Any]) -> None:
        self._line({"settings": settings})

    def close(self) -> None:
        self._line({"closed": True})
        with self._lock:
            self._file.close()
