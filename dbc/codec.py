"""The run-time codec: SI values <-> CAN frames, PGN lookup, J1939 padding, end-to-end checks.

Each message is precompiled (:mod:`dbc.database`, :mod:`dbc.codegen`) into straight-line
functions of shifts and masks over one Python int (CRC unrolled), so encode + protection +
decode costs a few microseconds per frame instead of a cantools call.
cantools stays the reference: the tests compare this codec against it within one step.

Encode (:meth:`Codec.encode`): SI in; values are converted to the DBC's engineering unit
(:mod:`dbc.units`), rounded to the nearest step and clamped to the signal's DBC [min, max]
(a clamp is counted in :attr:`Codec.clamped`); a missing or ``None`` signal is sent as J1939
"not available" (all ones; largest positive for signed fields); unused bits are 1s. The frame
id carries the sender's source address and, for PDU1 PGNs, the destination address. Messages
with end-to-end protection get the next rolling counter and a CRC-8/SAE-J1850 (see
:mod:`dbc.e2e`).

Decode (:meth:`Codec.decode`) never raises. A frame is looked up by PGN whatever its source
address (and destination, for PDU1) and priority; 11-bit frames by id. Rejected frames return
``None`` and count one reason in :attr:`Codec.rejections`:

``unknown_id``      no message with that PGN / id in the database
``bad_dlc``         DLC differs from the DBC length
``truncated``       fewer data bytes than the DLC claims
``unexpected_sa``   a proprietary PGN from an address other than its DBC transmitter's
``checksum``        CRC-8 mismatch
``counter_repeat``  same counter as the last accepted frame
``counter_jump``    counter advanced by more than the message's max delta (default 3)
``timeout``         no valid frame for longer than the message's timeout (counted once per
                    outage, on the late frame or by :meth:`Codec.check_timeouts`)
``error_frame`` / ``remote_frame`` / ``malformed`` (not a frame at all)

A raw value outside the signal's [min, max] decodes as ``None`` and counts ``out_of_range``;
the frame's other signals are still delivered. Raw J1939/NMEA 2000 "not available" and "error"
codes decode as ``None`` and are not counted.

Destination addresses are not filtered: a PDU1 frame to any address decodes (a steering
controller may sit at another address, and a monitor sees all); the receiving node compares
``Decoded.da`` with its own address (or 0xFF) where it matters.

Guidance System Command (PGN 0xAD00): ISO 11783-7 has no counter or checksum. When both ends
are ehpv the sender puts a counter in byte 7 and the CRC in byte 8 (reserved, 0xFF, in the
standard) and the receiver checks them. A third-party navigation controller leaves bytes 4-8
all 0xFF (or, on some makes, all 0x00): such a frame is accepted without the end-to-end check
and validated by freshness (:meth:`Codec.age` against the 150 ms of ISO 11783-7) and by the
curvature range only; :attr:`Codec.unprotected` counts them. ``Codec(strict_e2e=True)`` rejects
them as ``checksum`` instead. (An ehpv frame whose counter is 15 and CRC happens to be 0xFF
looks like a third-party frame and is accepted the same way: harmless, it is well formed.)
"""

from __future__ import annotations

import math
from collections import Counter

import can

from dbc.bus.wire import new_message
from dbc.codegen import compile_message
from dbc.database import E2E_OPTIONAL, BusDatabase, MessageSpec, load_database
from dbc.errors import ConfigError

_MASKS = tuple((1 << (8 * n)) - 1 for n in range(9))


def payload_bytes(payload: int, length: int) -> bytes:
    """The ``length`` data bytes of a payload packed as an ``int64`` (:func:`dbc.compiled.
    pack_payload`): its low bytes, little-endian (an 8-byte payload may be negative)."""
    return (int(payload) & _MASKS[length]).to_bytes(length, "little")


REJECTION_REASONS = (
    "unknown_id",
    "bad_dlc",
    "truncated",
    "checksum",
    "counter_repeat",
    "counter_jump",
    "out_of_range",
    "unexpected_sa",
    "error_frame",
    "remote_frame",
    "timeout",
    "malformed",
)

_INF = math.inf
_COMPILED: dict[int, tuple] = {}
_EMPTY: dict = {}


def compiled(m: MessageSpec) -> tuple:
    """The generated ``(pack, unpack, crc)`` of ``m``, shared by every codec of its database."""
    fns = _COMPILED.get(id(m))
    if fns is None:
        fns = _COMPILED[id(m)] = (*compile_message(m), m)  # keep m alive with its id
    return fns[0], fns[1], fns[2]


