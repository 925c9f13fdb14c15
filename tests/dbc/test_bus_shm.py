"""``ehpv_shm``: the shared-memory CAN bus between the processes of one host (dbc.bus.shm).

CAN semantics (broadcast, not one's own frames, joining hears only what comes after, one
sender's order), the counted loss of a receiver that fell a ring behind, a killed sender's entry
taken again, the channel file removed by its last user (and a killed run's file swept), bad
frames and bad channel files refused, and python-can's own tools on a channel."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import can
import pytest

from dbc.bus import shm
from dbc.bus.wire import wire_for

PY = sys.executable
ROOT = Path(__file__).resolve().parents[2]


def _channel() -> str:
    return f"test-{uuid.uuid4().hex[:12]}"


def _bus(channel: str, **kw) -> can.BusABC:
    return can.Bus(interface="ehpv_shm", channel=channel, **kw)


def _drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (m := bus.recv(0.0)) is not None:
        out.append(m)
    return out


def test_every_other_bus_receives_each_frame_in_order_and_never_its_own():
    ch = _channel()
    a, b, c = _bus(ch), _bus(ch), _bus(ch)
    try:
        for i in range(5):
            a.send(can.Message(arbitration_id=0x100 + i, data=bytes([i]), is_extended_id=False))
        b.send(can.Message(arbitration_id=0x18FEF100, data=bytes(range(8))))
        gb, gc, ga = _drain(b), _drain(c), _drain(a)
        assert [m.arbitration_id for m in gb] == [0x100 + i for i in range(5)]
        assert [m.arbitration_id for m in gc] == [*(0x100 + i for i in range(5)), 0x18FEF100]
        assert [m.arbitration_id for m in ga] == [0x18FEF100]
        m = gc[-1]
        assert m.is_extended_id and m.is_rx and m.dlc == 8 and bytes(m.data) == bytes(range(8))
        assert m.channel == ch and abs(m.timestamp - time.time()) < 5.0
        assert not gb[0].is_extended_id and bytes(gb[2].data) == b"\x02"
    finally:
        for x in (a, b, c):
            x.shutdown()


def test_a_bus_hears_what_is_sent_after_it_opened_and_own_frames_when_asked():
    ch = _channel()
    a = _bus(ch)
    try:
        a.send(can.Message(arbitration_id=1, is_extended_id=False))
        late = _bus(ch, receive_own_messages=True)
        try:
            assert _drain(late) == []  # the frame before it opened is not for it
            a.send(can.Message(arbitration_id=2, is_extended_id=False))
            late.send(can.Message(arbitration_id=3, is_extended_id=False))
            got = _drain(late)
            assert [(m.arbitration_id, m.is_rx) for m in got] == [(3, False), (2, True)]
        finally:
            late.shutdown()
    finally:
        a.shutdown()


def test_a_receiver_a_ring_behind_counts_what_it_lost_and_keeps_the_rest():
    ch = _channel()
    a, b = _bus(ch), _bus(ch)
    try:
        n = shm.RING + 500
        tx = wire_for(a, ch)
        for i in range(n):
            tx.send(tx.pack(can.Message(arbitration_id=i & 0x7FF, is_extended_id=False), 0.0))
        got = []
        while wire_for(b, ch).recv(got.append, limit=1000):
            pass
        assert b.lost + len(got) == n  # nothing lost without being counted
        assert b.lost > 0 and len(got) >= shm.RING - 1
        ids = [m.arbitration_id for m in got]
        assert ids == [i & 0x7FF for i in range(n - len(got), n)]  # the newest, in order
    finally:
        a.shutdown()
        b.shutdown()


def test_bad_frames_and_channel_names_are_refused_with_the_reason():
    with pytest.raises(can.CanInitializationError, match="ehpv_shm channel"):
        _bus("../etc/passwd")
    ch = _channel()
    a = _bus(ch)
    try:
        with pytest.raises(can.CanOperationError, match="classical CAN"):
            a.send(can.Message(arbitration_id=1, data=bytes(12), is_fd=True))
        with pytest.raises(can.CanOperationError, match="standard id"):
            a.send(can.Message(arbitration_id=0x800, is_extended_id=False))
        with pytest.raises(can.CanOperationError, match="extended id"):
            a.send(can.Message(arbitration_id=0x2000_0000, is_extended_id=True))
    finally:
        a.shutdown()
    with pytest.raises(can.CanOperationError, match="shut down"):
        a.send(can.Message(arbitration_id=1, is_extended_id=False))


def test_a_file_that_is_not_a_channel_is_refused_and_left_alone():
    ch = _channel()
    path = shm.channel_path(ch)
    path.write_bytes(b"not a channel file")
    try:
        with pytest.raises(can.CanInitializationError, match="not an ehpv_shm channel file"):
            _bus(ch)
        assert path.read_bytes() == b"not a channel file"
    finally:
        path.unlink()


def test_the_last_bus_removes_the_channel_file():
    ch = _channel()
    path = shm.channel_path(ch)
    a, b = _bus(ch), _bus(ch)
    assert path.exists()
    a.shutdown()
    assert path.exists()  # b is still on it
    b.shutdown()
    assert not path.exists()


_SENDER = """
import sys, time, can
bus = can.Bus(interface="ehpv_shm", channel=sys.argv[1])
bus.send(can.Message(arbitration_id=0x42, data=b"\\x01", is_extended_id=False))
print("sent", flush=True)
time.sleep(60)
"""


def test_a_killed_senders_entry_is_taken_again_and_its_frames_were_delivered(tmp_path):
    ch = _channel()
    rx = _bus(ch)
    try:
        procs = []
        for _ in range(shm.WRITERS - 1):  # every entry but rx's own taken by another process
            p = subprocess.Popen([PY, "-c", _SENDER, ch], stdout=subprocess.PIPE, text=True)
            procs.append(p)
        for p in procs:
            assert p.stdout.readline().strip() == "sent"
        with pytest.raises(can.CanInitializationError, match="rings are taken"):
            _bus(ch)
        got = _drain(rx)
        assert [m.arbitration_id for m in got] == [0x42] * len(procs)
        procs[0].send_signal(signal.SIGKILL)
        procs[0].wait(10)
        again = _bus(ch)  # the killed process's entry, released by the kernel
        again.send(can.Message(arbitration_id=0x43, is_extended_id=False))
        assert [m.arbitration_id for m in _drain(rx)] == [0x43]
        again.shutdown()
    finally:
        for p in procs:
            p.kill()
            p.wait(10)
        rx.shutdown()


def test_a_killed_runs_channel_file_is_swept_when_the_next_is_made():
    ch = _channel()
    p = subprocess.Popen([PY, "-c", _SENDER, ch], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "sent"
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait(10)
    left = shm.channel_path(ch)
    junk = shm.channel_path(_channel())
    junk.write_bytes(b"a file of the same name pattern, not a channel")
    try:
        other = _bus(_channel())  # a new channel file: the killed run's is swept
        try:
            assert not left.exists()
        finally:
            other.shutdown()
        assert junk.exists()  # what is not a channel file is never removed
    finally:
        junk.unlink()


def test_python_can_logger_records_a_channel(tmp_path):
    """python-can's own logger joins a channel by the interface's entry point."""
    ch = _channel()
    out = tmp_path / "rec.asc"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    logger = subprocess.Popen(
        [PY, "-m", "can.logger", "-i", "ehpv_shm", "-c", ch, "-f", str(out)],
        env=env,
        # a shell's background job ignores SIGINT and its children inherit that: undo it
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    tx = _bus(ch)
    try:
        deadline = time.monotonic() + 30
        while shm.channel_path(ch).exists() and time.monotonic() < deadline:
            gen = tx._ch.generation()
            if gen >= 2:  # the logger's bus took its entry: it is on the channel
                break
            time.sleep(0.05)
        assert tx._ch.generation() >= 2, "python-can's logger did not join the channel"
        for i in range(10):
            tx.send(can.Message(arbitration_id=0x200 + i, data=bytes([i]), is_extended_id=False))
        time.sleep(0.5)
    finally:
        logger.send_signal(signal.SIGINT)
        try:
            text, _ = logger.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            logger.kill()  # never left running
            text, _ = logger.communicate(timeout=10)
            text = f"python-can's logger did not stop on SIGINT within 20 s\n{text}"
        tx.shutdown()
    assert logger.returncode == 0, text
    lines = [ln for ln in out.read_text().splitlines() if " Rx " in ln]
    assert len(lines) == 10, text
    assert "200" in lines[0] and "209" in lines[-1]


_TWO_CHANNELS = """
import sys, time, can
a = can.Bus(interface="ehpv_shm", channel=sys.argv[1])
b = can.Bus(interface="ehpv_shm", channel=sys.argv[2])  # a new file: the sweep runs
print("open", flush=True)
time.sleep(60)
"""


def test_making_a_second_channel_keeps_the_first_channels_sender_entry():
    """The sweep never opens a file this process is on (closing it would drop the process's
    POSIX locks there: another process would take the same sender entry)."""
    x, y = _channel(), _channel()
    p = subprocess.Popen([PY, "-c", _TWO_CHANNELS, x, y], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "open"
        mine = _bus(x)
        try:
            entries = [mine._ch.entry(i) for i in range(shm.WRITERS)]
            active = [(i, e[3]) for i, e in enumerate(entries) if e[4]]
            assert len(active) == 2 and {pid for _, pid in active} == {p.pid, os.getpid()}
            assert all(e[2] <= 1 for e in entries), entries  # no entry taken twice
        finally:
            mine.shutdown()
    finally:
        p.kill()
        p.wait(10)


def test_a_frame_is_stamped_when_it_goes_on_the_bus_not_when_it_was_packed():
    """The runner packs a step's frames before its output instant and sends them at it: the
    receiver's stamp (the period figures are made of them) is the instant it was sent."""
    ch = _channel()
    a, b = _bus(ch), _bus(ch)
    try:
        tx = wire_for(a, ch)
        payload = tx.pack(can.Message(arbitration_id=0x10, is_extended_id=False), time.time())
        time.sleep(0.05)
        t_send = time.time()
        tx.send(payload)
        (m,) = _drain(b)
        assert t_send <= m.timestamp <= time.time()
    finally:
        a.shutdown()
        b.shutdown()


def test_a_sender_that_came_and_left_between_two_looks_is_heard():
    """ehpv replay opens a bus, sends and leaves before a receiver looks again."""
    ch = _channel()
    rx = _bus(ch)
    try:
        assert _drain(rx) == []
        for k in range(3):  # three short-lived senders, one after the other, on one entry
            tx = _bus(ch)
            for i in range(4):
                tx.send(can.Message(arbitration_id=16 * k + i, is_extended_id=False))
            tx.shutdown()
        assert [m.arbitration_id for m in _drain(rx)] == [
            16 * k + i for k in range(3) for i in range(4)
        ]
    finally:
        rx.shutdown()
