"""The plant as a CAN node: the tractor's steering hydraulics, sensors and vehicle behind frames.

:class:`PlantNode` is every ECU on the plant side of the two buses:

steering_io bus (1 Mbit/s, 11-bit), as the valve I/O and the DAQ:
- receives ``SolenoidDrive`` (1 ms) and ``CutoffCommand`` (10 ms) from the firmware;
- sends ``LVDT`` (1 ms) and, as the DAQ when ``daq_frames`` is on, ``DAQ_Hydraulics`` (1 ms)
  and ``DAQ_Status`` (100 ms). The DAQ frames are an observer's, not part of the loop, and a
  quarter of the 1 kHz traffic: off by default in virtual time (the trace records the same
  channels), on for bus logs and real-time HIL.

tractor bus (250 kbit/s, J1939), as the ECUs of a tractor:
- ``WheelAngleLeft`` / ``WheelAngleRight`` (10 ms), ``VDC2`` column SASA (10 ms), ``EEC1``
  (10 ms), ``WBSD`` (100 ms), ``CutoffState`` (100 ms), ``GNSSPositionRapid`` (100 ms),
  ``GNSSCogSogRapid`` (250 ms).

The cycles are the DBC's and the phases those of :mod:`dbc.schedule` (the 10 ms sensors at
1, 6, 3 and 8 ms of their period, as unsynchronised ECUs send); :data:`SENT` is the order of the
frames within a step.

Every millisecond it applies the latest valid commands (a command whose end-to-end check fails is
ignored, as the valve I/O would), advances :class:`plant.model.Plant` by the elapsed time, moves
the :class:`plant.vehicle.Vehicle` with the plant's front-axle angle, and sends what is due.
Sensor readings follow the channels of :class:`plant.sensors.Sensors` (noise sigma, resolution,
sample rate), with the noise drawn in blocks from the node's own seeded generator.

It records a trace of true and measured channels at 1 kHz (or every ``decimation``-th step) as
packed float64 rows: :meth:`trace` returns it as ``dict[str, np.ndarray]`` in SI units.

Faults on the plant side are switched on and off by :meth:`set_fault` (the co-simulation does it
by schedule): operator steering-wheel rate, a wheel-angle sensor offset, an LVDT reading forced
out of range, a jammed spool (solenoid drive stuck), a frozen rolling counter on one message.
"""

from __future__ import annotations

import math
import struct
from typing import Any, NamedTuple

import can
import numpy as np

from dbc import Codec, load_database
from dbc.compiled import pack_spec
from dbc.errors import ConfigError, DivergenceError
from dbc.schedule import timetable
from plant import node_step as ns
from plant.gnss import GnssReceiver
from plant.layout import LOOP, VECTOR_NAMES
from plant.node_step import SOURCES, TRACE_CHANNELS, millisecond
from plant.solve.batch import divergence_message
from plant.vehicle import Vehicle

_PROP_A = 0xEF00  # J1939 Proprietary A PGN: EHPV_SpoolSetpoint
_COL = {name: i for i, name in enumerate(TRACE_CHANNELS)}
_ROW = struct.Struct(f"<{len(TRACE_CHANNELS)}d")  # one trace row, little-endian float64
# the sensor a compiled millisecond reads besides the LVDT, by kind (PlantNode._fast_setup)
_KINDS = (None, "left", "right", "sasa")
_CMD = struct.Struct("<3d")  # one command change: t, drive, cutoff open (1.0 / 0.0)
# The trace's rows go into blocks allocated ahead, never grown: growing one buffer reallocates
# and copies all of it, and in a process under mlockall faults in and locks every new page at
# once (a real-time run's plant step at 8.69 s took 6.8 ms so, 3.2 ms at 3.8 s: beyond the
# firmware's 5 ms LVDT timeout). The first block holds the declared duration (up to
# TRACE_FIRST_S), each later one TRACE_BLOCK_S: one allocation a second past it.
TRACE_FIRST_S = 300.0
TRACE_BLOCK_S = 1.0


class RowBlocks:
    """Packed rows of one ``struct`` layout in blocks allocated ahead, never grown (the
    notes above): ``first`` rows in the first block, ``more`` in each later one. On this
    kind of virtual machine a fresh page costs 3 to 4 us to fault in, and now and then
    milliseconds (``docs/realtime.md``): memory that grows inside a real-time step is a stall.
    """

    __slots__ = ("_block", "_blocks", "_i", "_more", "_rows", "_size", "_spare")

    def __init__(self, row: struct.Struct, first: int, more: int) -> None:
        self._size = row.size
        self._rows = max(1, int(first))
        self._more = max(1, int(more))
        self._block = bytearray(self._size * self._rows)
        self._blocks = [self._block]
        self._i = 0  # next row in the current block
        self._spare: bytearray | None = None  # the next block, made ahead (make_spare)

    def slot(self) -> tuple[bytearray, int]:
        """The block and byte offset of the next row (``struct.pack_into`` writes it)."""
        i = self._i
        if i >= self._rows:  # a new block, the filled ones stay as they are
            self._rows = self._more
            spare = self._spare
            self._block = spare if spare is not None else bytearray(self._size * self._rows)
            self._spare = None
            self._blocks.append(self._block)
            i = 0
        self._i = i + 1
        return self._block, i * self._size

    @property
    def wants_spare(self) -> bool:
        """Half a later block's rows or fewer are left and the next block is not made yet."""
        return self._spare is None and self._rows - self._i <= self._more // 2

    def make_spare(self) -> None:
        """Make the next block now (outside a step: :meth:`PlantNode.idle`)."""
        if self._spare is None:
            self._spare = bytearray(self._size * self._more)

    @property
    def blocks(self) -> int:
        """Blocks allocated so far."""
        return len(self._blocks)

    def packed(self) -> bytes:
        """Every row written, in order, as one bytes object."""
        return b"".join([*self._blocks[:-1], self._block[: self._i * self._size]])


