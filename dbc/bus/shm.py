"""``ehpv_shm``: a CAN bus between the processes of one host in shared memory (python-can
interface).

On a host without kernel CAN the real-time HIL's two nodes talk over python-can's
``udp_multicast``. Each frame there is a system call to send (in which the kernel also delivers
the datagram to every socket of the group) and one to receive, 20 to 40 us of the period at p99
on a slow machine for the least node (one frame in, one out: ``ehpv bench hil-steps``,
``transport``), before any node code runs. A CAN controller does not make a system call per
frame: the frame lands in a receive FIFO the MCU reads. This bus does the same between
processes: a channel is one file in ``/dev/shm`` (RAM; the temporary folder where there is
none) mapped into every process on it, in which each sender owns a ring of frames that every
other bus on the channel reads. Sending is one ``struct.pack_into``, receiving a look at each
sender's ring: about a microsecond a frame, no system call.

It is a python-can interface (entry point ``can.interface``: ``ehpv_shm``), so python-can's own
tools join a channel as they join any bus (``python -m can.logger -i ehpv_shm -c CHANNEL``), and
``ehpv log``, ``monitor`` and ``replay`` take it like any other interface. CAN semantics kept:

- broadcast: every bus on the channel receives every frame sent by any other (not its own, as
  python-can's ``receive_own_messages=False``); one sender's frames arrive in its order;
- a bus that opens receives what is sent from then on, nothing from before (joining a CAN bus);
- the sender never waits for a slow receiver (a CAN bus does not). A receiver that falls more than
  a ring (``RING`` frames of one sender) behind loses the oldest; it counts them
  (:attr:`ShmBus.lost`) and python-can's ``recv`` goes on with what is still there: nothing is
  lost without being counted;
- the time stamp of a received frame is the sender's ``time.time()`` when it wrote the frame: on
  a CAN bus reception and transmission are the same instant, to within the frame's bit time.

Layout of a channel file (little-endian, the machine's own): a 4096-byte header (magic, version,
sizes, a generation counter bumped whenever a sender joins or leaves), a table of ``WRITERS``
sender entries (frames written, a reserved word kept at 0, claims, pid, active), then one ring
of ``RING`` slots per entry. A slot is the frame number + 1, the time stamp, the identifier with
the SocketCAN flags (``CAN_EFF_FLAG``, ``CAN_RTR_FLAG``, ``CAN_ERR_FLAG``), the length and 8 data
bytes. The writer clears the slot's number, writes the
rest, then the number (a sequence lock); a reader reads the slot, then its number again, and
takes it only when both reads give the frame it expects, so a slot being overwritten is never
read as a frame. This needs stores, and loads, to become visible in program order, as on x86-64,
the machines this runs on.

A sender holds its entry with a POSIX byte lock (``fcntl.lockf``), which the kernel releases when
the process ends, so an entry left by a killed process is taken again. Every process on a channel
holds a shared ``flock`` on its file; the last to close it removes the file, and a file no
process holds (its last user was killed) is removed when the next channel file is made
(:func:`sweep`).
"""

from __future__ import annotations

import collections
import contextlib
import errno
import fcntl
import mmap
import os
import re
import struct
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can

from dbc.bus.wire import CAN_EFF_FLAG, CAN_ERR_FLAG, CAN_RTR_FLAG, Wire, new_message

MAGIC = b"EHPVSHM1"
VERSION = 1
WRITERS = 16  # senders on one channel at once
RING = 8192  # frames a receiver may fall behind one sender (about 3 s of the io bus)
HEADER = 4096
_HDR = struct.Struct("<8sIIIIQ")  # magic, version, writers, ring, slot size, generation
_GEN_AT = 24
_ENTRY = struct.Struct("<QQIIII")  # written, reserved (0), claims, pid, active, pad
_ENTRY_AT = 64
_SLOT = struct.Struct("<QdIB3x8s")  # frame number + 1, stamp, id | flags, len, data
_SLOT_BODY = struct.Struct("<dIB3x8s")  # the slot after its number
_Q = struct.Struct("<Q")
_LOCK_AT = 1 << 40  # byte locks of the entries: far beyond the file's end
_CHANNEL = re.compile(r"^[A-Za-z0-9_.\-]{1,100}$")
_RINGS_AT = HEADER
FILE_SIZE = _RINGS_AT + WRITERS * RING * _SLOT.size

_channels: dict[str, _Channel] = {}  # channel -> its file, one per process (see _Channel)
_lock = threading.RLock()  # _channels, and the table between the buses of this process


