"""J1939-81 / ISO 11783-5 network management: the 64-bit NAME and the address claim procedure.

NAME (SAE J1939-81 4.1, ISO 11783-5 4.3), bit 0 = least significant, sent little-endian as the
8 data bytes of the Address Claimed message:

====== ===== ===============================
bits   width field
====== ===== ===============================
0-20   21    identity number
21-31  11    manufacturer code
32-34  3     ECU instance
35-39  5     function instance
40-47  8     function
48     1     reserved (0)
49-55  7     vehicle system
56-59  4     vehicle system instance
60-62  3     industry group (2 = agriculture and forestry)
63     1     arbitrary address capable
====== ===== ===============================

Procedure (J1939-81 4.4-4.5):

- Address Claimed, PGN 60928 (0xEE00), priority 6, to the global address 255, data = NAME.
  A node claims its preferred address before it sends anything else, and starts its normal
  traffic 250 ms after the claim if no contender wins in that time.
- Contention: on an Address Claimed for the same address from another NAME, the numerically
  lower NAME wins. The winner sends its claim again; the loser, if arbitrary address capable,
  claims a free address from the self-configurable range 128-247, otherwise it sends Cannot
  Claim Address (Address Claimed from the null address 254) after a pseudo-random delay of
  0-153 ms (0.6 ms x a random 0-255) and stays silent.
- Request, PGN 59904 (0xEA00), data = the requested PGN (3 bytes LE): a request for Address
  Claimed (to this node or global) is answered with the Address Claimed message, or with Cannot
  Claim when the node has no address.
- Commanded Address, PGN 65240 (0xFED8), 9 bytes by the transport protocol (BAM, or RTS/CTS to
  the node): a NAME and a new address 0-253. The node with that NAME claims the new address as
  above (250 ms before normal traffic, contention by NAME) and gives the old one up; a node
  without an address (after Cannot Claim) may be given one so.

:class:`AddressClaimer` is the state machine, driven by time and received frames, with no bus of
its own; :class:`dbc.address_layer.J1939Layer` puts it, the requests and the transport protocol
in front of everything a node sends.
"""

from __future__ import annotations

import random
from collections.abc import Iterable
from dataclasses import dataclass

import can

from dbc.errors import ConfigError
from dbc.requests import PGN_REQUEST

PGN_ADDRESS_CLAIMED = 0xEE00  # 60928
PGN_COMMANDED_ADDRESS = 0xFED8  # 65240
GLOBAL = 0xFF
NULL = 0xFE  # 254: the "cannot claim" source address
CLAIM_PRIORITY = 6
REQUEST_PRIORITY = 6
CLAIM_WAIT_S = 0.25  # J1939-81: no normal traffic until 250 ms after the claim
CANNOT_CLAIM_DELAY_UNIT_S = 0.0006  # pseudo-random delay = 0.6 ms x rand(0..255)
ARBITRARY_RANGE = range(128, 248)  # self-configurable addresses

_NAME_FIELDS = (  # (field, bit offset, width)
    ("identity_number", 0, 21),
    ("manufacturer_code", 21, 11),
    ("ecu_instance", 32, 3),
    ("function_instance", 35, 5),
    ("function", 40, 8),
    ("reserved", 48, 1),
    ("vehicle_system", 49, 7),
    ("vehicle_system_instance", 56, 4),
    ("industry_group", 60, 3),
    ("arbitrary_address_capable", 63, 1),
)


