"""``ehpv hil plant|firmware|run``: the real-time HIL, one node per process or both together.

The options every node shares (buses, log, stats, trace, CPU, timing) are declared once
(:func:`_bus_options`, :func:`_node_command`); the engine is :mod:`tools.hil.run`.
"""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Any

import click

from dbc.errors import SignalError
from tools.data import outputs
from tools.hil.buses import (
    BusSpec,
    bus_notice,
    bus_specs,
    listen_only_notice,
    transmit_policy,
)
from tools.hil.nodes import (
    load_hil_scenario,
    output_timing_options,
    pin_option,
)
from tools.hil.rt_floor import mlock_option, rt_priority_option
from tools.hil.run import (
    DEFAULT_SCENARIO,
    check_node_outputs,
    result_deviation,
    run_hil,
    run_node_process,
    run_trace_option,
    timeline_dir_option,
    virtual_result,
)


# ---------------------------------------------------------------------------- CLI
def _bus_options(f):
    opts = [
        click.option(
            "--interface",
            default=None,
            help="python-can interface for both buses: socketcan (default where vcan0/vcan1 "
            "exist), ehpv_shm (default without them: this host's processes in shared memory), "
            "udp_multicast, virtual, pcan, kvaser, gs_usb, slcan, vector, ...",
        ),
        click.option(
            "--tractor-channel",
            default=None,
            help="channel of the tractor bus [hil run, ehpv_shm or udp_multicast: its own]",
        ),
        click.option(
            "--io-channel",
            default=None,
            help="channel of the steering I/O bus [hil run: as --tractor-channel]",
        ),
        click.option(
            "--tractor-port",
            type=int,
            default=None,
            help="UDP port of the tractor bus (udp_multicast) [hil run: one of its own]",
        ),
        click.option(
            "--io-port",
            type=int,
            default=None,
            help="UDP port of the steering I/O bus (udp_multicast) [hil run: one of its own]",
        ),
        click.option("--tractor-bitrate", type=int, default=None, help="bit/s [250000]"),
        click.option("--io-bitrate", type=int, default=None, help="bit/s [1000000]"),
        click.option(
            "--config",
            "bus_config",
            type=click.Path(dir_okay=False, path_type=Path),
            default=None,
            help="TOML file with interface settings per bus",
        ),
        click.option("--scenario", default=DEFAULT_SCENARIO, show_default=True),
        click.option("--duration", type=float, default=None, help="simulated s [scenario's]"),
        click.option(
            "--time-scale",
            type=float,
            default=1.0,
            show_default=True,
            help="simulated s per wall s (< 1 on slow machines; both nodes must agree)",
        ),
        click.option("--allow-transmit", is_flag=True, help="send on a non-simulation bus"),
        click.option(
            "--claim/--no-claim",
            default=None,
            help="firmware: claim its J1939 address first (ISO 11783-5) [on a non-simulation "
            "bus; --claim on any interface, virtual and udp_multicast included]",
        ),
        rt_priority_option,
        output_timing_options,
        mlock_option,
        click.option(
            "--ignore-preflight",
            is_flag=True,
            help="start even when the preflight says this machine cannot hold the time scale "
            "(its figures still go into the report)",
        ),
        click.option(
            "--force",
            is_flag=True,
            help="overwrite existing outputs (--log, --stats, --trace, --timeline; hil run: "
            "plant.log, firmware.log in --log-dir, plant.npz, firmware.npz in --timeline-dir)",
        ),
        click.option("--skip-preflight", is_flag=True, hidden=True),
        click.option("--json", "as_json", is_flag=True, help="print the report as JSON"),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def _specs_from(kw: dict[str, Any]) -> dict[str, BusSpec]:
    return bus_specs(
        kw["interface"],
        {"tractor": kw["tractor_channel"], "steering_io": kw["io_channel"]},
        {"tractor": kw["tractor_bitrate"], "steering_io": kw["io_bitrate"]},
        kw["bus_config"],
        {"tractor": kw["tractor_port"], "steering_io": kw["io_port"]},
    )


def _node_command(role: str):
    @click.command(f"{role}")
    @_bus_options
    @click.option(
        "--log",
        "log_path",
        type=click.Path(path_type=Path),
        default=None,
        help="frame log (.log candump -L, .asc, .blf, .csv)",
    )
    @click.option(
        "--stats",
        "stats_path",
        type=click.Path(path_type=Path),
        default=None,
        help="write the report as JSON to this file",
    )
    @click.option(
        "--trace",
        "trace_path",
        type=click.Path(path_type=Path),
        default=None,
        help="plant only: the 1 kHz trace as .npz",
    )
    @click.option("--cpu", type=int, default=None, help="pin this node's process to one CPU")
    @click.option(
        "--pin-if-fifo", is_flag=True, help="with --cpu: pin only if SCHED_FIFO is granted"
    )
    @click.option(
        "--timeline",
        "timeline_path",
        type=click.Path(dir_okay=False, path_type=Path),
        default=None,
        help="write per-step timing and per-frame reception stamps as .npz",
    )
    @click.option(
        "--start-at",
        type=float,
        default=None,
        help="start epoch (time.time() s) shared with the other node",
    )
    def cmd(**kw):
        trace = kw["trace_path"] if role == "plant" else None
        check_node_outputs(
            kw["log_path"], trace, kw["timeline_path"], kw["stats_path"], kw["force"]
        )
        specs = _specs_from(kw)
        rep = run_node_process(
            role,
            kw["scenario"],
            specs,
            duration=kw["duration"],
            time_scale=kw["time_scale"],
            allow_transmit=kw["allow_transmit"],
            start_at=kw["start_at"],
            log_path=kw["log_path"],
            trace_path=trace,
            rt_priority=kw["rt_priority"],
            spin_s=kw["spin"],
            budget_s=kw["budget"],
            cpu=kw["cpu"],
            pin_if_fifo=kw["pin_if_fifo"],
            mlock=kw["mlock"],
            timeline_path=kw["timeline_path"],
            preflight=not kw["skip_preflight"],
            ignore_preflight=kw["ignore_preflight"],
            force=kw["force"],
            claim=kw["claim"],
        )
        text = outputs.dumps(rep, indent=1)
        if kw["stats_path"] is not None:
            outputs.write_text(kw["stats_path"], text, kw["force"])  # temporary file, renamed
        if kw["as_json"]:
            click.echo(text)
        else:
            lat = rep["lateness_ms"]
            click.echo(
                f"{role}: {rep['steps']} steps, lateness p50 {lat['p50']} p99 {lat['p99']} "
                f"max {lat['max']} ms, overruns {rep['overruns']}, drift {rep['drift_ms']} ms, "
                f"stopped by {rep['stopped_by']}"
            )
            if "result" in rep:
                click.echo(f"result: {rep['result']}")

    cmd.help = (
        f"Run the {role} as a real-time node on the tractor and steering I/O buses "
        "(listen-only on a non-simulation bus unless --allow-transmit)."
    )
    return cmd


hil_plant_cmd = _node_command("plant")
hil_firmware_cmd = _node_command("firmware")


@click.command("run")
@_bus_options
@click.option(
    "--log-dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="write plant.log and firmware.log (candump -L format) here",
)
@click.option(
    "--compare",
    is_flag=True,
    help="also run the scenario in virtual time and give the deviation in %",
)
@click.option("--startup", type=float, default=None, help="s for both processes to get ready")
@run_trace_option
@pin_option
@timeline_dir_option
def hil_run_cmd(**kw) -> None:
    """Start plant and firmware as separate real-time processes on one clock; collect results."""
    specs = _specs_from(kw)
    notice = listen_only_notice(specs, transmit_policy(specs, kw["allow_transmit"]))
    if notice:
        click.echo(notice, err=True)
    doc = run_hil(
        kw["scenario"],
        specs,
        duration=kw["duration"],
        time_scale=kw["time_scale"],
        allow_transmit=kw["allow_transmit"],
        announce=lambda sp: click.echo(bus_notice(sp), err=True),
        log_dir=kw["log_dir"],
        rt_priority=kw["rt_priority"],
        spin_s=kw["spin"],
        budget_s=kw["budget"],
        pin=kw["pin"],
        mlock=kw["mlock"],
        timeline_dir=kw["timeline_dir"],
        startup_s=kw["startup"],
        preflight=not kw["skip_preflight"],
        ignore_preflight=kw["ignore_preflight"],
        force=kw["force"],
        claim=kw["claim"],
        trace_path=kw["trace_path"],
    )
    if kw["compare"]:
        sc = load_hil_scenario(kw["scenario"], kw["duration"])
        ref = virtual_result(sc)
        doc["virtual_time_result"] = ref
        doc["result_dev_pct"] = result_deviation(doc["result"], ref)
    if kw["as_json"]:
        click.echo(outputs.dumps(doc, indent=1))
    else:
        lat = doc["lateness_ms"]
        click.echo(
            f"lateness p50 {lat['p50']} p99 {lat['p99']} max {lat['max']} ms, overruns "
            f"{doc['overruns']}, drift {doc['drift_ms']} ms"
        )
        click.echo(f"period deviation p99 [%]: {doc['period_dev_pct_p99']}")
        r = {k: v for k, v in doc["result"].items() if k != "firmware"}
        click.echo(f"result: {r}")
        if "result_dev_pct" in doc:
            click.echo(f"deviation from virtual time [%]: {doc['result_dev_pct']}")
    if doc.get("stopped_by"):  # the report covers the run until the signal came
        name = doc["stopped_by"]
        raise SignalError(f"hil run: stopped by {name}", int(signal.Signals[name]))