def _with_raw(m: MessageSpec, v: int, raw: dict[str, int]) -> int:
    """``v`` with the named fields of ``m`` set to the given raw values (bits of the field)."""
    by_name = {sg.name: sg for sg in m.signals}
    for name, value in raw.items():
        sg = by_name.get(name)
        if sg is None:
            raise ConfigError(f"message {m.name!r} has no signal {name!r}")
        lo = -(1 << (sg.length - 1)) if sg.signed else 0
        hi = (1 << (sg.length - 1)) - 1 if sg.signed else sg.mask
        if not isinstance(value, int) or not lo <= value <= hi:
            raise ConfigError(
                f"{m.name}.{name}: raw value {value!r}, expected an integer {lo} to {hi}"
            )
        v = (v & ~(sg.mask << sg.start)) | ((value & sg.mask) << sg.start)
    return v


class Decoded:
    """One accepted frame: message name, J1939 addressing, SI signal values, reception time.

    ``pgn``, ``sa`` are None on 11-bit buses; ``da`` is the destination address for PDU1 PGNs,
    0xFF (global) for PDU2, None on 11-bit buses. ``signals`` maps every DBC signal to its SI
    value, or None when not available, error or out of range. ``protected`` is True when the
    frame passed the end-to-end check.
    """

    __slots__ = ("da", "name", "pgn", "protected", "sa", "signals", "t")

    def __init__(self, name, pgn, sa, da, signals, t, protected):
        self.name = name
        self.pgn = pgn
        self.sa = sa
        self.da = da
        self.signals = signals
        self.t = t
        self.protected = protected

    def __getitem__(self, key: str) -> float | None:
        return self.signals[key]

    def __repr__(self) -> str:
        addr = "" if self.sa is None else f" sa=0x{self.sa:02X} da=0x{self.da:02X}"
        return f"Decoded({self.name}{addr} t={self.t} {self.signals})"


