"""The ZED's video modes, in one table for the camera config and the calibration
reader: a mode's name in a rig config, its section suffix in a ZED factory
calibration file, its per-eye size and its frame rates (zed-open-capture's
``videocapture_def.hpp``)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ZedMode:
    name: str  # as a rig config writes it
    section: str  # suffix of the factory file's [LEFT_CAM_<section>] sections
    width: int  # one eye; the side-by-side frame is twice as wide
    height: int
    fps: tuple[int, ...]


ZED_MODES: dict[str, ZedMode] = {
    m.name: m
    for m in (
        ZedMode("2k", "2K", 2208, 1242, (15,)),
        ZedMode("1080p", "FHD", 1920, 1080, (15, 30)),
        ZedMode("720p", "HD", 1280, 720, (15, 30, 60)),
        ZedMode("vga", "VGA", 672, 376, (15, 30, 60, 100)),
    )
}
