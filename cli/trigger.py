"""``rigsync trigger``: talk to the trigger board by hand.

For bringing up a rig: is the board there, what firmware is it, does it pulse,
and do its stamps arrive. Each command opens the port, does one thing and
closes it. Opening the port resets an Uno (DTR), which stops its pulses: so
``stamps`` starts a stopped trigger itself (and stops it again after), rather
than relying on an earlier ``rigsync trigger start``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict
from typing import Annotated, Any, TypeVar

import typer
from rigsync.drivers.arduino import TriggerController
from rigsync.drivers.base import DeviceError

from .console import fail, line, print_json

T = TypeVar("T")

trigger_app = typer.Typer(
    help="The Arduino trigger board: id, status, start, stop, stamps.",
    no_args_is_help=True,
    add_completion=False,
    rich_markup_mode=None,
)


class _Opts:
    port: str = "auto"
    ready_timeout: float = 2.5
    as_json: bool = False


def _opts(ctx: typer.Context) -> _Opts:
    return ctx.obj


@trigger_app.callback()
def trigger(
    ctx: typer.Context,
    port: Annotated[
        str,
        typer.Option(
            "--port", "-p", help="Serial device, pyserial URL, or 'auto' (found by USB id)."
        ),
    ] = "auto",
    ready_timeout: Annotated[
        float,
        typer.Option(help="Seconds to wait for the board's READY banner before asking ID?.", min=0),
    ] = 2.5,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of lines.")] = False,
) -> None:
    """The Arduino trigger board on --port."""
    opts = _Opts()
    opts.port, opts.ready_timeout, opts.as_json = port, ready_timeout, as_json
    ctx.obj = opts


def _open(opts: _Opts) -> TriggerController:
    ctl = TriggerController(opts.port, ready_timeout=opts.ready_timeout, reconnect=False)
    try:
        ctl.open()
    except DeviceError as exc:
        raise fail(str(exc)) from None  # names the port: "<port>: cannot open ..."
    return ctl


@trigger_app.command("id")
def identify(ctx: typer.Context) -> None:
    """Print what the board says it is (firmware version, protocol, MCU)."""
    opts = _opts(ctx)
    with _open(opts) as ctl:
        ident = _run(ctl.identify)
    if opts.as_json:
        print_json({"port": ctl.port, "id": ident})
    else:
        line(f"{ctl.port}: {ident}")


@trigger_app.command("status")
def status(ctx: typer.Context) -> None:
    """Print the board's state: running, rate, width, pulse count, uptime, polarity, stamps."""
    opts = _opts(ctx)
    with _open(opts) as ctl:
        st = _run(ctl.status)
    if opts.as_json:
        print_json({"port": ctl.port, **asdict(st)})
    else:
        line(
            f"{ctl.port}: {'running' if st.running else 'stopped'} {st.rate_hz:g} Hz "
            f"width {st.width_us:g} us polarity {st.polarity.lower()} count {st.count} "
            f"uptime {st.uptime_us / 1e6:.3f} s stamps {_stamps(st.stamps)} lost {st.lost}"
        )


RateOpt = Annotated[float | None, typer.Option("--rate", help="Pulse rate in Hz (0.5 to 200).")]
WidthOpt = Annotated[float | None, typer.Option("--width", help="Pulse width in microseconds.")]


def _configure(ctl: TriggerController, rate: float | None, width: float | None) -> dict:
    done: dict[str, float] = {}
    if rate is not None:
        done["rate_hz"] = _run(ctl.set_rate, rate)
    if width is not None:
        done["width_us"] = _run(ctl.set_width, width)
    return done


@trigger_app.command("start")
def start(ctx: typer.Context, rate: RateOpt = None, width: WidthOpt = None) -> None:
    """Start pulsing (at --rate and --width when given)."""
    opts = _opts(ctx)
    with _open(opts) as ctl:
        done = _configure(ctl, rate, width)
        _run(ctl.start)
        st = _run(ctl.status)
    if opts.as_json:
        print_json({"port": ctl.port, "started": True, **done, "rate_hz": st.rate_hz})
    else:
        line(f"{ctl.port}: started at {st.rate_hz:g} Hz, width {st.width_us:g} us")


@trigger_app.command("stop")
def stop(ctx: typer.Context) -> None:
    """Stop pulsing (a pulse in progress is finished)."""
    opts = _opts(ctx)
    with _open(opts) as ctl:
        _run(ctl.stop)
    if opts.as_json:
        print_json({"port": ctl.port, "stopped": True})
    else:
        line(f"{ctl.port}: stopped")


@trigger_app.command("stamps")
def stamps(
    ctx: typer.Context,
    count: Annotated[int, typer.Option("--count", "-n", help="Stamps to print.", min=1)] = 10,
    timeout: Annotated[
        float, typer.Option(help="Seconds to wait for each stamp before giving up.", min=0.01)
    ] = 3.0,
    rate: RateOpt = None,
    width: WidthOpt = None,
) -> None:
    """Print --count pulse stamps (seq, board time t_us, host arrival and the clock
    model's host time in ns), then exit. A stopped trigger is started for it and
    stopped again after."""
    opts = _opts(ctx)
    with _open(opts) as ctl:
        _configure(ctl, rate, width)
        _run(ctl.set_stamps, 1)
        started = not _run(ctl.status).running
        if started:
            _run(ctl.start)
        try:
            for _ in range(count):
                s = _run(ctl.read_stamp, timeout)
                host = ctl.clock.to_host_ns(s.device_us)
                if opts.as_json:
                    print_json(
                        {"seq": s.seq, "t_us": s.device_us, "arrival_ns": s.host_ts_ns}
                        | {"host_ns": host}
                    )
                else:
                    line(f"{s.seq} {s.device_us} {s.host_ts_ns} {host}")
        finally:
            if started and ctl.connected:
                _run(ctl.stop)


def _stamps(n: int) -> str:
    return "off" if n == 0 else "on" if n == 1 else f"every {n}"


def _run(fn: Callable[..., T], *args: Any) -> T:
    """Call a controller method; a device error becomes one plain line and exit 2."""
    try:
        return fn(*args)
    except DeviceError as exc:
        raise fail(str(exc)) from None


def register(app: typer.Typer) -> None:
    app.add_typer(trigger_app, name="trigger")