# What the node sends, in the order of its frames within a step; when: dbc.schedule.
SENT = (
    "LVDT",
    "DAQ_Hydraulics",
    "WheelAngleLeft",
    "WheelAngleRight",
    "VDC2",
    "EEC1",
    "WBSD",
    "CutoffState",
    "DAQ_Status",
    "GNSSPositionRapid",
    "GNSSCogSogRapid",
)
_DAQ = ("DAQ_Hydraulics", "DAQ_Status")  # sent only with daq_frames
_GNSS = ("GNSSPositionRapid", "GNSSCogSogRapid")  # sent only with a GNSS receiver


#: Normal numbers a block of :class:`_Gauss`: small, because a block is drawn inside a step
#: (4096 cost 95 us at once here, a 0.25 ms plant step every 3.15 s; 256 cost 7 us). The
#: sequence does not depend on it: ``standard_normal(n)`` draws one number after another.
GAUSS_BLOCK = 256


class _Gauss:
    """Standard normal numbers drawn in blocks of ``GAUSS_BLOCK`` from ``default_rng(seed)``
    (one draw per call costs about 1 us; a block draw about 26 ns per number)."""

    __slots__ = ("_arr", "_buf", "_i", "_rng")

    def __init__(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)
        self._arr = np.zeros(0)  # the block as an array, for the compiled step (node_step)
        self._buf: list[float] = []
        self._i = 0

    def __call__(self) -> float:
        i = self._i
        if i >= len(self._buf):
            self._refill()
            i = 0
        self._i = i + 1
        return self._buf[i]

    def _refill(self) -> None:
        self._arr = self._rng.standard_normal(GAUSS_BLOCK)
        self._buf = self._arr.tolist()
        self._i = 0

    def room(self) -> int:
        """Numbers left in the current block (0: the next one draws a new block)."""
        return len(self._buf) - self._i

    def block(self) -> tuple[np.ndarray, int]:
        """The current block and the index of its next number, with one left at least (a
        block drawn ahead of its first use is the same sequence: the generator is this
        object's alone)."""
        if self._i >= len(self._buf):
            self._refill()
        return self._arr, self._i


def read_channel(ch: Any, true: float, t: float, gauss: _Gauss) -> float:
    """One sample of a ``plant.sensors`` channel (its noise sigma, resolution and rate): the
    same sample-and-hold rule as ``_Channel.read``, Gaussian noise, round-half-even to the
    resolution, with Python scalar arithmetic and block-drawn noise (about 10x cheaper per call,
    which matters at five channels x 1 kHz)."""
    if t + 1e-12 >= ch.t_next:
        v = true + ch.noise * gauss() if ch.noise > 0.0 else true
        r = ch.resolution
        ch.value = float(round(v / r) * r) if r > 0.0 else float(v)
        nxt = (ch.t_next if ch.t_next != -math.inf else t) + ch.period
        ch.t_next = nxt if nxt > t else t + ch.period
    return ch.value


# The plant outputs the node uses, as one list in this order: Plant.output_vector()'s, the
# compiled model's first outputs (plant.layout.OUTPUT_NAMES) and the steering-wheel angle.
VECTOR = VECTOR_NAMES
# its slots read on every step, bound once by name (a global int costs less than a field)
SPOOL, P_A, P_B, Q_A, Q_B = (
    LOOP.spool_position,
    LOOP.pressure_a,
    LOOP.pressure_b,
    LOOP.flow_a,
    LOOP.flow_b,
)
X_CYL, V_CYL, DELTA, LEFT, RIGHT = (
    LOOP.cylinder_position,
    LOOP.cylinder_velocity,
    LOOP.front_axle_angle,
    LOOP.wheel_angle_left,
    LOOP.wheel_angle_right,
)
POWER, Q_CF, SWA = LOOP.hydraulic_power, LOOP.control_flow, LOOP.steering_wheel_angle


def output_vector(plant: Any) -> Any:
    """A function ``() -> list[float]`` of the plant outputs in :data:`VECTOR` order.

    :meth:`plant.model.Plant.output_vector` when the plant offers it in this order (the same
    values as ``plant.outputs()``, without the dict), else ``plant.outputs()`` by name.
    """
    if tuple(getattr(plant, "VECTOR_NAMES", ())) == VECTOR and hasattr(plant, "output_vector"):
        return plant.output_vector
    outputs = plant.outputs

    def by_name() -> list[float]:
        o = outputs()
        return [o.get(n, math.nan) for n in VECTOR]

    return by_name


