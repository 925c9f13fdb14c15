"""The nodes of a real-time HIL run: built from the scenario as the virtual-time co-simulation
builds them (:func:`tools.cosim.engine.build`), and each runner's output timing
(:func:`node_timing`).

Shared by the run itself (:mod:`tools.hil.run`) and its preflight (:mod:`tools.hil.preflight`),
which measures a throwaway copy of each node against the same budgets.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import click

from dbc.errors import ConfigError
from plant.params import load_params
from tools.cosim.scenario import load_scenario

# Time-triggered output (tools.hil.realtime): the plant computes each 1 ms step in the 0.5 ms before
# its instant t_k and its frames leave at t_k (sensor readings sent at their sampling instant);
# the firmware computes from the LVDT loop's release (k ms + 0.2 ms) and sends 0.25 ms later
# (k ms + 0.45 ms), so the plant step at k + 1 ms, released at k ms + 0.5 ms, has the drive, as
# in virtual time. Budgets: about the p99.8 of start lateness plus step computing measured on
# this host (plant 0.5 ms, firmware 0.25 ms); the spin covers select's wake-up lateness.
BUDGET_S = {"plant": 0.5e-3, "firmware": 0.25e-3}
SPIN_S = 0.15e-3


@dataclasses.dataclass(frozen=True)
class NodeTiming:
    """Output budget and phase [simulated s] and spin [wall s] of one node's runner."""

    budget_s: float
    tx_phase_s: float
    spin_s: float


def firmware_response_s(fnode: Any) -> float:
    """The LVDT loop's modelled response time [s]: the node's offset minus the loop's release
    (its step time less this is when the runner releases it); 0 for a node without an MCU
    (the plant, released at its step time)."""
    try:
        mcu = fnode.mcu
        i = list(mcu.names).index("lvdt_loop")
        return max(0.0, float(fnode.offset) - mcu.timings[i].offset / mcu.clock_hz)
    except (AttributeError, ValueError, IndexError, TypeError):
        return 0.0


def node_timing(
    role: str, node: Any, budget_s: float | None = None, spin_s: float | None = None
) -> NodeTiming:
    """The runner's output timing for ``role``: defaults above, options over them.

    The plant's frames leave at its step instant (phase 0). The firmware's step instant
    (``node.offset``) is the LVDT loop's release plus its modelled response time; its release is
    put at the loop's release, so the phase is the budget minus that response time.
    """
    budget = BUDGET_S[role] if budget_s is None else float(budget_s)
    if budget < 0:
        raise ConfigError(f"--budget {budget}: expected >= 0 s (0: send when computed)")
    phase = 0.0
    if role == "firmware" and budget > 0:
        phase = max(0.0, budget - firmware_response_s(node))
    spin = (SPIN_S if budget > 0 else 0.0) if spin_s is None else float(spin_s)
    return NodeTiming(budget, phase, spin)


def output_timing_options(f: Callable) -> Callable:
    """``--spin`` and ``--budget`` of a real-time command (:func:`node_timing` reads them)."""
    f = click.option(
        "--budget",
        type=float,
        default=None,
        help="simulated s between a step's release and the instant its frames leave "
        f"(time-triggered output; 0: send when computed) [plant {BUDGET_S['plant']}, "
        f"firmware {BUDGET_S['firmware']}]",
    )(f)
    return click.option(
        "--spin",
        type=float,
        default=None,
        help="wall s to busy-wait before each output instant (sharper timing, more CPU) "
        f"[{SPIN_S}; 0 without a budget]",
    )(f)


pin_option = click.option(
    "--pin/--no-pin",
    default=None,
    help="pin the plant and the firmware to a CPU each [when SCHED_FIFO is granted]",
)


def load_hil_scenario(name: str, duration: float | None) -> Any:
    """The scenario by name or path, its duration replaced by ``duration`` [s] if given."""
    sc = load_scenario(name)
    if duration is not None:
        if not duration > 0:
            raise ConfigError(f"--duration {duration}: expected > 0 s")
        sc = dataclasses.replace(sc, duration=float(duration))
    return sc


def build_nodes(sc: Any) -> dict[str, Any]:
    """Plant and firmware nodes as the virtual-time co-simulation builds them."""
    # lazy: the closed loop loads the numba plant, the firmware and python-can
    from tools.cosim.engine import build

    return build(sc)


def build_firmware_node(sc: Any) -> Any:
    """The firmware node alone, configured from the scenario as :func:`tools.cosim.engine.build`
    does (mode, engagement, test ramp, path, vehicle), without building the plant: the firmware
    process then never loads the plant's compiled kernels (minutes in the emulated VM)."""
    from firmware_sim.node import FirmwareNode
    from tools.cosim.engine import firmware_config_for

    params = load_params(sc.plant_params, sc.plant_overrides or None)
    return FirmwareNode(firmware_config_for(sc, params))