def shm_dir() -> Path:
    """Where channel files live: ``/dev/shm`` (RAM) where it exists, else the temporary folder."""
    d = Path("/dev/shm")
    return d if d.is_dir() and os.access(d, os.W_OK) else Path(tempfile.gettempdir())


def channel_path(channel: str) -> Path:
    """The file of ``channel``; ``ValueError`` for a name that cannot be one."""
    if not isinstance(channel, str) or not _CHANNEL.match(channel):
        raise ValueError(
            f"ehpv_shm channel {channel!r}: expected 1 to 100 letters, digits, '_', '.' or '-'"
        )
    return shm_dir() / f"ehpv-can-{channel}"


class _Channel:
    """One channel file mapped, held with a shared ``flock`` (see the module docstring).

    A process opens a channel's file once, whatever the number of its buses on it
    (:meth:`attach`, :meth:`detach`): closing any descriptor of a file drops all the POSIX locks
    the process holds on it, among them the other buses' sender entries."""

    @classmethod
    def attach(cls, channel: str) -> _Channel:
        with _lock:
            ch = _channels.get(channel)
            if ch is None:
                ch = _channels[channel] = cls(channel)
            ch.refs += 1
            return ch

    def detach(self) -> None:
        with _lock:
            self.refs -= 1
            if self.refs > 0:
                return
            _channels.pop(self.name, None)
            self.close()

    def __init__(self, channel: str) -> None:
        self.name = channel
        self.refs = 0
        self.mine = 0  # the sender entries this process holds (mask)
        self.path = channel_path(channel)
        for _ in range(20):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
            try:
                fcntl.flock(fd, fcntl.LOCK_SH)  # held while open; its last holder removes it
                st = os.fstat(fd)
                if _same_file(self.path, st):  # not removed by its last user meanwhile
                    self.fd = fd
                    with self.table_lock():
                        if os.fstat(fd).st_size == 0:
                            sweep(keep=self.path)
                            os.ftruncate(fd, FILE_SIZE)
                            head = _HDR.pack(MAGIC, VERSION, WRITERS, RING, _SLOT.size, 0)
                            os.pwrite(fd, head, 0)
                        head = os.pread(fd, _HDR.size, 0)
                    want = (MAGIC, VERSION, WRITERS, RING, _SLOT.size)
                    if (
                        os.fstat(fd).st_size != FILE_SIZE
                        or len(head) != _HDR.size
                        or _HDR.unpack(head)[:5] != want
                    ):
                        raise ValueError(
                            f"{self.path}: not an ehpv_shm channel file of this version "
                            f"(remove it if no run uses it)"
                        )
                    break
            except BaseException:
                os.close(fd)
                raise
            os.close(fd)
        else:
            raise OSError(errno.EAGAIN, f"{self.path}: kept being removed while opening")
        self.key = (st.st_dev, st.st_ino)
        self.mm = mmap.mmap(fd, FILE_SIZE)

    @contextlib.contextmanager
    def table_lock(self) -> Iterator[None]:
        """The channel's header and senders' table, to one bus at a time: a POSIX byte lock
        between processes, the module's lock between the buses of this process (POSIX locks
        do not exclude each other within one process)."""
        with _lock:
            fcntl.lockf(self.fd, fcntl.LOCK_EX, 1, _LOCK_AT - 1)
            try:
                yield
            finally:
                fcntl.lockf(self.fd, fcntl.LOCK_UN, 1, _LOCK_AT - 1)

    def generation(self) -> int:
        return _Q.unpack_from(self.mm, _GEN_AT)[0]

    def bump(self) -> None:
        """Tell the readers the sender table changed (under :meth:`table_lock`)."""
        _Q.pack_into(self.mm, _GEN_AT, self.generation() + 1)

    def entry(self, i: int) -> tuple[int, int, int, int, int, int]:
        return _ENTRY.unpack_from(self.mm, _ENTRY_AT + i * _ENTRY.size)

    def set_entry(self, i: int, *fields: int) -> None:
        _ENTRY.pack_into(self.mm, _ENTRY_AT + i * _ENTRY.size, *fields)

    def close(self) -> None:
        """Unmap and close; the last bus on the channel removes its file."""
        with contextlib.suppress(BufferError, ValueError):
            self.mm.close()
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            pass  # another bus is on the channel
        else:
            with contextlib.suppress(OSError):
                if _same_file(self.path, os.fstat(self.fd)):
                    self.path.unlink()
        os.close(self.fd)


