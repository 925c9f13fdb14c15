"""Frames on a real-time bus's socket without python-can's per-frame work: the 1 kHz hot path.

python-can's ``bus.recv`` costs about 30 us a frame on a slow machine (a ``select``, the socket
call, for udp_multicast a msgpack map turned into keyword arguments, ``Message(check=True)``),
``bus.send`` about as much again before the system call. A 1 kHz node receiving three and
sending two frames a step then spends a quarter of its period there. A :class:`Wire` reads and
writes the bus's own socket directly, in the same format, so every other program on the bus
(python-can tools, ``candump``, ``ehpv monitor``) sees exactly what it saw before:

- ``udp_multicast`` (:class:`UdpWire`): python-can's datagram is a msgpack map of the
  :class:`can.Message` fields (``can.interfaces.udp_multicast.utils.pack_message``). Sending
  packs it from a precomputed template with :mod:`struct` (msgpack allows any integer width,
  so the map decodes with ``msgpack.unpackb`` to the same values); receiving parses datagrams of
  that template layout with one :mod:`struct` unpack and anything else (another program's
  python-can) with ``msgpack.unpackb``. The kernel's ``SO_TIMESTAMPNS`` stamp is the reception
  time, as in python-can. Multicast loops every datagram back to its sender's own socket too,
  where python-can would deliver it: the wire sends from a socket of its own (an ephemeral
  source port) and attaches a classic BPF socket filter (``SO_ATTACH_FILTER``: UDP source port
  equal to that port -> drop) to the receiving socket, so the kernel drops its own datagrams
  before they are queued. Where the filter cannot be attached, it recognises them by their
  bytes (each carries its send time) and drops them before parsing (``own`` counts them).
- ``socketcan`` (:class:`SocketcanWire`): Linux ``struct can_frame`` (``<linux/can.h>``: 32-bit
  ``can_id`` with the EFF/RTR/ERR flags, ``len``, three pad bytes, 8 data bytes) read with
  ``recvmsg`` and its ``SO_TIMESTAMPNS`` stamp, written with ``send``.

Received frames are :class:`can.Message` objects with the same slots the constructor sets
(:func:`new_message`), so nodes see no difference. :func:`wire_for` gives the wire of a bus, or
None where the fast path does not apply (another interface, software receive filters set):
python-can's own ``recv``/``send`` then stay in use.
"""

from __future__ import annotations

import contextlib
import ctypes
import select
import socket
import struct
from collections.abc import Callable

import can

_Message = can.Message
_new = object.__new__
_TS = struct.Struct("@ll")  # struct timespec of SO_TIMESTAMPNS
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_ANC = socket.CMSG_SPACE(_TS.size) if hasattr(socket, "CMSG_SPACE") else 0
SO_ATTACH_FILTER = getattr(socket, "SO_ATTACH_FILTER", 26)
_BPF_INSN = struct.Struct("HBBI")  # struct sock_filter: code, jt, jf, k
RX_BATCH = 256  # frames read per call at most: a babbling bus cannot starve the loop


def new_message(
    timestamp: float,
    arbitration_id: int,
    is_extended_id: bool,
    data: bytearray,
    channel: str | None,
    is_rx: bool,
    is_remote_frame: bool = False,
    is_error_frame: bool = False,
) -> can.Message:
    """The :class:`can.Message` the constructor makes for a classical data frame (``dlc`` =
    ``len(data)``, no FD flags), its slots set directly: a third of the constructor's cost."""
    msg = _new(_Message)
    msg.timestamp = timestamp
    msg.arbitration_id = arbitration_id
    msg.is_extended_id = is_extended_id
    msg.is_remote_frame = is_remote_frame
    msg.is_error_frame = is_error_frame
    msg.channel = channel
    msg.is_fd = False
    msg.is_rx = is_rx
    msg.bitrate_switch = False
    msg.error_state_indicator = False
    msg.data = data
    msg.dlc = len(data)
    return msg


def _stamp(anc: list) -> float | None:
    for level, kind, data in anc:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= _TS.size:
            s, ns = _TS.unpack_from(data)
            return s + ns * 1e-9
    return None