#: What the plant's frames made of its sensors' readings carry, signal by signal: a name of
#: :data:`plant.node_step.SOURCES` (:meth:`PlantNode._source_values` gives them) or a constant
#: (a signal left out is not available, J1939-71 5.1.3). The one table of these frames'
#: contents: the Python encoders read it (:meth:`PlantNode._table_encoder`) and the compiled
#: millisecond packs them by it (:mod:`plant.node_step`).
FRAME_SIGNALS: dict[str, dict[str, str | float]] = {
    "LVDT": {"SpoolPosition": "lvdt", "LvdtFault": 0},
    "WheelAngleLeft": {"WheelAngle": "left", "SensorStatus": 0},
    "WheelAngleRight": {"WheelAngle": "right", "SensorStatus": 0},
    "VDC2": {
        "SteeringWheelAngle": "sasa",
        "SteeringWheelTurnCounter": 0,
        "SteeringWheelAngleSensorType": 1,
        "YawRate": "yaw_rate",
        "LateralAcceleration": "lateral_acceleration",
        "LongitudinalAcceleration": 0.0,
    },
    "EEC1": {"EngineSpeed": "engine_speed"},
}


def source_plan(name: str, signals: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Frame ``name``'s :data:`FRAME_SIGNALS` row for the signals ``signals`` (its message's, in
    order): per signal the index of its source in :data:`SOURCES` (-1: a constant) and its
    constant (NaN where it has a source or is left out)."""
    row = FRAME_SIGNALS[name]
    unknown = set(row) - set(signals)
    if unknown:
        raise ConfigError(f"FRAME_SIGNALS[{name!r}]: {sorted(unknown)} are not its signals")
    src = np.full(len(signals), -1, dtype=np.int64)
    const = np.full(len(signals), math.nan)
    for i, sig in enumerate(signals):
        v = row.get(sig)
        if isinstance(v, str):
            src[i] = SOURCES.index(v)
        elif v is not None:
            const[i] = float(v)
    return src, const


_PACKED_A, _PACKED_B = object(), object()  # in a step's plan: the frames the call packed


class _Fast(NamedTuple):
    """What :meth:`PlantNode._step_fast` needs (:meth:`PlantNode._fast_setup`)."""

    kinds: tuple[int, ...]  # per step of the timetable: the sensor read besides the LVDT, -1
    S: np.ndarray  # the call's state (plant.node_step.S_THETA ..): the node fills it, _fill_fast
    vec: np.ndarray  # the output vector the call fills (a view of S)
    chans: tuple  # the LVDT's, the left and right wheel angles' and the column's channels
    no_rows: np.ndarray  # the trace rows of a step that records none
    packs: dict[str, tuple]  # frame -> (codec, its index in the stacked tables)
    tables: tuple  # the stacked pack tables: signals, message rows, sources, values
    plans: tuple[tuple[str | None, int, tuple], ...]  # per step: frame B, its index, the frames


class PlantNode:
    """The plant side of both buses as one node (period 1 ms)."""

    buses = ("tractor", "steering_io")

    def __init__(
        self,
        plant: Any,
        vehicle: Vehicle,
        gnss: GnssReceiver | None,
        *,
        engine_speed: float,
        oil_temp: float,
        speed: float = 0.0,
        sensors: Any = None,
        seed: int = 0,
        duration: float = 10.0,
        decimation: int = 1,
        daq_frames: bool = False,
        period: float = 1e-3,
        name: str = "plant",
    ) -> None:
        self.name = name
        self.period = period
        self.plant = plant
        self.vehicle = vehicle
        self.gnss = gnss
        self.sensors = sensors
        self.engine_speed = float(engine_speed)
        self.oil_temp = float(oil_temp)
        self.speed = float(speed)
        self.daq_frames = daq_frames
        self._io = Codec(load_database("steering_io"), node="ValveIO")
        self._tr = Codec(load_database("tractor"), node=None)
        # Latest valid commands. Before the first command the valve is neutral and closed.
        self.drive = 0.0
        self.cutoff_open = False
        self.onoff_on = False
        self.fw_setpoint = 0.0
        self._t_last: float | None = None
        self._first = True
        sent = tuple(
            n
            for n in SENT
            if (daq_frames or n not in _DAQ) and (gnss is not None or n not in _GNSS)
        )
        self._timetable = timetable(sent, period)
        self._encoders = {
            **{n: self._table_encoder(n) for n in FRAME_SIGNALS},
            "DAQ_Hydraulics": self._daq_hydraulics,
            "WBSD": self._wbsd,
            "CutoffState": self._cutoff_state,
            "DAQ_Status": self._daq_status,
            "GNSSPositionRapid": self._gnss_position,
            "GNSSCogSogRapid": self._gnss_cog_sog,
        }
        # per step of the timetable: its frames' encoders and which sensors are read (bound
        # once: the names are looked up and compared on every step otherwise)
        self._slots = tuple(
            (
                tuple(self._encoders[n] for n in due),
                "WheelAngleLeft" in due,
                "WheelAngleRight" in due,
                "VDC2" in due,
            )
            for due in self._timetable
        )
        # per step of the timetable: the sensor draws of its frames beyond _measure's (the
        # DAQ's channels, the GNSS receiver's fixes), taken for a step a real-time runner had
        # to skip (_catch_up)
        draws = {
            "DAQ_Hydraulics": self._daq_values,
            "GNSSPositionRapid": lambda t, out: self.gnss.position(self.vehicle, t),
            "GNSSCogSogRapid": lambda t, out: self.gnss.cog_sog(self.vehicle),
        }
        self._draws = tuple(tuple(draws[n] for n in due if n in draws) for due in self._timetable)
        self._set_drive = getattr(plant, "set_drive", None)
        self._valves: tuple | None = None  # (cutoff_open, onoff_on, operator_rate) last set
        self._drive_in: float | None = None
        self._outputs = output_vector(plant)
        self._k = 0
        self.realigned = 0  # steps that were not the next on the grid (skipped periods)
        # Plant-side faults
        self.operator_rate = 0.0
        self.wheel_offset = {"left": 0.0, "right": 0.0}
        self.lvdt_override: float | None = None
        self.drive_stuck: float | None = None
        self.frozen: dict[str, can.Message | None] = {}
        # Trace
        self.decimation = max(1, int(decimation))
        # packed float64 rows (8 bytes per value) in blocks (TRACE_FIRST_S's notes)
        dt_row = period * self.decimation
        span = float(duration)
        span = min(span, TRACE_FIRST_S) if math.isfinite(span) and span > 0.0 else TRACE_FIRST_S
        self._trace = RowBlocks(_ROW, int(span / dt_row) + 2, TRACE_BLOCK_S / dt_row)
        # a command changes at most once a frame: the drive's 1 ms frames and a few more
        self._cmds = RowBlocks(_CMD, int(span / period) + 64, TRACE_BLOCK_S / period)
        self._out: list[float] = []
        self._gauss = _Gauss(seed)
        self._meas = {"lvdt": 0.0, "left": 0.0, "right": 0.0, "sasa": 0.0}
        daq = getattr(sensors, "daq", None)
        self._daq = (
            None
            if daq is None
            else (daq["pressure_a"], daq["pressure_b"], daq["flow_a"], daq["flow_b"])
        )
        self._fast_valid = False  # fast.S holds the objects' state (_fill_fast)
        self._fast = self._fast_setup()
        self._rows: tuple[bytearray | None, Any] = (None, None)  # a trace block, its float view

    def _fast_setup(self) -> tuple | None:
        """What the compiled millisecond (:func:`plant.node_step.millisecond`) needs, or None
        where it does not apply: a :class:`plant.model.Plant` without calibrated DAQ
        channels, sensor channels of :class:`plant.sensors.Sensors`. Per step of the
        timetable, which sensor besides the LVDT it reads (:data:`_KINDS`: 0 none, 1 the left
        wheel angle, 2 the right, 3 the column) or -1 where the step is the Python path's: more
        than one such sensor, or a frame whose values draw noise of their own (the DAQ's, the
        GNSS receiver's: ``_draws``)."""
        p = self.plant
        s = self.sensors
        chans = tuple(getattr(s, n, None) for n in ("lvdt", "wheel_left", "wheel_right", "sasa"))
        state = ("t_next", "value", "period", "noise", "resolution")
        model = ("_st_buf", "_piv", "_st", "_P", "_u", "_command", "_theta", "_sw_rate",
                 "_stroke", "_eta", "_calibrated", "substeps")  # fmt: skip
        if (
            any(ch is None or not all(hasattr(ch, a) for a in state) for ch in chans)
            or not all(hasattr(p, a) for a in model)
            or p._calibrated
            or self._outputs != getattr(p, "output_vector", None)
        ):
            return None
        # the frames packed in the call by the codec's rules, by FRAME_SIGNALS: per frame its
        # codec and index in the stacked tables (plant.node_step.R_FIRST: its signal table,
        # message row, sources and values, the constants in place)
        packs = {}
        sigs, rows, srcs, vals = [], [], [], []
        n_sig = 0
        for name in FRAME_SIGNALS:
            codec = self._codec_of(name)
            spec = codec.db.message(name)
            try:
                sig, row = pack_spec(spec)
            except ConfigError:
                continue
            src, const = source_plan(name, tuple(sg.name for sg in spec.signals))
            packs[name] = (codec, len(rows))
            sigs.append(sig)
            rows.append(np.concatenate([row, [n_sig, len(src)]]).astype(np.int64))
            srcs.append(src)
            vals.append(const)
            n_sig += len(src)
        if "LVDT" not in packs:
            return None
        kinds, plans = [], []
        for (encoders, left, right, sasa), draws in zip(self._slots, self._draws, strict=True):
            reads = [i for i, due in enumerate((left, right, sasa), start=1) if due]
            names = [getattr(enc, "frame", None) for enc in encoders]
            fast = not draws and len(reads) <= 1 and "LVDT" in names
            kinds.append((reads[0] if reads else 0) if fast else -1)
            # frame B: the step's first packed frame after the LVDT's (any further one, and
            # every frame not in FRAME_SIGNALS, is the codec's)
            b = next((n for n in names if n != "LVDT" and n in packs), None)
            plans.append(
                (
                    b,
                    -1 if b is None else packs[b][1],
                    tuple(
                        _PACKED_A
                        if n == "LVDT"
                        else (_PACKED_B if b is not None and n == b else enc)
                        for n, enc in zip(names, encoders, strict=True)
                    ),
                )
            )
        # the rows argument of a step that records none (a decimated trace): made once here,
        # not a view a step
        no_rows = np.zeros((1, len(TRACE_CHANNELS)))
        if {len(r) for r in rows} != {ns.R_COUNT + 1}:
            raise RuntimeError("the pack rows' columns do not end at plant.node_step.R_COUNT")
        tables = (
            np.concatenate(sigs),
            np.stack(rows),
            np.concatenate(srcs).astype(np.int64),
            np.concatenate(vals).astype(np.float64),
        )
        S = np.zeros(ns.S_SIZE)
        vec = S[ns.S_VEC :]
        if len(vec) != len(VECTOR):
            raise RuntimeError("plant.node_step.S_VEC holds another output vector than VECTOR")
        return _Fast(tuple(kinds), S, vec, chans, no_rows, packs, tables, tuple(plans))

    # ------------------------------------------------------------------ faults
    def set_fault(self, kind: str, active: bool, **args: Any) -> None:
        """Switch a plant-side fault on or off (see the module docstring)."""
        self._fast_valid = False
        if kind == "operator_override":
            self.operator_rate = float(args.get("rate_rad_s", 2.0)) if active else 0.0
        elif kind == "wheel_disagreement":
            side = args["side"]
            self.wheel_offset[side] = math.radians(args.get("offset_deg", 8.0)) if active else 0.0
        elif kind == "lvdt_out_of_range":
            self.lvdt_override = args.get("value_mm", 6.0) * 1e-3 if active else None
        elif kind == "spool_stuck":
            self.drive_stuck = float(args.get("drive", 0.3)) if active else None
        elif kind == "counter_freeze":
            if active:
                self.frozen[args["message"]] = None
            else:
                self.frozen.pop(args["message"], None)
        else:
            raise ValueError(f"unknown plant fault {kind!r}")

    # ------------------------------------------------------------------ node API
    def receive(self, msg: can.Message, t: float) -> None:
        """Take the firmware's commands from the steering I/O bus; never raises."""
        try:
            self._receive(msg, t)
        except Exception:  # a node must not raise into the executor (dbc.node.Node)
            return

    #: The firmware's command frames, on their bus, which a real-time runner may decode itself
    #: on a shared-memory bus (:class:`tools.hil.lane.CommandLane`) and hand to
    #: :meth:`lane_command` by their index here.
    lane_frames = ("steering_io", ("SolenoidDrive", "CutoffCommand"))

    def lane_command(self, i: int, t: float, a: float, b: float) -> None:
        """A valid frame of ``lane_frames[1][i]`` received at ``t`` [s], its signals ``a``
        (and ``b``) in its message's order."""
        if i == 0:
            self.drive_command(a, t)
        else:
            self.cutoff_command(a, b, t)

    def drive_command(self, drive: float, t: float) -> None:
        """A valid ``SolenoidDrive`` frame's drive (-1..1) received at ``t`` [s]: the valve I/O
        takes it, and the command log records it when it changed."""
        if drive != self.drive:
            self.drive = drive
            block, at = self._cmds.slot()
            _CMD.pack_into(block, at, t, drive, 1.0 if self.cutoff_open else 0.0)

    def lane_codec(self) -> Codec:
        """The codec of :attr:`lane_frames`' bus, whose end-to-end state the lane keeps."""
        return self._io

    def _receive(self, msg: can.Message, t: float) -> None:
        if msg.is_extended_id:
            # Tractor bus: only the EHPV spool set-point (Proprietary A) is for the valve; the
            # plant records it (the spool tracking reference), the rest is not for the plant.
            if (msg.arbitration_id >> 8) & 0x3FF00 == _PROP_A:
                dec = self._tr.decode(msg, t)
                if dec is not None and dec.name == "EHPV_SpoolSetpoint":
                    sp = dec.signals.get("SpoolSetpoint")
                    if sp is not None:
                        self.fw_setpoint = sp
            return
        dec = self._io.decode(msg, t)
        if dec is None:
            return
        if dec.name == "SolenoidDrive":
            d = dec.signals.get("Drive")
            if d is not None:
                self.drive_command(d, t)
        elif dec.name == "CutoffCommand":
            self.cutoff_command(dec.signals.get("CutoffOpen"), dec.signals.get("OnOffSolenoid"), t)

    def cutoff_command(self, cutoff_open: Any, onoff: Any, t: float) -> None:
        """A valid ``CutoffCommand`` frame's signals (None: not available) received at ``t``
        [s]: the valves follow it, and the command log records a change of the cut-off valve."""
        if cutoff_open is not None:
            c = bool(cutoff_open)
            if c != self.cutoff_open:
                self.cutoff_open = c
                block, at = self._cmds.slot()
                _CMD.pack_into(block, at, t, self.drive, 1.0 if c else 0.0)
        if onoff is not None:
            self.onoff_on = bool(onoff)

    def step(self, t: float) -> list[can.Message]:
        """Advance the plant to ``t`` and return the frames due now."""
        dt = 0.0 if self._t_last is None else t - self._t_last
        self._t_last = t
        p = self.plant
        drive = self.drive if self.drive_stuck is None else self.drive_stuck
        fast = self._fast
        if (
            fast is not None
            and dt > 0.0
            and not self._first
            and self.drive_stuck is None
            and self.speed == 0.0
            and self.lvdt_override is None
            and not self.frozen
            and dt < math.inf
            and not p._command.active
            and (self.cutoff_open, self.onoff_on, self.operator_rate) == self._valves
        ):
            k = round(t / self.period)
            if k == self._k:
                kind = fast.kinds[k % len(fast.kinds)]
                # two draws left in the noise block for two sensors (else the Python path,
                # which draws the next block between them)
                if kind == 0 or (kind > 0 and self._gauss.room() != 1):
                    return self._step_fast(t, dt, k, kind, drive, fast)
        self._fast_valid = False  # the Python path may change what fast.S holds
        if dt > 0.0:
            # Only what changed goes in (None keeps the value): the oil-property update behind
            # oil_temp is not free, and engine speed and oil temperature are constant here.
            if self._first:
                p.set_inputs(
                    engine_speed=self.engine_speed,
                    oil_temp=self.oil_temp,
                    vehicle_speed=self.speed,
                )
                self._first = False
            valves = (self.cutoff_open, self.onoff_on, self.operator_rate)
            if valves != self._valves:
                self._valves = valves
                p.set_inputs(
                    solenoid_drive=drive,
                    cutoff_open=self.cutoff_open,
                    onoff_solenoid_on=self.onoff_on,
                    steering_wheel_rate=self.operator_rate,
                )
            elif drive != self._drive_in:
                set_drive = self._set_drive
                if set_drive is not None:
                    set_drive(drive)
                else:
                    p.set_inputs(solenoid_drive=drive)
            self._drive_in = drive
            p.advance(dt)
            out = self._outputs()
            if self.speed != 0.0:
                self.vehicle.step(dt, self.speed, out[DELTA])
        else:
            out = self._outputs()
        self._out = out
        # The step's index on the simulated-time grid, as an ECU sends on its own clock: after a
        # step a real-time runner had to skip, frames due in it are lost and the rest keep their
        # cycle (counting calls would shift every later 10/100 ms frame by a period).
        k = round(t / self.period)
        if k != self._k:
            self.realigned += 1
            if k > self._k:
                self._catch_up(self._k, k, out)
        self._k = k + 1
        frames = self._frames(t, k, out)
        if k % self.decimation == 0:
            self._record(t, drive, out)
        return frames

    def _fill_fast(self, fast: _Fast) -> None:
        """Put the state the compiled millisecond reads into its array ``fast.S``
        (:data:`plant.node_step.S_THETA` ..) from the objects that hold it: on the first of a
        run of compiled steps. The Python path's steps and :meth:`set_fault` may change any of
        it, so they mark it stale (``_fast_valid``); a compiled step writes what it changed
        back to those objects."""
        p, S, m, off, v = self.plant, fast.S, self._meas, self.wheel_offset, self.vehicle
        S[ns.S_THETA] = p._theta
        S[ns.S_T] = p.t
        for c, ch in enumerate(fast.chans):
            o = ns.S_CH + 5 * c
            S[o : o + 5] = (ch.t_next, ch.value, ch.period, ch.noise, ch.resolution)
        S[ns.S_MEAS : ns.S_MEAS + 3] = (m["left"], m["right"], m["sasa"])
        S[ns.S_OFF : ns.S_OFF + 2] = (off["left"], off["right"])
        S[ns.S_VEH : ns.S_VEH + 5] = (v.x, v.y, v.psi, v.yaw_rate, v.speed)
        S[ns.S_ENGINE] = self.engine_speed
        S[ns.S_ETA] = p._eta
        S[ns.S_CUTOFF] = 1.0 if self.cutoff_open else 0.0
        S[ns.S_ONOFF] = 1.0 if self.onoff_on else 0.0
        self._fast_valid = True

    def _step_fast(self, t: float, dt: float, k: int, kind: int, drive: float, fast: _Fast):
        """:meth:`step` of a millisecond at unchanged valves and sub-steps, without faults, that
        reads the LVDT and at most one more sensor (``kind``, :meth:`_fast_setup`): the same
        arithmetic in one compiled call (:mod:`plant.node_step`), the LVDT frame's payload and
        that of the step's other frame of :data:`FRAME_SIGNALS` packed in it by the codec's
        rules (:mod:`dbc.compiled`; the codec makes the frames and keeps their counters), any
        other frame encoded by the codec. The call's state is ``fast.S``
        (:meth:`_fill_fast`): a compiled call's cost grows with its arguments and results."""
        p = self.plant
        if not self._fast_valid:
            self._fill_fast(fast)
        if drive != self._drive_in:
            self._set_drive(drive)
        self._drive_in = drive
        S = fast.S
        b, fb, plan = fast.plans[k % len(fast.plans)]
        steps, h = p.substeps(dt)
        swa = p.steering_wheel_angle + p._sw_rate * dt
        noise, i_noise = self._gauss.block()
        if k % self.decimation == 0:
            block, at = self._trace.slot()
            held, rows = self._rows
            if held is not block:
                rows = np.frombuffer(block, dtype="<f8").reshape(-1, len(TRACE_CHANNELS))
                self._rows = (block, rows)
            row = at // _ROW.size
        else:
            rows, row = fast.no_rows, -1
        io = self._io
        sig_all, row_all, src_all, vals_all = fast.tables
        b_codec = None if b is None else fast.packs[b][0]
        code, i_noise, pa, ca, cla, pb, cb, clb = millisecond(
            p._st_buf, p._piv, p._u, p._P, S, noise, rows, sig_all, row_all, src_all, vals_all,
            t, h, len(steps), p._drive * p._stroke, swa, i_noise, kind, row, drive,
            self.fw_setpoint, fast.packs["LVDT"][1], io.last_counter("LVDT"), fb,
            -1 if b is None else b_codec.last_counter(b),
        )  # fmt: skip
        theta, t_plant, t_next, value, t_next2, value2 = S[: ns.S_VALUE2 + 1].tolist()
        p._theta = theta
        p.t = t_plant
        if code != 0:
            self._fast_valid = False
            raise DivergenceError(divergence_message(p.t + h, p._st, code))
        p.steering_wheel_angle = swa
        self._gauss._i = i_noise
        ch = fast.chans[0]
        ch.t_next = t_next
        ch.value = value
        m = self._meas
        m["lvdt"] = value
        if kind:
            ch2 = fast.chans[kind]
            ch2.t_next = t_next2
            ch2.value = value2
            m[_KINDS[kind]] = value2
        vec = fast.vec
        self._out = vec
        self._k = k + 1
        frames = []
        for item in plan:
            if item is _PACKED_A:
                frames.append(io.packed("LVDT", pa, ca, cla, t))
            elif item is _PACKED_B:
                frames.append(b_codec.packed(b, pb, cb, clb, t))
            else:
                frames.append(item(t, vec))
        return frames

    # ------------------------------------------------------------------ the wait
    def next_event(self) -> float:
        """Simulated time from which :meth:`idle` has work: the last step's, when the trace's
        or the command log's next block is to be made, else never (``inf``). A real-time
        executor's wait calls ``idle`` then, so that no block is allocated inside a step."""
        t = self._t_last
        if t is not None and (self._trace.wants_spare or self._cmds.wants_spare):
            return t
        return math.inf

    def idle(self, t: float) -> None:
        """Make the trace's and the command log's next blocks (a real-time executor's wait
        between steps; results are the same whether it runs or not)."""
        self._trace.make_spare()
        self._cmds.make_spare()

    # ------------------------------------------------------------------ frames
    def _send(self, codec: Codec, name: str, signals: dict[str, float | None], t: float):
        if self.frozen and name in self.frozen:
            last = self.frozen[name]
            if last is not None:
                # A stuck sender repeats its last frame: same counter, same data.
                return can.Message(
                    timestamp=t,
                    arbitration_id=last.arbitration_id,
                    is_extended_id=last.is_extended_id,
                    data=bytearray(last.data),
                    channel=last.channel,
                    check=False,
                )
            msg = codec.encode(name, signals, t)
            self.frozen[name] = msg
            return msg
        return codec.encode(name, signals, t)

    def _measure(self, out: list[float], left: bool, right: bool, sasa: bool, t: float) -> None:
        """Sensor readings as the controller sees them (``plant.sensors``: noise, resolution);
        a wheel-angle (``left``, ``right``) or column sensor (``sasa``) is read when its frame
        is due."""
        s = self.sensors
        m = self._meas
        if s is None:
            m["lvdt"] = out[SPOOL]
            m["left"] = out[LEFT]
            m["right"] = out[RIGHT]
            m["sasa"] = out[SWA]
        else:
            g = self._gauss
            m["lvdt"] = read_channel(s.lvdt, out[SPOOL], t, g)
            if left:
                m["left"] = read_channel(s.wheel_left, out[LEFT], t, g)
            if right:
                m["right"] = read_channel(s.wheel_right, out[RIGHT], t, g)
            if sasa:
                m["sasa"] = read_channel(s.sasa, out[SWA], t, g)
        if self.lvdt_override is not None:
            m["lvdt"] = self.lvdt_override

    def _catch_up(self, k0: int, k1: int, out: list[float]) -> None:
        """Take the sensor readings of the skipped steps ``k0 .. k1 - 1`` (their frames are
        lost), as the sensors sample on their own clocks while the plant's process is late.

        Every noise draw of those steps is taken in the order of virtual time, so the readings
        after the gap get the same draws as in a run without it: otherwise one skipped step
        shifts every later sample's noise by a draw, and from then on the run is another noise
        realisation of the same manoeuvre (its maximum power several percent off the
        virtual-time run's). The true values are the step's (``out``): only held samples whose
        instant fell in the gap carry them."""
        slots, draws, period = self._slots, self._draws, self.period
        n = len(slots)
        for j in range(k0, k1):
            t_j = j * period
            _, left, right, sasa = slots[j % n]
            self._measure(out, left, right, sasa, t_j)
            for draw in draws[j % n]:
                draw(t_j, out)

    def _frames(self, t: float, k: int, out: list[float]) -> list[can.Message]:
        slots = self._slots
        encoders, left, right, sasa = slots[k % len(slots)]
        self._measure(out, left, right, sasa, t)
        frames = []
        for encode in encoders:  # a loop, not a comprehension: no function call of its own
            frames.append(encode(t, out))
        return frames

    def _codec_of(self, name: str) -> Codec:
        """The codec of the bus that carries frame ``name``."""
        return self._io if any(m.name == name for m in self._io.db.messages) else self._tr

    def _source_values(self) -> tuple[float, ...]:
        """The values of :data:`SOURCES` now, in its order."""
        m, off, v = self._meas, self.wheel_offset, self.vehicle
        return (
            m["lvdt"],
            m["left"] + off["left"],
            m["right"] + off["right"],
            m["sasa"],
            v.yaw_rate,
            v.yaw_rate * v.speed,
            self.engine_speed,
        )

    def _table_encoder(self, name: str) -> Any:
        """The encoder ``(t, out) -> frame`` of a frame of :data:`FRAME_SIGNALS`."""
        codec = self._codec_of(name)
        plan = tuple(
            (sig, SOURCES.index(v) if isinstance(v, str) else -1, v)
            for sig, v in FRAME_SIGNALS[name].items()
        )

        def encode(t: float, out: list[float]) -> can.Message:
            x = self._source_values()
            return self._send(codec, name, {sig: x[i] if i >= 0 else c for sig, i, c in plan}, t)

        encode.frame = name  # which frame it makes (_fast_setup)
        return encode

    def _daq_values(self, t: float, out: list[float]) -> dict[str, float]:
        """The DAQ's hose channels as measured at ``t`` (``plant.sensors``' DAQ channels)."""
        d = self._daq
        if d is None:
            return {
                "PressureA": out[P_A],
                "PressureB": out[P_B],
                "FlowA": out[Q_A],
                "FlowB": out[Q_B],
            }
        g = self._gauss
        return {
            "PressureA": read_channel(d[0], out[P_A], t, g),
            "PressureB": read_channel(d[1], out[P_B], t, g),
            "FlowA": read_channel(d[2], out[Q_A], t, g),
            "FlowB": read_channel(d[3], out[Q_B], t, g),
        }

    def _daq_hydraulics(self, t: float, out: list[float]) -> can.Message:
        return self._io.encode("DAQ_Hydraulics", self._daq_values(t, out), t)

    def _wbsd(self, t: float, out: list[float]) -> can.Message:
        v = self.vehicle
        return self._tr.encode(
            "WBSD",
            {
                "WheelBasedSpeed": abs(v.speed),
                "WheelBasedDistance": v.distance,
                "MachineDirection": 1 if v.speed >= 0.0 else 0,
            },
            t,
        )

    def _cutoff_state(self, t: float, out: list[float]) -> can.Message:
        return self._tr.encode(
            "CutoffState",
            {"CutoffValveOpen": int(self.cutoff_open), "OnOffSolenoidOn": int(self.onoff_on)},
            t,
        )

    def _daq_status(self, t: float, out: list[float]) -> can.Message:
        return self._io.encode(
            "DAQ_Status",
            {"OilTemperature": self.oil_temp, "EngineSpeedDaq": self.engine_speed},
            t,
        )

    def _gnss_position(self, t: float, out: list[float]) -> can.Message:
        lat, lon = self.gnss.position(self.vehicle, t)
        return self._tr.encode("GNSSPositionRapid", {"Latitude": lat, "Longitude": lon}, t)

    def _gnss_cog_sog(self, t: float, out: list[float]) -> can.Message:
        cog, sog = self.gnss.cog_sog(self.vehicle)
        return self._tr.encode(
            "GNSSCogSogRapid",
            {"SID": self.gnss.sid, "CogReference": 0, "COG": cog, "SOG": sog},
            t,
        )

    # ------------------------------------------------------------------ trace
    def _record(self, t: float, drive: float, out: list[float]) -> None:
        m = self._meas
        v = self.vehicle
        off = self.wheel_offset
        block, at = self._trace.slot()
        _ROW.pack_into(
            block,
            at,
            t,
            drive,
            1.0 if self.cutoff_open else 0.0,
            1.0 if self.onoff_on else 0.0,
            self.fw_setpoint,
            out[SPOOL],
            m["lvdt"],
            out[P_A],
            out[P_B],
            out[Q_A],
            out[Q_B],
            out[X_CYL],
            out[V_CYL],
            out[DELTA],
            out[LEFT],
            out[RIGHT],
            m["left"] + off["left"],
            m["right"] + off["right"],
            out[SWA],
            m["sasa"],
            out[POWER],
            out[Q_CF],
            v.x,
            v.y,
            v.psi,
        )

    @property
    def cmd_log(self) -> list[tuple[float, float, bool]]:
        """The commands as they changed: ``(t, drive, cutoff_open)``, one per change."""
        rows = np.frombuffer(self._cmds.packed(), dtype="<f8").reshape(-1, 3).tolist()
        return [(t, d, c > 0.5) for t, d, c in rows]

    def trace(self) -> dict[str, np.ndarray]:
        """The recorded channels (SI), one array per name of :data:`TRACE_CHANNELS`."""
        data = np.frombuffer(self._trace.packed(), dtype="<f8").reshape(-1, len(TRACE_CHANNELS))
        return {name: data[:, i].copy() for i, name in enumerate(TRACE_CHANNELS)}
