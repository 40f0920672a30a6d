"""A camera wrapper that keeps every frame the runtime read from it, and the
trigger number the sim burnt into each (the outside truth of pairing)."""

from __future__ import annotations

from rigsync.drivers.base import Camera, Frame
from rigsync.drivers.sim import code


class Recording:
    def __init__(self, camera: Camera) -> None:
        self._camera = camera
        self.frames: list[Frame] = []

    def read(self, timeout: float) -> Frame:
        f = self._camera.read(timeout)
        self.frames.append(f)
        return f

    @property
    def seen(self) -> list[int]:
        return [code.decode(f.image) for f in self.frames]

    def __getattr__(self, name: str):  # everything else goes to the camera
        return getattr(self._camera, name)