@dataclass(frozen=True)
class Name:
    """The J1939-81 64-bit NAME (fields and layout in the module docstring)."""

    identity_number: int = 0
    manufacturer_code: int = 0
    ecu_instance: int = 0
    function_instance: int = 0
    function: int = 0
    reserved: int = 0
    vehicle_system: int = 0
    vehicle_system_instance: int = 0
    industry_group: int = 2
    arbitrary_address_capable: int = 0

    def __post_init__(self) -> None:
        for fname, _, width in _NAME_FIELDS:
            v = getattr(self, fname)
            if not isinstance(v, int) or not (0 <= v < (1 << width)):
                raise ConfigError(
                    f"J1939 NAME field {fname} = {v!r}: expected an integer 0..{(1 << width) - 1}"
                )

    @property
    def value(self) -> int:
        """The NAME as a 64-bit unsigned integer (lower value = higher claim priority)."""
        v = 0
        for fname, off, _ in _NAME_FIELDS:
            v |= getattr(self, fname) << off
        return v

    def to_bytes(self) -> bytes:
        """The 8 data bytes of Address Claimed (little-endian)."""
        return self.value.to_bytes(8, "little")

    @classmethod
    def from_value(cls, value: int) -> Name:
        """The NAME of a 64-bit integer."""
        if not 0 <= value < 1 << 64:
            raise ConfigError(f"J1939 NAME {value!r}: expected a 64-bit unsigned integer")
        return cls(**{f: (value >> off) & ((1 << w) - 1) for f, off, w in _NAME_FIELDS})

    @classmethod
    def from_bytes(cls, data: bytes | bytearray) -> Name:
        """The NAME in an Address Claimed message's 8 data bytes."""
        if len(data) != 8:
            raise ConfigError(f"J1939 NAME: {len(data)} bytes, expected 8")
        return cls.from_value(int.from_bytes(bytes(data), "little"))

    @classmethod
    def for_steering_controller(cls, identity_number: int = 0x1E4F, instance: int = 0) -> Name:
        """The simulated steering controller's NAME: industry group 2 (agriculture and
        forestry), vehicle system 1 (tractor), function 130 (a code of the industry-group
        specific range 128-253), not arbitrary address capable (its address 0x13 is fixed, as
        on the tractors it imitates), manufacturer code 0 (nobody's product)."""
        return cls(
            identity_number=identity_number,
            manufacturer_code=0,
            ecu_instance=instance,
            function_instance=0,
            function=130,
            vehicle_system=1,  # tractor
            industry_group=2,
            arbitrary_address_capable=0,
        )

    def __str__(self) -> str:
        return f"0x{self.value:016X}"


def claim_frame(name: Name, sa: int, t: float = 0.0) -> can.Message:
    """Address Claimed (or Cannot Claim with ``sa`` = 254) from ``sa`` to the global address."""
    aid = (CLAIM_PRIORITY << 26) | (PGN_ADDRESS_CLAIMED << 8) | (GLOBAL << 8) | sa
    return can.Message(
        timestamp=t,
        arbitration_id=aid,
        is_extended_id=True,
        data=name.to_bytes(),
        channel="tractor",
    )


def request_frame(pgn: int, sa: int, da: int = GLOBAL, t: float = 0.0) -> can.Message:
    """Request (PGN 59904) for ``pgn`` from ``sa`` to ``da``."""
    aid = (REQUEST_PRIORITY << 26) | (PGN_REQUEST << 8) | (da << 8) | sa
    return can.Message(
        timestamp=t,
        arbitration_id=aid,
        is_extended_id=True,
        data=pgn.to_bytes(3, "little"),
        channel="tractor",
    )


def pdu1_head(msg: can.Message) -> tuple[int, int, int] | None:
    """(PGN with PS cleared, destination, source) of a J1939 PDU1 frame, else None."""
    if not msg.is_extended_id:
        return None
    aid = msg.arbitration_id
    pf = (aid >> 16) & 0xFF
    if pf >= 240:
        return None
    return ((aid >> 8) & 0x3FF00), (aid >> 8) & 0xFF, aid & 0xFF


