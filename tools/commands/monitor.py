"""``ehpv monitor``: a live bus (or a log) decoded through the DBCs, refreshed on the terminal."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from dbc.errors import ConfigError
from tools.data import outputs
from tools.hil.monitor import monitor_buses, monitor_log


@click.command("monitor")
@click.option(
    "--interface", default=None, help="python-can interface (default: vcan, else ehpv_shm)"
)
@click.option("--tractor-channel", default=None, help="channel of the tractor bus")
@click.option("--io-channel", default=None, help="channel of the steering I/O bus")
@click.option(
    "--bus",
    "which",
    type=click.Choice(["both", "tractor", "steering_io"]),
    default="both",
    show_default=True,
)
@click.option(
    "--config",
    "bus_config",
    type=click.Path(dir_okay=False),
    default=None,
    help="TOML interface settings (as ehpv hil)",
)
@click.option("--tractor-port", type=int, default=None, help="UDP port of the tractor bus")
@click.option("--io-port", type=int, default=None, help="UDP port of the steering I/O bus")
@click.option("--duration", type=float, default=None, help="s to listen (default: until Ctrl-C)")
@click.option("--interval", type=float, default=1.0, show_default=True, help="s per refresh")
@click.option("--json", "as_json", is_flag=True, help="print one JSON summary at the end")
@click.option("--log", "log_path", default=None, help="decode this log file instead of a bus")
@click.option("--format", "log_format", default=None, help="log format [by suffix/content]")
@click.option("--map", "channel_map", default=None, help="log channels to buses: can0=tractor")
def monitor_cmd(
    interface, tractor_channel, io_channel, which, bus_config, tractor_port, io_port, duration,
    interval, as_json, log_path, log_format, channel_map,
) -> None:  # fmt: skip
    """Decode a bus live (or a log, --log) through the DBCs: last value, rate and rejections
    per message, multi-frame groups reassembled.

    Listens only, never transmits.
    """
    # lazy: python-can: loaded when the monitor starts, not for --help
    from tools.data.log_formats import check_map_targets, parse_map
    from tools.hil.buses import bus_specs

    names = ["tractor", "steering_io"] if which == "both" else [which]
    if log_path is not None:
        mapping = parse_map(channel_map)
        check_map_targets(mapping, ("tractor", "steering_io"))
        mon, end = monitor_log(log_path, log_format, mapping, names)
        if as_json:
            click.echo(outputs.dumps(mon.summary(end), indent=1, default=str))
        else:
            click.echo(mon.table())
        return

    if duration is not None and duration <= 0:
        raise ConfigError(f"--duration {duration}: expected > 0 s")
    if interval <= 0:
        raise ConfigError(f"--interval {interval}: expected > 0 s")
    specs = bus_specs(
        interface,
        {"tractor": tractor_channel, "steering_io": io_channel},
        {},
        Path(bus_config) if bus_config else None,
        {"tractor": tractor_port, "steering_io": io_port},
    )
    buses = {}
    try:
        for n in names:
            buses[n] = specs[n].open()
        mon = monitor_buses(buses, duration, interval=interval, out=None if as_json else sys.stdout)
    finally:
        for b in buses.values():
            b.shutdown()
    if as_json:
        click.echo(outputs.dumps(mon.summary(), indent=1, default=str))
    else:
        click.echo(mon.table())
