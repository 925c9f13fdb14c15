"""What one compiled 1 ms plant step would cost on this machine, beside today's Python path.

The question behind the step-work target (10 % of the period at p99, docs/realtime.md): is a
step whose 1 ms frames are read from and written to the ``ehpv_shm`` ring by the same compiled
function that advances the plant fast enough, after the sleep of each period, to meet it?

Both paths do the plant's 1 ms work of the paper case on a throwaway plant, 3000 steps each, in
alternating blocks of 500 so that both see the same machine (the first 10 steps of each block,
which follow the other path's, left out), each step after a 0.5 ms sleep
(``select``, as the real-time runner waits) or back to back (``--hot``):

- Python (today): the firmware's ``SolenoidDrive`` frame read from an ``ehpv_shm`` ring
  (:class:`dbc.bus.shm.ShmBus`, as the runner's direct path does), decoded and applied by
  :class:`plant.can_node.PlantNode` (``receive`` then ``step``: the 1 ms advance, the sensor
  readings, the frames), the frames packed and written into the other ring;
- compiled: one numba function that reads the same slot of the same ring (frame number, data),
  checks the frame's CRC-8/SAE-J1850 and rolling counter (dbc.e2e), scales the drive, advances
  the same plant by 1 ms with its compiled kernel (plant.solve.integrator.advance_steps), reads
  the spool position with the LVDT's noise and resolution, packs the LVDT frame (counter, CRC)
  into a 32-byte ring slot and writes the trace row.

The compiled path leaves out the 10 ms frames and the faults (they would stay in Python, in the
steps that have them), so it is a lower bound of what such a step costs, not a drop-in.

    python docs/experiments/compiled_step.py [--hot] [--steps 3000]

prints p50 / p99 / max per path in us.
"""

from __future__ import annotations

import argparse
import select
import time

import numpy as np
from numba import njit

from dbc import Codec, load_database
from dbc.bus.shm import RING, ShmBus
from dbc.e2e import CRC8_TABLE
from plant.layout import INPUT, OUTPUT
from plant.solve.integrator import advance_steps
from tools.hil.nodes import build_nodes, load_hil_scenario

SLOT = 32  # bytes of an ehpv_shm ring slot: frame number + 1, stamp, id | flags, len, data
_TABLE = np.array(CRC8_TABLE, dtype=np.uint8)


@njit(cache=True)
def _crc(data, n, table, seed):
    """CRC-8/SAE-J1850 of ``data[:n]`` from the register ``seed`` (after the message's data
    id: dbc.e2e.crc_seed), xorout 0xFF."""
    c = np.uint8(seed)
    for i in range(n):
        c = table[c ^ data[i]]
    return c ^ np.uint8(0xFF)


@njit(cache=True)
def compiled_step(
    ring, base, k_in, last_ctr, u, z, z_prev, lu, piv, meta, work, aux, h, nsub, P, backup,
    noise, i_noise, sigma, res, out_ring, k_out, trace, row, table, stroke, seed_in, seed_out,
):  # fmt: skip
    """One plant millisecond: the drive frame from the ring, the advance, the LVDT frame out.

    Returns ``(k_in, last_ctr, i_noise, code)``: the next frame number to read, the counter
    last accepted, the next noise sample and the integrator's code (0 = all well)."""
    # --- receive: the next slot of the sender's ring, if it holds its next frame
    at = base + (k_in % RING) * SLOT
    seq = np.uint64(0)
    for b in range(8):
        seq |= np.uint64(ring[at + b]) << np.uint64(8 * b)
    if seq == np.uint64(k_in + 1):
        d = ring[at + 24 : at + 32]
        ctr = d[2] & 0xF
        if _crc(d, 3, table, seed_in) == d[3] and ctr != last_ctr:
            raw = np.int16(np.uint16(d[0]) | (np.uint16(d[1]) << np.uint16(8)))
            drive = raw * 0.01 / 100.0
            u[INPUT.spool_setpoint] = drive * stroke
            last_ctr = ctr
        k_in += 1
    # --- the plant's millisecond
    code, _ = advance_steps(z, z_prev, lu, piv, meta, work, aux, h, nsub, u, P, backup)
    # --- the LVDT reading: noise, resolution
    x = aux[OUTPUT.spool_position] + sigma * noise[i_noise]
    i_noise = (i_noise + 1) % noise.size
    x = np.round(x / res) * res
    raw = np.int16(np.round(x * 1e3 / 0.001))
    at = (k_out % RING) * SLOT
    out_ring[at : at + 8] = 0
    o = out_ring[at + 24 : at + 32]
    o[0] = np.uint8(raw & 0xFF)
    o[1] = np.uint8((raw >> 8) & 0xFF)
    o[2] = np.uint8(k_out & 0xF)
    o[3] = _crc(o, 3, table, seed_out)
    seqo = k_out + 1
    for b in range(8):
        out_ring[at + b] = np.uint8((seqo >> (8 * b)) & 0xFF)
    # --- the trace row
    trace[row, 0] = x
    trace[row, 1] = aux[OUTPUT.pressure_a]
    trace[row, 2] = aux[OUTPUT.pressure_b]
    trace[row, 3] = aux[OUTPUT.flow_a]
    trace[row, 4] = aux[OUTPUT.hydraulic_power]
    return k_in, last_ctr, i_noise, code


