"""Zenoh sessions for rig agents and remote rigs, and the keys they share.

Every key of rig ``<rig>`` is under ``rigsync/<rig>/`` (:func:`rig_key`):

=====================================  ==========================================
``rigsync/<rig>/<topic>``              the ROS 2 topics of the shared mapping
                                       (:mod:`rigsync.rig.ros2`), CDR, the type
                                       as the encoding's schema
``rigsync/<rig>/rigsync/result``       each processed pair for a service
                                       (:mod:`rigsync.rig.wire`)
``rigsync/<rig>/rigsync/health``       health JSON, once a second and at every
                                       state change
``rigsync/<rig>/rigsync/settings``     the settings in force (JSON), at each change
``rigsync/<rig>/rigsync/agent``        the agent's liveliness token
=====================================  ==========================================

and the agent's queryables under ``rigsync/<rig>/rigsync/``: ``state``,
``settings``, ``calibration`` (as YAML; a payload replaces it), ``set`` (a
change, as a ROS 2 ``/<ns>/set`` request) and ``http`` (the service's proxy).

Sessions run in peer mode with multicast scouting off: an agent listens where
it is told (``tcp/127.0.0.1:7447`` by default), a service connects to the
endpoints its config names and Zenoh retries them while they are away. A
Zenoh config file (JSON5) is taken as it is, for TLS, user/password
authentication, routers and the rest of what Zenoh offers.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

PREFIX = "rigsync"
DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def rig_key(rig: str, name: str) -> str:
    """The key of ``name`` (a ROS topic under the rig, or ``rigsync/...``)."""
    return f"{PREFIX}/{rig}/{name.lstrip('/')}"


def session_config(
    *,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    config_file: Path | None = None,
) -> Any:
    """A Zenoh config: ``config_file`` as it is (JSON5) when given, else a
    peer with multicast scouting off; ``listen`` and ``connect`` replace the
    file's endpoints when given."""
    import zenoh

    config = zenoh.Config.from_file(str(config_file)) if config_file is not None else zenoh.Config()
    if config_file is None:
        config.insert_json5("mode", '"peer"')
        config.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
        # keep trying an agent that is not up yet, or went away: never give up at start
        config.insert_json5("connect/exit_on_failure", "false")
        config.insert_json5("connect/timeout_ms", "-1")
    return config


def open_session(
    *,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    config_file: Path | None = None,
) -> Any:
    """An open Zenoh session (see :func:`session_config`)."""
    import zenoh

    return zenoh.open(session_config(listen=listen, connect=connect, config_file=config_file))
