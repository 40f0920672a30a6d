"""A depth pipeline from a calibration file and, optionally, one rig of a rig
config: what ``rigsync depth`` runs. The config goes through the same loader
as ``rigsync serve``, so every kind the service runs (a plugin family's
included) gives its matcher, ROI, scan and obstacle parameters here too."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rigsync.depth.obstacles import ObstacleParams
from rigsync.depth.pipeline import Pipeline

from .config import ConfigError, ConfigFile, _RigBase, load_config


def choose_rig(config: ConfigFile, path: Path | str, rig: str | None) -> _RigBase:
    """Rig ``rig`` of ``config`` (read from ``path``), or its only rig."""
    names = [r.name for r in config.rigs]
    if rig is None:
        if len(names) != 1:
            raise ValueError(f"{path}: several rigs ({', '.join(names)}); name one")
        return config.rigs[0]
    for found in config.rigs:
        if found.name == rig:
            return found
    raise ValueError(f"{path}: no rig named {rig!r} (rigs: {', '.join(names)})")


def obstacle_params(config: _RigBase) -> ObstacleParams:
    """The rig's ``obstacles:`` block without the rig's own keys (``enabled``, ``udp``)."""
    values = config.obstacles.model_dump(exclude={"enabled", "udp"})
    return ObstacleParams(**values)


def pipeline_for(
    calib_path: Path | str, config: _RigBase, obstacles: bool | None = None, **kwargs: Any
) -> Pipeline:
    """A pipeline of ``config``'s matcher, ROI and scan on the calibration file.
    ``obstacles``: None finds obstacles where the rig's ``obstacles.enabled``
    says so, True always, False never."""
    if obstacles is None:
        obstacles = config.obstacles.enabled
    return Pipeline.from_files(
        calib_path,
        config.matcher,
        config.roi,
        config.scan,
        obstacles=obstacle_params(config) if obstacles else None,
        **kwargs,
    )


def pipeline_from_files(
    calib_path: Path | str,
    config_path: Path | str | None = None,
    rig: str | None = None,
    *,
    obstacles: bool | None = None,
    **kwargs: Any,
) -> Pipeline:
    """:func:`pipeline_for` one rig of the config file at ``config_path``
    (with none: the UAV rig's parameters). A config with problems raises
    ``ValueError`` with each as ``FILE:LINE: field: message``."""
    if config_path is None:
        return Pipeline.from_files(calib_path, obstacles=bool(obstacles), **kwargs)
    try:
        config = load_config(config_path)
    except ConfigError as exc:
        raise ValueError("; ".join(i.format(exc.filename) for i in exc.issues)) from None
    return pipeline_for(calib_path, choose_rig(config, config_path, rig), obstacles, **kwargs)