class AddressClaimer:
    """One node's address-claim state machine (see the module docstring).

    States: ``"idle"`` (nothing sent), ``"claiming"`` (claim sent, waiting 250 ms),
    ``"claimed"``, ``"cannot_claim"``. Every method returns the frames to send now.
    """

    def __init__(
        self,
        name: Name,
        preferred: int,
        *,
        wait_s: float = CLAIM_WAIT_S,
        seed: int | None = None,
        arbitrary_range: Iterable[int] = ARBITRARY_RANGE,
    ) -> None:
        if not 0 <= preferred <= 253:
            raise ConfigError(f"preferred source address {preferred}: expected 0..253")
        self.name = name
        self.preferred = preferred
        self.wait_s = wait_s
        # J1939-81: the Cannot Claim delay is pseudo-random; seeded from the NAME, two
        # contenders that lose together send their Cannot Claim at different times.
        self._rng = random.Random(name.value if seed is None else seed)
        self._range = list(arbitrary_range)
        self.state = "idle"
        self.address = NULL
        self._candidate = preferred
        self._claimed_at = 0.0
        self._cannot_at: float | None = None
        self.others: dict[int, int] = {}  # address -> NAME value of other claimants
        self.log: list[tuple[float, str, int]] = []

    # ------------------------------------------------------------------ queries
    def may_transmit(self, t: float) -> bool:
        """True once the claim has stood for ``wait_s`` without a winning contender."""
        return self.state == "claimed" or (
            self.state == "claiming" and t >= self._claimed_at + self.wait_s
        )

    # ------------------------------------------------------------------ events
    def start(self, t: float) -> list[can.Message]:
        """Claim the preferred address."""
        return self._claim(self.preferred, t)

    def assume(self, t: float) -> None:
        """Hold the preferred address without claiming it (a node on a simulation bus that
        does no network management, as every node of the virtual-time co-simulation)."""
        self.state = "claimed"
        self.address = self.preferred
        self._candidate = self.preferred
        self._claimed_at = t
        self.log.append((t, "assumed", self.preferred))

    def command(self, sa: int, t: float) -> list[can.Message]:
        """Commanded Address: claim ``sa`` (0..253) instead of the address held (J1939-81)."""
        if not 0 <= sa <= 253:
            raise ValueError(f"commanded address {sa}: expected 0..253")
        self._cannot_at = None
        self.log.append((t, "commanded", sa))
        return self._claim(sa, t)

    def _claim(self, sa: int, t: float) -> list[can.Message]:
        self.state = "claiming"
        self._candidate = sa
        self.address = sa
        self._claimed_at = t
        self.log.append((t, "claim", sa))
        return [claim_frame(self.name, sa, t)]

    def poll(self, t: float) -> list[can.Message]:
        """Advance the timers to ``t``."""
        if self.state == "claiming" and t >= self._claimed_at + self.wait_s:
            self.state = "claimed"
            self.log.append((t, "claimed", self.address))
        if self._cannot_at is not None and t >= self._cannot_at:
            self._cannot_at = None
            self.log.append((t, "cannot_claim", NULL))
            return [claim_frame(self.name, NULL, t)]
        return []

    def receive(self, msg: can.Message, t: float) -> list[can.Message]:
        """Handle Address Claimed and Request frames from other nodes; never raises."""
        try:
            return self._receive(msg, t)
        except Exception:
            return []

    def _receive(self, msg: can.Message, t: float) -> list[can.Message]:
        head = pdu1_head(msg)
        if head is None:
            return []
        pgn, da, sa = head
        if pgn == PGN_REQUEST and len(msg.data) >= 3:
            requested = int.from_bytes(bytes(msg.data[:3]), "little")
            if requested != PGN_ADDRESS_CLAIMED:
                return []
            if da not in (GLOBAL, self.address) or self.state == "idle":
                return []
            if self.state == "cannot_claim":
                return [claim_frame(self.name, NULL, t)]
            return [claim_frame(self.name, self.address, t)]
        if pgn != PGN_ADDRESS_CLAIMED or len(msg.data) != 8:
            return []
        other = int.from_bytes(bytes(msg.data), "little")
        if sa == NULL:
            return []
        if other == self.name.value:
            return []  # our own claim looped back
        self.others[sa] = other
        if self.state not in ("claiming", "claimed") or sa != self.address:
            return []
        if self.name.value < other:
            # We win: defend the address by claiming it again.
            self.log.append((t, "defend", sa))
            return [claim_frame(self.name, sa, t)]
        return self._lose(t)

    def _lose(self, t: float) -> list[can.Message]:
        self.log.append((t, "lost", self.address))
        if self.name.arbitrary_address_capable:
            for sa in self._range:
                if sa not in self.others and sa != self.address:
                    return self._claim(sa, t)
        self.state = "cannot_claim"
        self.address = NULL
        self._cannot_at = t + self._rng.randint(0, 255) * CANNOT_CLAIM_DELAY_UNIT_S
        return self.poll(t)

    # ------------------------------------------------------------------ on a bus
    def claim_on_bus(self, bus: can.BusABC, timeout: float = 1.0) -> AddressClaimer:
        """Claim on a python-can bus, blocking until claimed or cannot-claim (or ``timeout``)."""
        import time

        t0 = time.monotonic()
        for m in self.start(0.0):
            bus.send(m)
        while True:
            t = time.monotonic() - t0
            for m in self.poll(t):
                bus.send(m)
            if self.state in ("claimed", "cannot_claim") or t > timeout:
                return self
            msg = bus.recv(timeout=0.01)
            if msg is not None:
                for m in self.receive(msg, time.monotonic() - t0):
                    bus.send(m)
