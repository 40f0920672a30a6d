"""The ``rigsync`` command."""

from __future__ import annotations

import logging
import signal
import socket
from pathlib import Path
from typing import Annotated

import typer
from rigsync.drivers.version import version as _version
from rigsync.rig.config import (
    ConfigError,
    ConfigFile,
    RigConfig,
    calibration_issues,
    load_config,
)

from . import calibrate as calibrate_cli
from . import depth as depth_cli
from . import odometry as odometry_cli
from . import record as record_cli
from . import sweep as sweep_cli
from . import trigger as trigger_cli
from . import udev as udev_cli
from .console import fail, fail_lines, line, print_json, warn
from .paths import input_file

app = typer.Typer(
    name="rigsync",
    help="Stereo camera rigs in the loop: trigger, pair, rectify, depth and laser scans over HTTP.",
    no_args_is_help=True,
    add_completion=False,
    # plain click output: errors stay on one line whatever the terminal width
    rich_markup_mode=None,
    pretty_exceptions_enable=False,
)

ConfigArg = Annotated[
    Path,
    typer.Argument(
        help="Rig config file (YAML with a list of rigs).", show_default=False, callback=input_file
    ),
]


def _load_or_exit(path: Path) -> ConfigFile:
    try:
        return load_config(path)
    except ConfigError as exc:
        raise fail_lines([issue.format(exc.filename) for issue in exc.issues]) from None


def _describe(rig: RigConfig) -> str:
    if rig.kind == "remote":  # its devices and settings are its agent's
        remote = getattr(rig, "remote_name", rig.name)
        agent = ", ".join(getattr(rig, "connect", []))
        return f"{rig.name}: remote, rig {remote} of the agent at {agent}"
    cams, m, trig = rig.cameras, rig.matcher, rig.trigger
    calib = rig.calibration or {"sim": "exact (sim)", "replay": "the recording's"}.get(
        rig.kind, "none"
    )
    fps = getattr(cams, "fps", None)  # a replay's rate is the recording's
    parts = [
        f"{rig.name}: {rig.kind}",
        f"{cams.width}x{cams.height}" + (f"@{fps:g}" if fps is not None else ""),
        f"trigger {trig.port} {trig.rate_hz:g} Hz" if trig else "no trigger",
        f"{m.algorithm} disparities {m.min_disparity}..{m.max_disparity} block {m.block_size}",
        f"roi {list(rig.roi) if rig.roi else 'full'}",
        f"calibration {calib}",
    ]
    return ", ".join(parts)


LOG_LEVELS = ("debug", "info", "warning", "error", "critical")


def _log_level(value: str) -> str:
    """``--log-level``, any case, one of :data:`LOG_LEVELS`."""
    if value.lower() not in LOG_LEVELS:
        raise typer.BadParameter(f"expected one of {', '.join(LOG_LEVELS)}, got {value!r}")
    return value.lower()


