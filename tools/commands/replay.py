"""``ehpv replay LOG``: a frame log played onto a bus, decoded, or fed into a node."""

from __future__ import annotations

import dataclasses
from collections import Counter

import click

from dbc.errors import ConfigError
from tools.data import log_formats, outputs
from tools.data.can_log import (
    REORDER_WINDOW_S,
    TimeOrder,
    check_log_file,
    decode_summary,
    in_time_order,
    make_node,
    open_command_bus,
    read_log,
    replay_into,
    replay_to_bus,
    write_log,
)


@click.command("replay")
@click.argument("log", type=click.Path(dir_okay=False))
@click.option("--interface", "-i", default=None, help="python-can interface to replay onto.")
@click.option("--channel", "-c", default="vcan0", show_default=True)
@click.option("--bitrate", type=int, default=None)
@click.option("--port", type=int, default=None, help="UDP port (udp_multicast; as ehpv hil).")
@click.option("--fast", is_flag=True, help="As fast as possible instead of original timing.")
@click.option("--speed", type=float, default=1.0, show_default=True, help="Time scale.")
@click.option("--decode", "dbc_name", default=None, help="Decode into a codec (tractor, ...).")
@click.option(
    "--node",
    "node_spec",
    default=None,
    help="Replay into a node: firmware or MODULE:CALLABLE returning one (stepped at its period).",
)
@click.option(
    "--format",
    "log_format",
    type=click.Choice(log_formats.FORMATS),
    default=None,
    help="Log format [by suffix, else by content].",
)
@click.option(
    "--map",
    "channel_map",
    default=None,
    help="Log channels to bus names, e.g. can0=tractor,can1=steering_io.",
)
@click.option("--out", "out_log", default=None, help="With --node: log the node's frames here.")
@click.option("--force", is_flag=True, help="Overwrite an existing --out file.")
@click.option(
    "--allow-transmit",
    is_flag=True,
    help="Needed to send on an interface other than virtual, udp_multicast or vcan.",
)
def replay_cmd(
    log, interface, channel, bitrate, port, fast, speed, dbc_name, node_spec, log_format,
    channel_map, out_log, force, allow_transmit,
) -> None:  # fmt: skip
    """Replay LOG onto a bus (--interface), into a node (--node) or a codec (--decode DBC)."""
    if interface is None and dbc_name is None and node_spec is None:
        raise ConfigError(
            "replay: expected --interface (onto a bus), --node MODULE:CALLABLE or --decode DBC"
        )
    if not (speed > 0 and speed < float("inf")):  # also refuses NaN
        raise ConfigError(f"--speed {speed}: expected a finite time scale > 0")
    if out_log:
        if node_spec is None:
            raise ConfigError("--out: expected --node (it logs the node's frames)")
        check_log_file(out_log, force)
    mapping = log_formats.parse_map(channel_map)
    msgs = read_log(log, fmt=log_format, channel_map=mapping)
    order = TimeOrder()
    if node_spec is not None or interface is not None:  # played in time: in stamp order
        msgs = in_time_order(msgs, account=order)
    if node_spec is not None:
        node = make_node(node_spec)
        buses = tuple(getattr(node, "buses", ("tractor", "steering_io")))
        log_formats.check_map_targets(mapping, buses)
        seen: Counter[str] = Counter()

        def counted(it):
            for m in it:
                seen[str(m.channel)] += 1
                yield m

        # 0.1 s on: the firmware's 10 Hz tasks see the last frames too
        sent = replay_into(node, counted(msgs), realtime=not fast, speed=speed, tail_s=0.1)
        if out_log:
            write_log(out_log, sent, force, direction=True)
        unmatched = sorted(c for c in seen if c not in buses)
        if unmatched and not any(c in buses for c in seen):
            click.echo(
                f"replay: no frame of {log} is on a bus of the node {list(buses)} (channels "
                f"{unmatched}); pass --map, e.g. --map {unmatched[0]}={buses[0]}",
                err=True,
            )
        doc = {"node": node.name, "frames_out": len(sent), "out": out_log}
        doc["channels"] = dict(seen)
        doc["time_order"] = dataclasses.asdict(order)
        rep = node.report() if hasattr(node, "report") else {}
        for key in ("gnss", "j1939", "peer_dm1", "state", "defects"):
            if key in rep:
                doc[key] = rep[key]
        click.echo(outputs.dumps(doc, default=str))
        return
    if interface is not None:
        # lazy: python-can: loaded only when a bus is opened
        from dbc.bus.pycan import is_simulation_bus

        bus = open_command_bus(interface, channel, bitrate, port)
        try:
            if not allow_transmit and not is_simulation_bus(bus):
                raise ConfigError(
                    f"replay onto {interface}:{channel} would transmit on a real bus: "
                    "pass --allow-transmit"
                )
            n = replay_to_bus(msgs, bus, realtime=not fast, speed=speed)
        finally:
            bus.shutdown()
        click.echo(f"{n} frames replayed onto {interface}:{channel}{_order_note(order)}")
        return

    click.echo(outputs.dumps(decode_summary(msgs, dbc_name), indent=2))


def _order_note(order: TimeOrder) -> str:
    """What the replay put back in time order, said beside its count (nothing when nothing)."""
    if not (order.out_of_order or order.beyond_window):
        return ""
    note = f" ({order.out_of_order} frames out of time order in the log, played in stamp order"
    if order.beyond_window:
        note += (
            f"; {order.beyond_window} more than {REORDER_WINDOW_S:g} s late, played where they were"
        )
    return note + ")"