class Codec:
    """Encode and decode the frames of one bus for one node.

    ``node`` (a DBC node name, or None for a neutral observer) sets the source address of the
    frames this codec sends when the node transmits that message; otherwise the message's DBC
    source address is used, so one codec can play several tractor ECUs (the plant). ``sa`` and
    ``da`` arguments of :meth:`encode` override both.
    """

    def __init__(
        self,
        db: BusDatabase | str,
        node: str | None = None,
        *,
        strict_e2e: bool = False,
        channel: str | None = None,
    ) -> None:
        if not isinstance(db, BusDatabase):
            db = load_database(db)
        self.db = db
        if node is not None and node not in db.nodes:
            raise ConfigError(
                f"node {node!r} is not in {db.path.name}: expected one of {sorted(db.nodes)}"
            )
        self.node = node
        self.sa = db.nodes.get(node) if node else None
        self.channel = channel or db.name
        self.strict_e2e = strict_e2e
        self.rejections: Counter[str] = Counter()
        self.clamped: Counter[str] = Counter()
        self.unprotected: Counter[str] = Counter()
        self._by_name = {m.name: m for m in db.messages}
        self._ext: dict[int, MessageSpec] = {}
        self._std: dict[int, MessageSpec] = {}
        for m in db.messages:
            (self._ext if m.is_extended else self._std)[m.pgn if m.is_extended else m.frame_id] = m
        self._tx_counter: dict[str, int] = {}
        self._tx_id: dict[str, int] = {}
        self._rx_counter: dict[int, int] = {}  # (index << 9 | sa) -> last accepted counter
        self._last_valid: dict[int, float] = {}  # same key -> time
        self._last_by_name: dict[str, float] = {}
        self._timed_out: set[int] = set()
        self._enc: dict[str, tuple] = {}
        self._unpack: list = []
        self._crc: list = []
        self._cl = [0]
        # per message, what the decode hot path needs, by PGN (29-bit) or id (11-bit)
        self._rx_ext: dict[int, tuple] = {}
        self._rx_std: dict[int, tuple] = {}
        for m in db.messages:
            self._tx_id[m.name] = fid = self._frame_id(m, None, None, None)
            pack, unpack, crc = compiled(m)
            ctr_shift = m.counter.start if crc is not None else 0
            self._enc[m.name] = (
                m, pack, crc, fid, m.is_extended, m.length, ctr_shift, 8 * m.checksum_byte,
            )  # fmt: skip
            self._unpack.append(unpack)
            self._crc.append(crc)
            rx = (
                m, m.index << 9, m.check_sa, m.default_sa, m.length, crc, unpack, ctr_shift,
                m.e2e_mode, m.e2e_mode == E2E_OPTIONAL, m.timeout, m.name, m.pgn,
            )  # fmt: skip
            if m.is_extended:
                self._rx_ext[m.pgn] = rx
            else:
                self._rx_std[m.frame_id] = rx

    # ------------------------------------------------------------------ encode
    def _frame_id(self, m: MessageSpec, sa, da, priority) -> int:
        if not m.is_extended:
            return m.frame_id
        if sa is None:
            sa = self.sa if (self.node is not None and self.node in m.senders) else m.default_sa
        prio = m.priority if priority is None else priority
        fid = (prio & 7) << 26 | m.pgn << 8 | (sa & 0xFF)
        if m.pdu1:
            fid |= ((m.default_da if da is None else da) & 0xFF) << 8
        return fid

    def encode(
        self,
        name: str,
        signals: dict[str, float | None] | None = None,
        t: float = 0.0,
        *,
        sa: int | None = None,
        da: int | None = None,
        priority: int | None = None,
        raw: dict[str, int] | None = None,
    ) -> can.Message:
        """Build the frame of message ``name`` from SI ``signals`` at time ``t`` [s].

        ``raw`` writes integer field values as they are, for the codes outside a signal's
        physical range that J1939-71 5.1.3 reserves (e.g. 62 "error" and 63 "not available" of a
        6-bit field such as ISO 11783-7's exit reason code); each must fit the field's bits.
        """
        e = self._enc.get(name)
        if e is None:
            raise ConfigError(
                f"message {name!r} is not in {self.db.path.name}: expected one of "
                f"{sorted(self._by_name)}"
            )
        m, pack, crc, fid, ext, n, ctr_shift, crc_shift = e
        cl = self._cl
        v = pack(signals or _EMPTY, cl)
        if cl[0]:
            self.clamped[name] += cl[0]
            cl[0] = 0
        if raw:
            v = _with_raw(m, v, raw)
        if crc is not None:
            txc = self._tx_counter
            ctr = (txc.get(name, -1) + 1) & 0xF
            txc[name] = ctr
            v |= ctr << ctr_shift
            v |= crc(v) << crc_shift
        if sa is not None or da is not None or priority is not None:
            fid = self._frame_id(m, sa, da, priority)
        # the same can.Message the constructor makes, its slots set directly (dbc.bus.wire)
        return new_message(t, fid, ext, bytearray(v.to_bytes(n, "little")), self.channel, False)

    def packed(self, name: str, payload: int, counter: int, clamped: int, t: float) -> can.Message:
        """The frame of message ``name`` whose ``payload`` was packed elsewhere by this codec's
        rules (:func:`dbc.compiled.pack_payload`, with the counter :meth:`last_counter` gave it);
        the codec keeps the ``counter`` sent and the ``clamped`` count, as :meth:`encode` does."""
        _, _, crc, fid, ext, n, _, _ = self._enc[name]
        if crc is not None:
            self._tx_counter[name] = counter
        if clamped:
            self.clamped[name] += clamped
        return new_message(t, fid, ext, bytearray(payload_bytes(payload, n)), self.channel, False)

    def last_counter(self, name: str) -> int:
        """The rolling counter last sent in message ``name`` (-1: none yet)."""
        return self._tx_counter.get(name, -1)

    # ------------------------------------------------------------------ decode
    def decode(self, msg: can.Message, t: float | None = None) -> Decoded | None:
        """Decode ``msg`` received at ``t`` [s] (default ``msg.timestamp``); never raises."""
        try:
            return self._decode(msg, msg.timestamp if t is None else t)
        except Exception:  # anything that is not a well-formed frame
            self.rejections["malformed"] += 1
            return None

    def _decode(self, msg: can.Message, t: float) -> Decoded | None:
        rej = self.rejections
        if msg.is_error_frame:
            rej["error_frame"] += 1
            return None
        if msg.is_remote_frame:
            rej["remote_frame"] += 1
            return None
        aid = msg.arbitration_id
        if msg.is_extended_id:
            if (aid >> 16) & 0xFF < 240:
                e = self._rx_ext.get((aid >> 8) & 0x3FF00)
                da = (aid >> 8) & 0xFF
            else:
                e = self._rx_ext.get((aid >> 8) & 0x3FFFF)
                da = 0xFF
            if e is None:
                rej["unknown_id"] += 1
                return None
            m, key, check_sa, default_sa, n, crc, unpack, ctr_shift, e2e, opt, tmo, name, pgn = e
            sa = aid & 0xFF
            if check_sa and sa != default_sa:
                rej["unexpected_sa"] += 1
                return None
            key |= sa
        else:
            e = self._rx_std.get(aid)
            if e is None:
                rej["unknown_id"] += 1
                return None
            m, key, check_sa, default_sa, n, crc, unpack, ctr_shift, e2e, opt, tmo, name, pgn = e
            sa = da = None
            key |= 0x100
        data = msg.data
        if msg.dlc != n:
            rej["bad_dlc"] += 1
            return None
        nd = len(data)
        if nd != n:
            rej["truncated" if nd < n else "bad_dlc"] += 1
            return None
        v = int.from_bytes(data, "little")
        protected = False
        if crc is not None:
            protected = True
            if opt and not self.strict_e2e:
                tail = data[m.unprotected_from :]
                if not tail.strip(b"\xff") or not tail.strip(b"\x00"):
                    protected = False
                    self.unprotected[name] += 1
            if protected:
                if crc(v) != data[m.checksum_byte]:
                    rej["checksum"] += 1
                    return None
                ctr = (v >> ctr_shift) & 0xF
                rxc = self._rx_counter
                last_c = rxc.get(key)
                if last_c is not None:
                    if tmo is not None and t - self._last_valid[key] > tmo:
                        if key not in self._timed_out:
                            rej["timeout"] += 1
                        last_c = None  # re-synchronise after an outage
                    else:
                        delta = (ctr - last_c) & 0xF
                        if delta == 0:
                            rej["counter_repeat"] += 1
                            return None
                        if delta > m.max_delta:
                            rxc[key] = ctr  # the next consecutive frame re-syncs
                            rej["counter_jump"] += 1
                            return None
                rxc[key] = ctr
        if not protected:
            last_t = self._last_valid.get(key)
            if (
                last_t is not None
                and tmo is not None
                and t - last_t > tmo
                and key not in self._timed_out
            ):
                rej["timeout"] += 1
        out = unpack(v, rej)
        if e2e and not protected:
            out["Counter"] = out["Checksum"] = None
        self._last_valid[key] = t
        self._last_by_name[name] = t
        if self._timed_out:
            self._timed_out.discard(key)
        return Decoded(name, pgn, sa, da, out, t, protected)

    # ------------------------------------------------------------------ a decoder elsewhere
    def _std_key(self, name: str) -> int:
        m = self._by_name.get(name)
        e = None if m is None or m.is_extended else self._rx_std.get(m.frame_id)
        if e is None:
            raise ConfigError(f"message {name!r}: not an 11-bit message this codec receives")
        return e[1] | 0x100

    def rx_state(self, name: str) -> tuple[int, float]:
        """The end-to-end state of received 11-bit message ``name``: its last accepted rolling
        counter (-1: none) and the time of its last valid reception (-inf: none); what a
        decoder outside this codec (:mod:`dbc.bus.shm_lane`) goes on from."""
        key = self._std_key(name)
        return self._rx_counter.get(key, -1), self._last_valid.get(key, -_INF)

    def accepted(self, name: str, counter: int, t: float) -> None:
        """Frames of 11-bit message ``name`` were decoded and accepted elsewhere by this codec's
        rules (:mod:`dbc.bus.shm_lane`), the last with rolling ``counter`` at ``t`` [s]: keep the
        state :meth:`decode` would have kept."""
        key = self._std_key(name)
        self._rx_counter[key] = counter
        self._last_valid[key] = t
        self._last_by_name[name] = t
        if self._timed_out:
            self._timed_out.discard(key)

    # ------------------------------------------------------------------ freshness
    def age(self, name: str, t: float) -> float:
        """Seconds since the last valid reception of message ``name`` (inf if never)."""
        last = self._last_by_name.get(name)
        if last is None:
            if name not in self._by_name:
                raise ConfigError(f"message {name!r} is not in {self.db.path.name}")
            return _INF
        return t - last

    def check_timeouts(self, t: float) -> list[str]:
        """Count a ``timeout`` for every received message silent beyond its timeout at ``t``.

        Counted once per outage; returns the names that timed out now. Only messages this
        codec has received at least once are watched (a sender that never spoke is visible
        through :meth:`age`).
        """
        out = []
        for key, last in self._last_valid.items():
            if key in self._timed_out:
                continue
            m = self.db.messages[key >> 9]
            if m.timeout is not None and t - last > m.timeout:
                self._timed_out.add(key)
                self.rejections["timeout"] += 1
                out.append(m.name)
        return out

    def message(self, name: str) -> MessageSpec:
        """The compiled spec of message ``name``."""
        return self.db.message(name)
