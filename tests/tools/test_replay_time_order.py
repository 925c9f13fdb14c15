"""Replays put a log's frames back in time-stamp order (``tools.data.can_log.in_time_order``).

``candump -L can0 can1`` writes each interface's frames as it reads them: after a hold-up, one
interface's backlog comes before the other's. Played in file order, the frame stamped ahead
holds back every frame after it.
"""

from __future__ import annotations

import json

import can
import pytest

from tools.cli import main
from tools.data.can_log import TimeOrder, in_time_order, read_log, replay_into, write_log


def _candump_after_a_hold_up(t0: float = 1000.0, hold_s: float = 0.5) -> list[can.Message]:
    """Two interfaces at 1 kHz for 2 s, as candump writes them when it was held up ``hold_s``
    at 1 s: all of can1's backlog first, then can0's (each in its own order)."""
    frames = []
    for k in range(2000):
        for ch, fid in (("can0", 0x100), ("can1", 0x200)):
            frames.append(can.Message(timestamp=t0 + k * 1e-3, arbitration_id=fid, channel=ch))
    i0 = 2 * 1000  # the hold-up: the frames of [1.0, 1.0 + hold_s) s
    i1 = 2 * (1000 + round(hold_s * 1e3))
    held = frames[i0:i1]
    backlog = [m for m in held if m.channel == "can1"] + [m for m in held if m.channel == "can0"]
    return frames[:i0] + backlog + frames[i1:]


def test_a_held_up_candump_is_played_in_stamp_order_and_nothing_is_lost():
    log = _candump_after_a_hold_up()
    stamps = [m.timestamp for m in log]
    assert stamps != sorted(stamps)  # the file is out of order
    acc = TimeOrder()
    out = list(in_time_order(log, account=acc))
    assert len(out) == len(log)
    assert [m.timestamp for m in out] == sorted(stamps)
    # frames of one stamp keep the file's order (can1 before can0 in the backlog)
    assert [m.channel for m in out[2000:2002]] == ["can1", "can0"]
    # can0's 500 held frames, but the last (1.499 s) is not stamped before can1's last
    assert acc.out_of_order == 499 and acc.beyond_window == 0


def test_a_frame_later_than_the_window_is_played_where_it_was_and_counted():
    log = [can.Message(timestamp=float(t)) for t in (0.0, 1.0, 2.0, 3.0, 4.0, 0.5, 5.0)]
    acc = TimeOrder()
    out = [m.timestamp for m in in_time_order(log, window_s=2.0, account=acc)]
    assert sorted(out) == sorted(m.timestamp for m in log)  # nothing dropped
    assert out.index(0.5) == 3  # 0.0, 1.0 and 2.0 were out already: 0.5 goes at once
    assert acc.out_of_order == 1 and acc.beyond_window == 1


class _Times:
    """A node that keeps the times it is handed frames at."""

    name, period = "times", 0.01

    def __init__(self):
        self.seen: list[float] = []

    def step(self, t):
        return []

    def receive(self, msg, t):
        self.seen.append(t)


@pytest.mark.parametrize("ordered", [False, True])
def test_a_node_fed_in_stamp_order_sees_time_go_forward(ordered):
    log = _candump_after_a_hold_up()
    node = _Times()
    replay_into(node, in_time_order(log) if ordered else log)
    back = sum(b < a for a, b in zip(node.seen, node.seen[1:], strict=False))
    assert (back == 0) if ordered else (back > 0), back


def test_cli_replay_says_what_it_put_back_in_order(tmp_path, capsys):
    path = tmp_path / "held_up.log"
    log = _candump_after_a_hold_up()
    for m in log:
        m.channel = "tractor" if m.channel == "can0" else "steering_io"
        m.arbitration_id = 0x0CF00400 if m.channel == "tractor" else 0x110
        m.is_extended_id = m.channel == "tractor"
        m.dlc, m.data = 8, bytearray(8)
    write_log(path, log)
    assert [m.timestamp for m in read_log(path)] == [m.timestamp for m in log]
    spec = "tests.helpers:EchoNode"
    assert main(["replay", str(path), "--node", spec, "--fast"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["time_order"] == {"out_of_order": 499, "beyond_window": 0}
    assert sum(doc["channels"].values()) == len(log)
