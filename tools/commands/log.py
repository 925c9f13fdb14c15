"""``ehpv log OUTPUT``: record a python-can bus to a frame log (.blf .asc .log .csv .mf4 .trc)."""

from __future__ import annotations

import click

from tools.data.can_log import check_log_file, open_command_bus, record
from tools.data.outputs import atomic_path


@click.command("log")
@click.argument("output", type=click.Path(dir_okay=False))
@click.option("--interface", "-i", default="socketcan", show_default=True)
@click.option("--channel", "-c", default="vcan0", show_default=True)
@click.option("--bitrate", type=int, default=None, help="Bitrate for adapters that need it.")
@click.option("--port", type=int, default=None, help="UDP port (udp_multicast; as ehpv hil).")
@click.option("--duration", "-d", type=float, default=None, help="Seconds (default: Ctrl-C).")
@click.option("--max-frames", "-n", type=int, default=None)
@click.option("--name", default=None, help="Bus name to store as the channel (e.g. tractor).")
@click.option("--force", is_flag=True, help="Overwrite an existing OUTPUT.")
def log_cmd(output, interface, channel, bitrate, port, duration, max_frames, name, force) -> None:
    """Record a python-can bus to OUTPUT (.blf .asc .log .csv .mf4, by suffix).

    The frames go to a temporary file next to OUTPUT, renamed to OUTPUT when the recording
    ends (also on Ctrl-C): an existing OUTPUT is refused unless --force and never truncated."""
    check_log_file(output, force)
    bus = open_command_bus(interface, channel, bitrate, port)
    try:
        with atomic_path(output, force, "log file", keep_partial=True) as tmp:
            n = record(
                bus, tmp, duration=duration, max_frames=max_frames, channel=name, target=output
            )
    finally:
        bus.shutdown()
    click.echo(f"{n} frames -> {output}")