class Wire:
    """Direct socket I/O for one bus: ``pack`` a frame, ``send`` it, ``recv`` what is there."""

    channel: str | None

    def pack(self, msg: can.Message, timestamp: float) -> bytes:
        """The bytes that go on the socket for ``msg`` stamped ``timestamp`` [s]."""
        raise NotImplementedError

    def send(self, payload: bytes) -> None:
        """Hand ``payload`` (from :meth:`pack`) to the kernel; raises ``OSError`` on failure."""
        raise NotImplementedError

    def recv(self, sink: Callable[[can.Message], None], limit: int = RX_BATCH) -> int:
        """Hand every frame waiting on the socket (at most ``limit``) to ``sink``; how many.

        Call it when the socket is readable (``select``): it reads one datagram, then asks
        ``poll`` whether another waits before reading again, because a read that finds nothing
        raises ``BlockingIOError``, three times the cost of the ``poll`` in Python."""
        raise NotImplementedError

    def _watch(self, sock: socket.socket) -> None:
        self._poller = select.poll()
        self._poller.register(sock.fileno(), select.POLLIN)


# ---------------------------------------------------------------------------- udp_multicast
def _mp_str(s: str) -> bytes:
    b = s.encode("utf-8")
    if len(b) < 32:
        return bytes([0xA0 | len(b)]) + b
    if len(b) < 256:
        return b"\xd9" + bytes([len(b)]) + b
    return b"\xda" + struct.pack(">H", len(b)) + b


_FALSE, _TRUE = b"\xc2", b"\xc3"