def sweep(keep: Path | None = None) -> list[Path]:
    """Remove the channel files no process holds any more (left by a killed run); the paths
    removed. Only files with a channel file's header and size are touched (a file being made
    has neither yet). A file is held while any bus is on it (its shared ``flock``); should one
    be removed between a process's ``open`` and its lock, that process opens it again (the
    retry in :class:`_Channel`)."""
    removed = []
    with _lock:
        held = {ch.key for ch in _channels.values()}
    for path in shm_dir().glob("ehpv-can-*"):
        if path == keep:
            continue
        try:
            st = os.stat(path)
        except OSError:
            continue
        if (st.st_dev, st.st_ino) in held:
            # this process's own: never opened here, because closing any descriptor of a file
            # drops every POSIX lock the process holds on it (its buses' sender entries)
            continue
        try:
            fd = os.open(path, os.O_RDWR)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        try:
            head = os.pread(fd, _HDR.size, 0)
            ours = len(head) == _HDR.size and head.startswith(MAGIC)
            if ours and os.fstat(fd).st_size == FILE_SIZE and _same_file(path, os.fstat(fd)):
                path.unlink()  # a channel file, and nobody's: a killed run's
                removed.append(path)
        except OSError:
            pass
        finally:
            os.close(fd)
    return removed


def _same_file(path: Path, st: os.stat_result) -> bool:
    try:
        now = os.stat(path)
    except FileNotFoundError:
        return False
    return (now.st_dev, now.st_ino) == (st.st_dev, st.st_ino)


