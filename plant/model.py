"""The stepwise plant of the closed loop: set inputs, advance dt, read outputs.

Fixed step inside (integrator.step of the parameter file, the same compiled BDF2 step and the
same right-hand side as :func:`plant.solve.batch.run_open_loop`). Inputs hold (zero-order) over
each ``advance``. Effects of the parameters (delay, backlash, ...) act here as in the batch run.
"""

from __future__ import annotations

import math

import numpy as np

from dbc.errors import ConfigError, DivergenceError
from plant import circuit
from plant.command_path import CommandPath
from plant.components import hydrostatic_unit
from plant.layout import INPUT, LOOP, N_INPUTS, OUTPUT_NAMES, VECTOR_NAMES
from plant.layout import N_VECTOR_OUTPUTS as _N_VEC
from plant.params import PlantParams
from plant.sensors import apply_calibration
from plant.solve import integrator
from plant.solve.batch import divergence_message, settled_state, step_for_ripple

# slots read or written on every step, bound once by name (a global int costs less than a field)
_SETPOINT, _ENGINE, _SHAFT = INPUT.spool_setpoint, INPUT.engine_speed, INPUT.shaft_angle
_PA, _PB, _QA, _QB = LOOP.pressure_a, LOOP.pressure_b, LOOP.flow_a, LOOP.flow_b
_POWER = LOOP.hydraulic_power
_advance_steps = integrator.advance_steps  # the compiled kernel of every 1 ms advance