def check_listen(host: str, port: int, option: str = "--port") -> socket.socket:
    """Refuse an address the service could not listen on, before any rig starts:
    a host that does not resolve, an address not on this machine, a port in use.
    The socket is bound as uvicorn binds one (SO_REUSEADDR) and returned, so the
    service keeps the port from here on: no other program, and none of the
    service's own outgoing connections (a remote rig's), can take it meanwhile."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (socket.gaierror, UnicodeError) as exc:
        reason = exc.strerror if isinstance(exc, socket.gaierror) else str(exc)
        raise fail(f"--host {host}: cannot resolve: {reason}") from None
    family, kind, proto, _, address = infos[0]
    sock = socket.socket(family, kind, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(address)
    except OSError as exc:
        sock.close()
        raise fail(f"--host {host} {option} {port}: cannot listen: {exc.strerror or exc}") from None
    return sock


@app.command()
def serve(
    config: Annotated[
        Path | None,
        typer.Option(
            "--config", "-c", help="Rig config file; without it, one simulated rig named 'sim'."
        ),
    ] = None,
    host: Annotated[str, typer.Option(help="Address to listen on.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port.", min=1, max=65535)] = 8000,
    log_level: Annotated[
        str,
        typer.Option(
            help="Logging threshold.", metavar="[" + "|".join(LOG_LEVELS) + "]", callback=_log_level
        ),
    ] = "info",
    foxglove_port: Annotated[
        int | None,
        typer.Option(
            help="Also serve every rig to Foxglove's app on this WebSocket port "
            "(service.foxglove in the config: its host and images).",
            min=0,
            max=65535,
        ),
    ] = None,
) -> None:
    """Run the service: start every rig in the config and serve it over HTTP."""
    cfg = _load_or_exit(config) if config is not None else None
    listening = check_listen(host, port)  # before any rig starts; kept for uvicorn
    if foxglove_port is not None:
        from rigsync.rig.config import FoxgloveConfig, default_config

        cfg = cfg or default_config()
        given = cfg.service.foxglove or FoxgloveConfig()
        cfg.service.foxglove = given.model_copy(update={"port": foxglove_port})
    if cfg is not None and cfg.service.foxglove is not None and cfg.service.foxglove.port:
        check_listen(
            cfg.service.foxglove.host, cfg.service.foxglove.port, "--foxglove-port"
        ).close()
    import uvicorn
    from rigsync.server.app import create_app

    level = log_level.lower()
    logging.basicConfig(
        level=level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    try:
        application = create_app(cfg)
    except (ValueError, OSError) as exc:  # the token: RIGSYNC_TOKEN, or its file
        raise fail(str(exc)) from None
    if config is not None:  # where ?persist=true writes changes
        application.state.config_path = config
    base = f"http://{host}:{port}"
    names = list(application.state.manager.rigs)
    line(f"rigsync {application.version} serving {', '.join(names)} on {base}")
    line(f"  {base}/health")
    line(f"  {base}/rigs")
    for name in names:
        line(f"  {base}/rigs/{name}/scans/latest")
        line(f"  {base}/rigs/{name}/depth/latest")
        line(f"  {base}/rigs/{name}/health")
        line(f"  {base}/rigs/{name}/stream/left.mjpg")
        line(f"  ws://{host}:{port}/rigs/{name}/ws")
    line(f"  {base}/metrics")
    line(f"  {base}/docs")
    if application.state.foxglove is not None:
        line(f"  {application.state.foxglove.url}  (Foxglove: open a WebSocket connection)")
    token = application.state.token_info
    if token.generated:  # once: later starts read it from the file
        line(f"token (changing rigs needs 'Authorization: Bearer <token>'): {token.value}")
        line(f"  kept in {token.path} (mode 0600); RIGSYNC_TOKEN or service.token replace it")
    from rigsync.server.serving import Server
    from rigsync.server.streams import WS_PROTOCOL, hub_of

    server = Server(
        uvicorn.Config(
            application,
            host=host,
            port=port,
            log_level=level,
            # http and loop left to "auto": httptools and uvloop, both dependencies
            # (the server's CPU under 120 requests/s fell by 0.08-0.15 cores)
            ws=WS_PROTOCOL or "auto",
            # declined: a deflate context per client compressed every message once per
            # client (50 clients: 0.7 of the event loop's time, the rig's scans 330 ms late)
            ws_per_message_deflate=False,
            timeout_graceful_shutdown=5,  # a last resort: streams end on the signal
        ),
        on_exit=hub_of(application).shutdown.begin,
    )
    # SIGINT and SIGTERM both stop the service and exit 0: uvicorn gives a caught
    # signal to the handler that was there before it, after its shutdown
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: None)
    server.run(sockets=[listening])


@app.command()
def agent(
    config: Annotated[
        Path | None,
        typer.Option(
            "--config", "-c", help="Rig config file; without it, one simulated rig named 'sim'."
        ),
    ] = None,
    listen: Annotated[
        list[str] | None,
        typer.Option(
            help="Zenoh endpoint to listen on (repeatable; default tcp/127.0.0.1:7447, "
            "none with --zenoh-config)."
        ),
    ] = None,
    connect: Annotated[
        list[str] | None,
        typer.Option(help="Zenoh endpoint to connect to, e.g. a router (repeatable)."),
    ] = None,
    zenoh_config: Annotated[
        Path | None,
        typer.Option(
            help="A Zenoh config file (JSON5), taken as it is: TLS, authentication, routers.",
            callback=input_file,
        ),
    ] = None,
    log_level: Annotated[
        str,
        typer.Option(
            help="Logging threshold.", metavar="[" + "|".join(LOG_LEVELS) + "]", callback=_log_level
        ),
    ] = "info",
) -> None:
    """Run the config's rigs on this computer for a service elsewhere: results,
    health and changes over Zenoh (a service's `kind: remote` rigs), no HTTP."""
    cfg = _load_or_exit(config) if config is not None else None
    logging.basicConfig(
        level=log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    from rigsync.rig.config import default_config
    from rigsync.server.agent import Agent

    try:
        runner = Agent(
            cfg or default_config(),
            config,
            listen=listen or (),
            connect=connect or (),
            zenoh_config=zenoh_config,
        )
    except Exception as exc:  # a bad endpoint, a port in use, a bad Zenoh config file
        raise fail(f"cannot start the agent: {exc}") from None
    where = ", ".join(listen or ([] if zenoh_config else ["tcp/127.0.0.1:7447"]))
    line(f"rigsync agent serving {', '.join(runner.rigs)} on zenoh {where or '(its config)'}")
    for name in runner.rigs:
        line(f"  rigsync/{name}/scan/horizontal  rigsync/{name}/rigsync/health")
    runner.run()


@app.command("check-config")
def check_config(file: ConfigArg) -> None:
    """Validate a rig config: every problem as FILE:LINE: path: message (exit 2),
    or one line per rig when it is valid."""
    cfg = _load_or_exit(file)
    problems = calibration_issues(cfg, file)
    if problems:
        raise fail_lines([issue.format(str(file)) for issue in problems])
    for rig in cfg.rigs:
        line(_describe(rig))


@app.command()
def devices(
    as_json: Annotated[
        bool, typer.Option("--json", help="One JSON list (sources that could not look: stderr).")
    ] = False,
) -> None:
    """List the cameras, capture cards and trigger boards that are plugged in, without
    opening them (and the sources that could not look, with why)."""
    from rigsync.drivers.discovery import discover

    found = discover()
    if as_json:
        for text in found.not_searched():
            warn(text)
        print_json(found.as_list())
        return
    for text in found.table():
        line(text)


@app.command()
def version() -> None:
    """Print the rigsync version."""
    line(f"rigsync {_version()}")


calibrate_cli.register(app)
depth_cli.register(app)
trigger_cli.register(app)
udev_cli.register(app)
sweep_cli.register(app)
odometry_cli.register(app)
record_cli.register(app)

if __name__ == "__main__":
    app()