class ShmBus(can.BusABC):
    """A python-can bus on an ``ehpv_shm`` channel (module docstring).

    ``channel``: the channel's name (letters, digits, ``_.-``). ``receive_own_messages``: also
    receive what this bus sent (python-can's meaning). ``poll_interval`` [s]: how often a
    blocking :meth:`recv` looks for frames while they come (there is no file descriptor to
    wait on; on a quiet channel the looks thin out to one in 20 intervals).
    """

    def __init__(
        self,
        channel: Any = "ehpv",
        *,
        receive_own_messages: bool = False,
        poll_interval: float = 0.5e-3,
        **kwargs: Any,
    ) -> None:
        kwargs.pop("bitrate", None)  # a shared-memory bus has none; accepted as python-can's
        self.channel_info = f"ehpv_shm channel {channel!r}"
        if not 0.0 < float(poll_interval) <= 0.1:
            raise can.CanInitializationError(
                f"ehpv_shm: poll_interval {poll_interval} s, expected 0 < interval <= 0.1 s"
            )
        try:
            self._ch = _Channel.attach(str(channel))
        except (OSError, ValueError) as exc:
            raise can.CanInitializationError(str(exc)) from None
        self.channel = str(channel)
        self._own = bool(receive_own_messages)
        self.poll_interval = float(poll_interval)
        self._nap = self.poll_interval
        self.lost = 0  # frames overwritten before this bus read them (counted, never silent)
        self._rx: collections.deque[can.Message] = collections.deque()
        self._slot = -1
        self._written = 0
        try:
            self._claim()
        except OSError as exc:
            self._ch.detach()
            raise can.CanInitializationError(str(exc)) from None
        except BaseException:
            self._ch.detach()
            raise
        self._gen = -1
        self._readers: list[list[int]] | None = None  # [entry, next frame, ring offset]
        self._next: dict[int, int] = {}  # entry -> next frame to read
        self._seen: dict[int, int] = {}  # entry -> frames it had written at the last look
        self._scan()
        self._closed = False
        super().__init__(channel=channel, **kwargs)

    # ------------------------------------------------------------------ senders' table
    def _claim(self) -> None:
        ch = self._ch
        with ch.table_lock():
            for i in range(WRITERS):
                if ch.mine >> i & 1:
                    continue  # this process holds it (POSIX locks do not conflict in one)
                try:
                    fcntl.lockf(ch.fd, fcntl.LOCK_EX | fcntl.LOCK_NB, 1, _LOCK_AT + i)
                except OSError:
                    continue
                written, _res, claims, _pid, _act, _ = ch.entry(i)
                ch.set_entry(i, written, 0, claims + 1, os.getpid(), 1, 0)
                ch.bump()
                ch.mine |= 1 << i
                self._slot = i
                self._written = written
                self._ring_at = _RINGS_AT + i * RING * _SLOT.size
                self._entry_at = _ENTRY_AT + i * _ENTRY.size
                return
        raise OSError(errno.EBUSY, f"{ch.path}: all {WRITERS} senders' rings are taken")

    def _release(self) -> None:
        ch, i = self._ch, self._slot
        if i < 0:
            return
        with ch.table_lock():
            written, _res, claims, pid, _act, _ = ch.entry(i)
            ch.set_entry(i, written, 0, claims, pid, 0, 0)
            ch.bump()
            ch.mine &= ~(1 << i)
            fcntl.lockf(ch.fd, fcntl.LOCK_UN, 1, _LOCK_AT + i)
        self._slot = -1

    def _scan(self) -> None:
        """Read the senders' table again (it changed): which rings to read, from which frame.

        Frame numbers run on across the senders that hold one entry one after another, so a
        ring goes on where this bus left it, and a ring it was not reading is read from the
        count it had at this bus's last look: everything written since is from a sender that
        came after this bus opened, even one that has left again. The first look takes every
        ring from now (a bus hears what is sent after it opened)."""
        ch = self._ch
        self._gen = ch.generation()
        first = self._readers is None
        nxt: dict[int, int] = {}
        seen = self._seen
        for i in range(WRITERS):
            written, _res, _claims, _pid, active, _ = ch.entry(i)
            if i != self._slot:  # its own frames: in its queue when asked for (write)
                n = self._next.get(i)
                if n is None:
                    n = written if first else seen.get(i, written)
                if active or n < written:
                    nxt[i] = n
            seen[i] = written
        self._next = nxt
        self._readers = [[i, n, _RINGS_AT + i * RING * _SLOT.size] for i, n in nxt.items()]

    # ------------------------------------------------------------------ frames
    def pack(self, msg: can.Message) -> tuple[int, int, bytes]:
        """The slot fields of ``msg``: id with flags, len, data (``ValueError`` for a frame this
        bus cannot carry)."""
        data = bytes(msg.data)
        n = len(data)
        if n > 8 or msg.is_fd:
            raise ValueError(f"ehpv_shm: classical CAN frames only (len {n}, fd {msg.is_fd})")
        cid = int(msg.arbitration_id)
        if msg.is_extended_id:
            if not 0 <= cid <= 0x1FFFFFFF:
                raise ValueError(f"ehpv_shm: extended id {cid:#x} out of range")
            cid |= CAN_EFF_FLAG
        elif not 0 <= cid <= 0x7FF:
            raise ValueError(f"ehpv_shm: standard id {cid:#x} out of range")
        if msg.is_remote_frame:
            cid |= CAN_RTR_FLAG
        if msg.is_error_frame:
            cid |= CAN_ERR_FLAG
        return cid, n, data

    def write(self, fields: tuple[int, int, bytes], ts: float) -> None:
        """Write one packed frame into this bus's ring stamped ``ts`` [s, ``time.time()``]:
        the instant it is on the bus (never waits: module docstring)."""
        k = self._written
        mm = self._ch.mm
        at = self._ring_at + (k % RING) * _SLOT.size
        _Q.pack_into(mm, at, 0)  # the slot is not a frame while it is written
        cid, n, data = fields
        _SLOT_BODY.pack_into(mm, at + 8, ts, cid, n, data)
        _Q.pack_into(mm, at, k + 1)
        self._written = k = k + 1
        _Q.pack_into(mm, self._entry_at, k)
        if self._own:
            self._rx.append(_message(ts, cid, n, data, self.channel, False))

    def read(
        self, sink: Callable[[can.Message], None], limit: int = 256, channel: str | None = None
    ) -> int:
        """Hand every frame waiting from the other senders (at most ``limit``) to ``sink``,
        in each sender's order, labelled ``channel`` (default: this bus's); how many.
        ``OSError`` once the bus is shut down."""
        if self._closed:
            raise OSError(errno.EBADF, "ehpv_shm: bus is shut down")
        mm = self._ch.mm
        if _Q.unpack_from(mm, _GEN_AT)[0] != self._gen:
            self._scan()
        got = 0
        body = _SLOT_BODY.unpack_from
        seq_at = _Q.unpack_from
        size = _SLOT.size
        chan = self.channel if channel is None else channel
        for r in self._readers:
            i, k, base = r
            while got < limit:
                at = base + (k % RING) * size
                # the number first: most looks find the next slot not yet written; the body
                # is read only for a frame, then the number again (write() zeroes it first, so
                # a slot rewritten meanwhile is not taken: the next look takes its new frame)
                seq = seq_at(mm, at)[0]
                if seq == k + 1:
                    ts, cid, n, data = body(mm, at + 8)
                    if seq_at(mm, at)[0] != seq:
                        break
                    k += 1
                    got += 1
                    sink(_message(ts, cid, n, data, chan, True))
                    continue
                if seq > k + 1:
                    # overwritten before it was read: count what is gone, go on with the
                    # oldest frame still in the ring
                    written = seq_at(mm, _ENTRY_AT + i * _ENTRY.size)[0]
                    oldest = max(written - RING + 1, k + 1)
                    self.lost += oldest - k
                    k = oldest
                    continue
                break  # nothing new (or a slot being written: the next look takes it)
            if k != r[1]:
                r[1] = k
                self._next[i] = k
        return got

    # ------------------------------------------------------------------ python-can
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """python-can's send: the frame stamped now, in this bus's ring."""
        if self._closed:
            raise can.CanOperationError("ehpv_shm: bus is shut down")
        try:
            self.write(self.pack(msg), time.time())
        except ValueError as exc:
            raise can.CanOperationError(str(exc)) from None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        # No descriptor to wait on: look, sleep, look again; the sleep doubles while the
        # channel is quiet, up to 20 poll intervals (an idle logger then costs a few tenths of
        # a percent of a CPU, not a few percent), and is the poll interval again once frames
        # come. The frames keep their senders' stamps, so a later look loses no time.
        if self._closed:
            raise can.CanOperationError("ehpv_shm: bus is shut down")
        end = None if timeout is None else time.monotonic() + timeout
        rx = self._rx
        while True:
            if not rx:
                self.read(rx.append)
            if rx:
                self._nap = self.poll_interval
                return rx.popleft(), False
            nap = self._nap
            self._nap = min(2.0 * nap, 20.0 * self.poll_interval)
            if end is not None:
                left = end - time.monotonic()
                if left <= 0:
                    return None, False
                nap = min(nap, left)
            time.sleep(nap)

    def shutdown(self) -> None:
        """Leave the channel (the last bus on it removes its file)."""
        if getattr(self, "_closed", True):
            return
        self._closed = True
        with contextlib.suppress(OSError, ValueError):
            self._release()
        self._ch.detach()
        super().shutdown()

    def ehpv_wire(self, channel: str | None) -> ShmWire:
        """This bus's direct path for the real-time runner (:func:`dbc.bus.wire.wire_for`)."""
        return ShmWire(self, channel)

    @staticmethod
    def _detect_available_configs() -> list[dict[str, Any]]:
        return []