class Plant:
    """EHPV steering circuit, cylinder and linkage as one stepwise model (SI units)."""

    VECTOR_NAMES = VECTOR_NAMES

    def __init__(
        self,
        params: PlantParams,
        seed: int = 0,
        engine_speed: float = 1400.0 * math.pi / 30.0,
        oil_temp: float = 313.15,
        cylinder_position: float = 0.0,
        initial_state: np.ndarray | None = None,
        shaft_angle: float = 0.0,
        oscillation_phase: float = 0.0,
    ):
        """``shaft_angle`` [rad]: the pump shaft's angle at t = 0 (the ripple's phase);
        ``oscillation_phase`` [rad]: the priority-valve limit cycle's phase at t = 0 (with
        that effect on). A real record starts at an unknown phase of both."""
        self.params = params
        self.seed = seed  # the plant is deterministic; sensors take their own seed
        self._P = params.array()
        self.t = 0.0
        z0 = (
            np.array(initial_state, dtype=float)
            if initial_state is not None
            else settled_state(
                params,
                engine_speed,
                oil_temp,
                cylinder_position,
                oscillation_phase=oscillation_phase,
            )
        )
        self._st = st = integrator.new_state(z0)
        # the arrays every step passes to the compiled kernels, in their argument order (bound
        # once: ten dict lookups a step otherwise); new_state's arrays are never replaced
        self._arrays = (st["z"], st["z_prev"], st["lu"], st["piv"], st["meta"], st["work"])
        self._aux, self._backup = st["aux"], st["backup"]
        self._st_buf, self._piv = st["buf"], st["piv"]  # the same arrays, for plant.node_step
        self._u = np.zeros(N_INPUTS)
        self._h = params["integrator.step"]
        self._command = CommandPath(params)  # delay, play: plant.command_path
        self._stroke = params["ehpv.stroke"]
        self._eta = params["power.efficiency"]
        self._hsu = hydrostatic_unit.flow_per_rate(params["hydrostatic_unit.displacement"])
        self._sub_dt = self._sub_n = math.nan  # advance(): sub-step cache key
        self._sub: tuple = (range(1), 0.0)
        self._drive = 0.0
        self._theta = float(shaft_angle)
        self.steering_wheel_angle = 0.0
        self._sw_rate = 0.0
        self._calibrated = any(
            params[f"effects.sensor_gain_{ch}"] != 1.0
            or params[f"effects.sensor_offset_{ch}"] != 0.0
            for ch in ("pressure_a", "pressure_b", "flow_a", "flow_b")
        )
        self.set_inputs(engine_speed=engine_speed, oil_temp=oil_temp)
        circuit.evaluate(self._st["z"], self._u, self._P, self._st["work"][0], self._st["aux"])
        circuit.wheel_outputs(self._st["aux"], self._P)

    def set_inputs(
        self,
        solenoid_drive: float | None = None,
        cutoff_open: bool | None = None,
        onoff_solenoid_on: bool | None = None,
        engine_speed: float | None = None,
        oil_temp: float | None = None,
        steering_wheel_rate: float | None = None,
        vehicle_speed: float | None = None,
    ) -> None:
        """Set the inputs that hold until the next call (None keeps the previous value).

        solenoid_drive -1..1 (spool set-point = drive * stroke), cutoff_open and
        onoff_solenoid_on (the cut-off valve opens only with both), engine_speed [rad/s],
        oil_temp [K] (measured), steering_wheel_rate [rad/s] (operator, through the hydrostatic
        unit), vehicle_speed [m/s].
        """
        if solenoid_drive is not None:
            self.set_drive(solenoid_drive)
        if cutoff_open is not None:
            self._cutoff_open = bool(cutoff_open)
        elif not hasattr(self, "_cutoff_open"):
            self._cutoff_open = True
        if onoff_solenoid_on is not None:
            self._onoff = bool(onoff_solenoid_on)
        elif not hasattr(self, "_onoff"):
            self._onoff = True
        if engine_speed is not None:
            n = float(engine_speed)
            if not (0.0 <= n <= 400.0):
                raise ConfigError(f"input 'engine_speed' = {n}: expected 0 to 400 rad/s")
            self._u[_ENGINE] = n
        if oil_temp is not None:
            T = float(oil_temp)
            if not (233.15 <= T <= 423.15):
                raise ConfigError(f"input 'oil_temp' = {T}: expected 233 to 423 K")
            nu, rho, mu_ref = circuit.oil_inputs(T, self._P)
            u = self._u
            u[INPUT.nu], u[INPUT.rho], u[INPUT.mu_ref] = nu, rho, mu_ref
        if steering_wheel_rate is not None:
            self._sw_rate = float(steering_wheel_rate)
            self._u[INPUT.hsu_flow] = self._sw_rate * self._hsu
        if vehicle_speed is not None:
            self._u[INPUT.vehicle_speed] = float(vehicle_speed)
        self._u[INPUT.cutoff_target] = 1.0 if (self._cutoff_open and self._onoff) else 0.0

    def set_drive(self, solenoid_drive: float) -> None:
        """Set only the solenoid drive (-1..1), as ``set_inputs(solenoid_drive=...)`` does."""
        d = float(solenoid_drive)
        if not math.isfinite(d):
            raise ConfigError(f"input 'solenoid_drive' = {d}: expected -1..1")
        self._drive = 1.0 if d > 1.0 else (-1.0 if d < -1.0 else d)

    def _spool_command(self) -> float:
        """Set-point after the command path's effects (transport delay, play)."""
        return self._command(self.t, self._drive * self._stroke)

    def substeps(self, dt: float) -> tuple[range, float]:
        """The integrator steps of an advance by ``dt`` [s]: ``(range(n), h)``, ``h = dt / n``
        at most ``integrator.step`` and short enough for the pump ripple at the engine speed
        (recomputed only when ``dt`` or the engine speed changed)."""
        n_eng = float(self._u[_ENGINE])
        if dt != self._sub_dt or n_eng != self._sub_n:
            h_max = step_for_ripple(self._P, self._h, n_eng)
            nsub = max(1, math.ceil(dt / h_max - 1e-9))
            self._sub = (range(nsub), dt / nsub)
            self._sub_dt, self._sub_n = dt, n_eng
        return self._sub

    def advance(self, dt: float) -> None:
        """Integrate ``dt`` seconds in fixed steps of at most integrator.step."""
        if not (dt > 0.0 and math.isfinite(dt)):
            if dt == 0.0:
                return
            raise ConfigError(f"advance(dt = {dt}): expected a positive time step [s]")
        u = self._u
        steps, h = self.substeps(dt)
        z, z_prev, lu, piv, meta, work = self._arrays
        aux, backup, P = self._aux, self._backup, self._P
        if not self._command.active:
            # constant set-point over dt: every sub-step in one compiled call (the same
            # arithmetic as the loop below, so the results are bit-identical)
            u[_SETPOINT] = self._drive * self._stroke
            u[_SHAFT] = self._theta
            code, done = _advance_steps(
                z, z_prev, lu, piv, meta, work, aux, h, len(steps), u, P, backup
            )
            self._theta = float(u[_SHAFT])
            for _ in range(done):
                self.t += h
            if code != 0:
                raise DivergenceError(divergence_message(self.t + h, self._st, code))
            self.steering_wheel_angle += self._sw_rate * dt
            return
        adv = integrator.advance
        for _ in steps:
            u[_SETPOINT] = self._spool_command()
            self._theta += u[_ENGINE] * h
            u[_SHAFT] = self._theta
            code = adv(z, z_prev, lu, piv, meta, work, aux, h, u, P, backup)
            if code != 0:
                raise DivergenceError(divergence_message(self.t + h, self._st, code))
            self.t += h
        self.steering_wheel_angle += self._sw_rate * dt

    @property
    def state(self) -> np.ndarray:
        """Copy of the state vector (see plant.layout.STATE_NAMES)."""
        return self._st["z"].copy()

    def output_vector(self) -> list[float]:
        """The outputs named by :data:`VECTOR_NAMES`, as a list (SI), at the current time.

        The same values as :meth:`outputs` (hydraulic power by paper Eq. 1 from the hose
        channels, DAQ channels through the sensor offset/gain effects when they are on), without
        building the dict: this is what a 1 kHz loop reads.
        """
        if self._calibrated:
            o = self.outputs()
            return [o[k] for k in VECTOR_NAMES]
        a = self._aux.tolist()[:_N_VEC]  # the first outputs are the vector's first slots
        qa, qb = a[_QA], a[_QB]
        qa, qb = (qa if qa > 0.0 else 0.0), (qb if qb > 0.0 else 0.0)
        a[_POWER] = (a[_PA] * qa + a[_PB] * qb) / self._eta
        a.append(self.steering_wheel_angle)
        return a

    def outputs(self) -> dict[str, float]:
        """Outputs at the current time (SI). DAQ channels carry the sensor offset/gain effects."""
        out = dict(zip(OUTPUT_NAMES, self._st["aux"].tolist(), strict=True))
        if self._calibrated:
            out.update({k: float(v) for k, v in apply_calibration(self.params, out).items()})
        else:
            for ch in ("pressure_a", "pressure_b", "flow_a", "flow_b", "hydraulic_power"):
                out[f"{ch}_true"] = out[ch]
        out["steering_wheel_angle"] = self.steering_wheel_angle
        out["spool_setpoint"] = float(self._u[_SETPOINT])
        out["engine_speed"] = float(self._u[_ENGINE])
        out["time"] = self.t
        return out