class UdpWire(Wire):
    """python-can's udp_multicast datagrams (see the module docstring) on the bus's socket."""

    def __init__(self, bus: can.BusABC, channel: str | None) -> None:
        mc = bus._multicast  # python-can's GeneralPurposeUdpMulticastBus
        self.sock: socket.socket = mc._socket
        self.dest = mc._send_destination
        self.channel = channel
        self.timestamped = bool(getattr(mc, "timestamp_nanosecond", False))
        self.sock.setblocking(False)
        self._watch(self.sock)
        self.own = 0  # own datagrams looped back and dropped here (not by the kernel's filter)
        self._sent: dict[bytes, None] | None = {}  # the last datagrams sent, oldest first
        self.tx = self.sock
        if getattr(mc, "ip_version", 4) == 4:
            self._own_socket(mc)
        ch = _mp_str(channel) if channel is not None else b"\xc0"
        # python-can's map (pack_message), fields in its order; the timestamp a float 64, the
        # identifier a uint 32 and the data a bin 8: the three parts that change per frame.
        self._head = b"\x8b" + _mp_str("timestamp") + b"\xcb"
        self._mid = _mp_str("arbitration_id") + b"\xce"
        self._tail = b"".join(
            _mp_str(k) + _FALSE for k in ("is_fd", "bitrate_switch", "error_state_indicator")
        )
        self._layouts: dict[tuple[bool, int], tuple[struct.Struct, bytes]] = {}
        self._parse: dict[tuple[int, int], tuple[struct.Struct, bytes, bool]] = {}
        # the is_extended_id value byte: after the timestamp, the identifier and that key
        self._ext_at = len(self._head) + 8 + len(self._mid) + 4 + len(_mp_str("is_extended_id"))
        for ext in (False, True):
            for n in range(9):
                rest = (
                    _mp_str("is_extended_id")
                    + (_TRUE if ext else _FALSE)
                    + _mp_str("is_remote_frame")
                    + _FALSE
                    + _mp_str("is_error_frame")
                    + _FALSE
                    + _mp_str("channel")
                    + ch
                    + _mp_str("dlc")
                    + bytes([n])
                    + _mp_str("data")
                    + b"\xc4"
                    + bytes([n])
                )
                fmt = f">{len(self._head)}sd{len(self._mid)}sI{len(rest)}s{n}s{len(self._tail)}s"
                st = struct.Struct(fmt)
                self._layouts[(ext, n)] = (st, rest)
                self._parse[(st.size, 0xC3 if ext else 0xC2)] = (st, rest, ext)

    def pack(self, msg: can.Message, timestamp: float) -> bytes:
        data = msg.data
        n = len(data)
        ext = bool(msg.is_extended_id)
        lay = self._layouts.get((ext, n))
        if lay is None or msg.is_remote_frame or msg.is_error_frame or msg.channel != self.channel:
            from can.interfaces.udp_multicast.utils import pack_message

            from dbc.bus.virtual_time import restamped

            return pack_message(restamped(msg, timestamp, msg.channel, is_rx=False))
        st, rest = lay
        return st.pack(self._head, timestamp, self._mid, msg.arbitration_id, rest, data, self._tail)

    def _own_socket(self, mc: object) -> None:
        """Send from a socket of its own and have the kernel drop what it sends (BPF)."""
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            ip = socket.IPPROTO_IP
            tx.setsockopt(ip, socket.IP_MULTICAST_TTL, int(getattr(mc, "hop_limit", 1)))
            tx.setsockopt(
                ip, socket.IP_MULTICAST_IF, self.sock.getsockopt(ip, socket.IP_MULTICAST_IF, 4)
            )
            tx.bind(("", 0))
            port = tx.getsockname()[1]
            # ldh [0] (UDP source port); jeq #port -> ret 0 (drop), else ret 0x40000 (keep)
            code = ((0x28, 0, 0, 0), (0x15, 0, 1, port), (0x06, 0, 0, 0), (0x06, 0, 0, 0x40000))
            self._bpf = ctypes.create_string_buffer(b"".join(_BPF_INSN.pack(*c) for c in code))
            prog = struct.pack("HL", len(code), ctypes.addressof(self._bpf))
            self.sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, prog)
        except (OSError, struct.error):
            tx.close()
            return
        tx.setblocking(False)
        self.tx = tx
        self._sent = None  # the kernel drops our own datagrams now

    def send(self, payload: bytes) -> None:
        sent = self._sent
        if sent is not None:
            sent[payload] = None
            if len(sent) > 256:  # a datagram comes back within microseconds; keep a few
                del sent[next(iter(sent))]
        self.tx.sendto(payload, self.dest)

    def recv(self, sink: Callable[[can.Message], None], limit: int = RX_BATCH) -> int:
        sock = self.sock
        parse = self._parse
        head = self._head
        at = self._ext_at
        more = self._poller.poll
        own = self._sent
        n = 0
        while n < limit:
            if n and not more(0):
                break
            try:
                raw, anc, _flags, _addr = sock.recvmsg(4096, _ANC)
            except (BlockingIOError, InterruptedError):
                break
            n += 1
            if own is not None and raw in own:
                del own[raw]
                self.own += 1
                continue
            ts = _stamp(anc) if anc else None
            size = len(raw)
            p = parse.get((size, raw[at])) if size > at else None
            msg = None
            if p is not None and raw.startswith(head):
                st, rest, ext = p
                _, t_sent, _, aid, r, data, _ = st.unpack(raw)
                if r == rest:
                    msg = new_message(
                        t_sent if ts is None else ts, aid, ext, bytearray(data), self.channel, True
                    )
            if msg is None:
                msg = _unpack_foreign(raw, ts)
            if msg is not None:
                sink(msg)
        return n


def _unpack_foreign(raw: bytes, ts: float | None) -> can.Message | None:
    """A datagram of another layout (another program's python-can): msgpack, as python-can."""
    from can.interfaces.udp_multicast.utils import unpack_message

    try:
        msg = unpack_message(raw, check=True)
    except Exception:
        return None  # not a frame: python-can would raise; the loop goes on
    if ts is not None:
        msg.timestamp = ts
    msg.is_rx = True
    return msg


# ---------------------------------------------------------------------------- socketcan
CAN_FRAME = struct.Struct("=IB3x8s")  # struct can_frame (classical CAN), 16 bytes
CAN_EFF_FLAG, CAN_RTR_FLAG, CAN_ERR_FLAG = 0x80000000, 0x40000000, 0x20000000