def _message(ts: float, cid: int, n: int, data: bytes, channel: str, is_rx: bool) -> can.Message:
    ext = bool(cid & CAN_EFF_FLAG)
    return new_message(
        ts,
        cid & (0x1FFFFFFF if ext else 0x7FF),
        ext,
        bytearray(data[:n]),
        channel,
        is_rx,
        bool(cid & CAN_RTR_FLAG),
        bool(cid & CAN_ERR_FLAG),
    )


class ShmWire(Wire):
    """The real-time runner's direct path on an ``ehpv_shm`` bus (:mod:`dbc.bus.wire`): the
    same ring writes and reads without python-can's ``recv`` queue. It has no file descriptor:
    the runner polls it (``polled``)."""

    polled = True

    def __init__(self, bus: ShmBus, channel: str | None) -> None:
        self.bus = bus
        self.channel = channel
        self.own = 0

    def pack(self, msg: can.Message, timestamp: float) -> tuple[int, int, bytes]:
        """The slot fields (the stamp is taken when it is written: :meth:`send`)."""
        return self.bus.pack(msg)

    def send(self, payload: tuple[int, int, bytes]) -> None:
        """Write the frame, stamped now: its instant on the bus, as a kernel stamps a frame it
        receives (the runner packs ahead of the output instant and sends at it)."""
        if self.bus._closed:
            raise OSError(errno.EBADF, "ehpv_shm: bus is shut down")
        self.bus.write(payload, time.time())

    def recv(self, sink: Callable[[can.Message], None], limit: int = 256) -> int:
        rx = self.bus._rx
        chan = self.channel
        n = 0
        while rx and n < limit:  # frames python-can's recv took but did not hand out
            msg = rx.popleft()
            if chan is not None:
                msg.channel = chan
            sink(msg)
            n += 1
        return n + self.bus.read(sink, limit - n, chan)