def _figures(ns: list[int]) -> str:
    x = np.asarray(ns, dtype=float) / 1e3
    p50, p99 = np.percentile(x, [50, 99])
    return f"p50 {p50:6.1f}  p99 {p99:6.1f}  max {x.max():7.1f} us  ({x.size} steps)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hot", action="store_true", help="back to back, no sleep between steps")
    ap.add_argument("--steps", type=int, default=3000)
    a = ap.parse_args()
    sc = load_hil_scenario("paper_1400_021_left", 8.0)
    py_node = build_nodes(sc)["plant_node"]
    cp_plant = build_nodes(sc)["plant_node"].plant
    cp_plant.set_inputs(engine_speed=sc.engine_speed, oil_temp=sc.oil_temp, cutoff_open=True,
                        onoff_solenoid_on=True)  # fmt: skip
    cp_plant.advance(1e-3)  # the sub-step count and the arrays, as the first step makes them
    z, z_prev, lu, piv, meta, work = cp_plant._arrays
    steps, h = cp_plant._sub
    fw = Codec(load_database("steering_io"), node="SteeringController")
    seed_in, seed_out = fw.message("SolenoidDrive").crc_seed, fw.message("LVDT").crc_seed
    lv = py_node.sensors.lvdt  # the LVDT channel's noise sigma and resolution
    tag = f"cstep-{time.monotonic_ns() % 10**9}"
    tx, rx = ShmBus(tag), ShmBus(tag)  # the firmware's sender, the plant's receiver
    out_py, out_cp = ShmBus(tag + "-o"), np.zeros(RING * SLOT, dtype=np.uint8)
    ring = np.frombuffer(rx._ch.mm, dtype=np.uint8)
    rng = np.random.default_rng(0)
    noise = rng.standard_normal(4096)
    trace = np.zeros((a.steps + 1, 5))
    k_out = last_ctr = i_noise = 0
    table = _TABLE
    costs: dict[str, list[int]] = {"python": [], "compiled": []}
    sink: list = []
    pc = time.perf_counter_ns
    t = 1e-3
    block, settle = 500, 10
    for blk in range(2 * (a.steps // (block - settle) + 1) + 2):
        path = "compiled" if blk % 2 else "python"
        for j in range(block):
            t += 1e-3
            tx.send(fw.encode("SolenoidDrive", {"Drive": 0.2}, t))  # before the step, untimed
            if not a.hot:
                select.select([], [], [], 0.5e-3)
            if path == "python":
                c0 = pc()
                rx.read(sink.append)
                for m in sink:
                    py_node.receive(m, t)
                sink.clear()
                for m in py_node.step(t):
                    out_py.write(out_py.pack(m), t)
                c1 = pc()
            else:
                if rx._readers is None:
                    rx._scan()
                _, k_in, base = rx._readers[0]
                c0 = pc()
                k_in, last_ctr, i_noise, code = compiled_step(
                    ring, base, k_in, last_ctr, cp_plant._u, z, z_prev, lu, piv, meta, work,
                    cp_plant._aux, h, len(steps), cp_plant._P, cp_plant._backup, noise,
                    i_noise, lv.noise, lv.resolution, out_cp, k_out, trace, k_out % a.steps,
                    table, 4e-3, seed_in, seed_out,
                )  # fmt: skip
                c1 = pc()
                rx._readers[0][1] = k_in
                k_out += 1
                if code != 0:
                    raise SystemExit(f"integrator code {code}")
            # the first two blocks load code and fill caches once; the first steps of a
            # block follow the other path's and find its data in the caches
            if blk >= 2 and j >= settle and len(costs[path]) < a.steps:
                costs[path].append(c1 - c0)
    for b in (tx, rx, out_py):
        b.shutdown()
    mode = "back to back" if a.hot else "after a 0.5 ms sleep"
    for path, ns in costs.items():
        print(f"{path:9s} ({mode}): {_figures(ns)}")
    # the compiled path did the work: it took the drive and moved the spool like the node
    print(
        f"drive taken: node {py_node.drive:.3f}, compiled setpoint "
        f"{cp_plant._u[INPUT.spool_setpoint] * 1e3:.3f} mm; spool at the end: node "
        f"{py_node.trace()['spool_position'][-1] * 1e3:.3f} mm, compiled "
        f"{trace[(k_out - 1) % a.steps, 0] * 1e3:.3f} mm"
    )


if __name__ == "__main__":
    main()