class SocketcanWire(Wire):
    """Linux SocketCAN raw frames (``struct can_frame``) on python-can's socket."""

    def __init__(self, bus: can.BusABC, channel: str | None) -> None:
        self.sock: socket.socket = bus.socket
        self.channel = channel
        self.sock.setblocking(False)
        self._watch(self.sock)

    def pack(self, msg: can.Message, timestamp: float) -> bytes:
        cid = msg.arbitration_id
        if msg.is_extended_id:
            cid |= CAN_EFF_FLAG
        if msg.is_remote_frame:
            cid |= CAN_RTR_FLAG
        data = bytes(msg.data)
        return CAN_FRAME.pack(cid, len(data), data)

    def send(self, payload: bytes) -> None:
        self.sock.send(payload)

    def recv(self, sink: Callable[[can.Message], None], limit: int = RX_BATCH) -> int:
        sock = self.sock
        more = self._poller.poll
        n = 0
        while n < limit:
            if n and not more(0):
                break
            try:
                cf, anc, flags, _addr = sock.recvmsg(72, _ANC)  # CANFD_MTU
            except (BlockingIOError, InterruptedError):
                break
            n += 1
            if len(cf) != CAN_FRAME.size:
                continue  # a CAN FD frame: not on these buses
            cid, dlc, data = CAN_FRAME.unpack(cf)
            ts = _stamp(anc)
            ext = bool(cid & CAN_EFF_FLAG)
            msg = new_message(
                ts if ts is not None else 0.0,
                cid & (0x1FFFFFFF if ext else 0x7FF),
                ext,
                bytearray(data[: min(dlc, 8)]),
                self.channel,
                not (flags & socket.MSG_CONFIRM),  # sent on this very socket: not received
                bool(cid & CAN_RTR_FLAG),
                bool(cid & CAN_ERR_FLAG),
            )
            msg.dlc = dlc
            sink(msg)
        return n


def keep_on_host(bus: can.BusABC) -> bool:
    """Confine a python-can udp_multicast bus to this host and to its own group.

    ``IP_MULTICAST_IF`` 127.0.0.1: its datagrams go through the loopback interface only, so
    every process of this host still receives them (whatever interface it joined the group on)
    but they no longer go out on the network, where each costs a device transmission (about
    20 us on a virtual machine) and reaches other hosts' runs. ``IP_MULTICAST_ALL`` 0: the
    socket receives only the group it joined, not every group joined on its port by any socket
    of the host (Linux's default); it joins the group on the loopback interface too, where this
    host's datagrams now arrive. True when set; IPv6 groups are left alone.
    """
    mc = getattr(bus, "_multicast", None)
    sock = getattr(mc, "_socket", None)
    if sock is None or getattr(mc, "ip_version", 4) != 4:
        return False
    try:
        lo = socket.inet_aton("127.0.0.1")
        with contextlib.suppress(OSError):  # EADDRINUSE: the group's interface was lo already
            sock.setsockopt(
                socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, socket.inet_aton(mc.group) + lo
            )
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, lo)
        sock.setsockopt(socket.IPPROTO_IP, getattr(socket, "IP_MULTICAST_ALL", 49), 0)
    except OSError:
        return False
    return True


def wire_for(bus: can.BusABC, channel: str | None) -> Wire | None:
    """The direct wire of a python-can ``bus`` (udp_multicast, socketcan or ehpv_shm without
    software filters), or None: the caller then uses ``bus.recv`` / ``bus.send``."""
    if getattr(bus, "_filters", None):
        return None  # python-can filters in software: keep its recv
    cls = type(bus).__name__
    try:
        if cls == "UdpMulticastBus" and hasattr(bus, "_multicast"):
            return UdpWire(bus, channel)
        if cls == "SocketcanBus" and isinstance(getattr(bus, "socket", None), socket.socket):
            return SocketcanWire(bus, channel)
        make = getattr(bus, "ehpv_wire", None)  # a bus that brings its own (dbc.bus.shm)
        if callable(make):
            return make(channel)
    except (AttributeError, OSError, struct.error):
        return None
    return None
