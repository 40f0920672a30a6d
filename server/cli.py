"""The ``rigsync`` command."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated

import typer

from . import calibrate_cli, depth_cli
from .config import ConfigError, ConfigFile, RigConfig, load_config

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
    Path, typer.Argument(help="Rig config file (YAML with a list of rigs).", show_default=False)
]


def _load_or_exit(path: Path) -> ConfigFile:
    try:
        return load_config(path)
    except ConfigError as exc:
        for issue in exc.issues:
            typer.echo(issue.format(exc.filename), err=True)
        raise typer.Exit(2) from None


def _describe(rig: RigConfig) -> str:
    cams, m, trig = rig.cameras, rig.matcher, rig.trigger
    calib = rig.calibration or ("exact (sim)" if rig.kind == "sim" else "none")
    parts = [
        f"{rig.name}: {rig.kind}",
        f"{cams.width}x{cams.height}@{cams.fps:g}",
        f"trigger {trig.port} {trig.rate_hz:g} Hz" if trig else "no trigger",
        f"{m.algorithm} disparities {m.min_disparity}..{m.max_disparity} block {m.block_size}",
        f"roi {list(rig.roi) if rig.roi else 'full'}",
        f"calibration {calib}",
    ]
    return ", ".join(parts)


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
    log_level: Annotated[str, typer.Option(help="debug, info, warning or error.")] = "info",
) -> None:
    """Run the service: start every rig in the config and serve it over HTTP."""
    import uvicorn

    from .app import create_app

    logging.basicConfig(
        level=log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    cfg = _load_or_exit(config) if config is not None else None
    application = create_app(cfg)
    base = f"http://{host}:{port}"
    names = list(application.state.manager.rigs)
    typer.echo(f"rigsync {application.version} serving {', '.join(names)} on {base}")
    typer.echo(f"  {base}/health")
    typer.echo(f"  {base}/rigs")
    for name in names:
        typer.echo(f"  {base}/rigs/{name}/scans/latest")
        typer.echo(f"  {base}/rigs/{name}/depth/latest")
    typer.echo(f"  {base}/docs")
    uvicorn.run(application, host=host, port=port, log_level=log_level.lower())


@app.command("check-config")
def check_config(file: ConfigArg) -> None:
    """Validate a rig config: every problem as FILE:LINE: path: message (exit 2),
    or one line per rig when it is valid."""
    cfg = _load_or_exit(file)
    for rig in cfg.rigs:
        typer.echo(_describe(rig))


@app.command()
def version() -> None:
    """Print the rigsync version."""
    from .app import version as _version

    typer.echo(f"rigsync {_version()}")


calibrate_cli.register(app)
depth_cli.register(app)

if __name__ == "__main__":
    app()
