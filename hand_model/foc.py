"""SimpleFOC-style field-oriented current control of one BLDC motor and its winding model.

Everything is stepped with an explicit dt (s); nothing reads a clock. Scalar `math` only:
MotorDrive.step_tick runs every 1 ms for every motor. Conventions as in MotorParams:
amplitude-invariant Clarke, electrical angle theta_e = pole_pairs * mechanical angle (rad),
currents A, voltages V (phase amplitude), torques Nm.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Iterable

from qddhand.hand_model.errors import HandModelError
from qddhand.hand_model.params import HandParams, MotorParams

_SQRT3 = math.sqrt(3.0)
_HALF_SQRT3 = 0.5 * _SQRT3
_INV_SQRT3 = 1.0 / _SQRT3


def clarke(i_a: float, i_b: float) -> tuple[float, float]:
    """Phase currents a, b (balanced: c = -a - b) -> (alpha, beta), like SimpleFOC's two
    shunts: alpha = i_a, beta = (i_a + 2 i_b) / sqrt(3)."""
    return i_a, (i_a + 2.0 * i_b) * _INV_SQRT3


def inverse_clarke(alpha: float, beta: float) -> tuple[float, float, float]:
    """(alpha, beta) -> balanced phase quantities (a, b, c)."""
    return alpha, -0.5 * alpha + _HALF_SQRT3 * beta, -0.5 * alpha - _HALF_SQRT3 * beta


def park(alpha: float, beta: float, theta_e: float) -> tuple[float, float]:
    """Stationary (alpha, beta) -> rotor frame (d, q) at electrical angle theta_e (rad)."""
    c = math.cos(theta_e)
    s = math.sin(theta_e)
    return alpha * c + beta * s, beta * c - alpha * s


def inverse_park(d: float, q: float, theta_e: float) -> tuple[float, float]:
    """Rotor frame (d, q) at electrical angle theta_e (rad) -> stationary (alpha, beta)."""
    c = math.cos(theta_e)
    s = math.sin(theta_e)
    return d * c - q * s, d * s + q * c


class PIController:
    """PI with output limit and clamping anti-windup (SimpleFOC PIDController style).

    The integrator (backward rectangle) is held within +-limit and does not grow while the
    output is saturated in the direction of the error. `limit` may change between steps."""

    __slots__ = ("_integral", "ki", "kp", "limit")

    def __init__(self, kp: float, ki: float, limit: float) -> None:
        if not limit > 0.0:
            raise HandModelError(f"limit must be > 0 (got {limit})")
        self.kp = float(kp)
        self.ki = float(ki)
        self.limit = float(limit)
        self._integral = 0.0

    def reset(self) -> None:
        self._integral = 0.0

    def step(self, error: float, dt: float) -> float:
        """One update with `error` over `dt` s; returns the limited output."""
        output, self._integral = pi_step(error, self.kp, self.ki * dt, self._integral, self.limit)
        return output


def pi_step(
    error: float, kp: float, ki_dt: float, integral: float, limit: float
) -> tuple[float, float]:
    """One PIController update as a function: ``(output, integral)`` after ``error`` with
    gains kp and ki * dt, the previous ``integral`` and the output limit (MotorDrive's hot
    path calls it with its state in locals)."""
    proportional = kp * error
    new = integral + ki_dt * error
    output = proportional + new
    if (output > limit and error > 0.0) or (output < -limit and error < 0.0):
        new = integral
        output = proportional + new
    if new > limit:
        new = limit
    elif new < -limit:
        new = -limit
    if output > limit:
        return limit, new
    if output < -limit:
        return -limit, new
    return output, new


class LowPassFilter:
    """First-order low-pass (SimpleFOC LowPassFilter): y += (x - y) dt / (Tf + dt)."""

    def __init__(self, time_constant_s: float) -> None:
        if time_constant_s < 0.0:
            raise HandModelError(f"time_constant_s must be >= 0 (got {time_constant_s})")
        self.time_constant_s = float(time_constant_s)
        self.reset()

    def reset(self, value: float = 0.0) -> None:
        self.value = float(value)

    def step(self, x: float, dt: float) -> float:
        """Filter one sample `x` taken `dt` s after the previous one."""
        self.value += (x - self.value) * dt / (self.time_constant_s + dt)
        return self.value


class MotorElectricalModel:
    """The winding in the true rotor dq frame, L_d = L_q = L:

        L di_d/dt = v_d - R i_d + omega_e L i_q
        L di_q/dt = v_q - R i_q - omega_e L i_d - omega_e lambda

    With z = i_d + j i_q this is L dz/dt = -(R + j omega_e L) z + v_dq - j omega_e lambda.
    Each step holds the voltage and back-EMF (explicit) and integrates the linear RL part
    including the cross-coupling exactly (matrix exponential), so it is stable for any dt
    and speed."""

    __slots__ = (
        "_inductance",
        "_key",
        "_lambda",
        "_power",
        "_resistance",
        "_step_decay",
        "_step_gain",
        "_z",
        "kt_nm_per_a",
    )

    def __init__(self, motor: MotorParams) -> None:
        self._resistance = motor.phase_resistance_ohm
        self._inductance = motor.phase_inductance_h
        self._lambda = motor.flux_linkage_wb
        self.kt_nm_per_a = motor.kt_nm_per_a
        self._key = (math.nan, math.nan)
        self._step_decay = 0j
        self._step_gain = 0j
        self.reset()

    def reset(self) -> None:
        self._z = 0j
        self._power = 0.0

    def prepare(self, dt: float, omega_e: float) -> tuple[complex, complex]:
        """The exact step of the RL part over ``dt`` s at ``omega_e`` rad/s (electrical):
        ``(decay, gain)`` with z_next = decay z + gain (v_dq - j omega_e lambda); cached."""
        if (dt, omega_e) != self._key:
            self._key = (dt, omega_e)
            sigma = complex(-self._resistance / self._inductance, -omega_e)
            self._step_decay = cmath.exp(sigma * dt)
            self._step_gain = (self._step_decay - 1.0) / (sigma * self._inductance)
        return self._step_decay, self._step_gain

    def step(
        self, v_alpha: float, v_beta: float, theta_e: float, omega_e: float, dt: float
    ) -> None:
        """Apply (v_alpha, v_beta) V for dt s; theta_e (rad, best the mid-step angle) maps
        it into the rotor frame; omega_e (rad/s electrical) sets back-EMF and coupling."""
        self.prepare(dt, omega_e)
        v_dq = complex(v_alpha, v_beta) * complex(math.cos(theta_e), -math.sin(theta_e))
        z = self._z
        z_next = self._step_decay * z + self._step_gain * (v_dq - 1j * omega_e * self._lambda)
        mean = z + z_next
        self._power = 0.75 * (v_dq.real * mean.real + v_dq.imag * mean.imag)
        self._z = z_next

    @property
    def i_d(self) -> float:
        """d-axis current, A."""
        return self._z.real

    @property
    def i_q(self) -> float:
        """q-axis current amplitude, A."""
        return self._z.imag

    @property
    def torque_nm(self) -> float:
        """Electromagnetic torque kt * i_q, Nm."""
        return self.kt_nm_per_a * self._z.imag

    @property
    def electrical_power_w(self) -> float:
        """Power drawn by the winding in the last step, 1.5 (v_d i_d + v_q i_q), W."""
        return self._power

    def phase_currents(self, theta_e: float) -> tuple[float, float]:
        """Phase currents (i_a, i_b), A, at the true electrical angle theta_e (rad)."""
        i_alpha_beta = self._z * complex(math.cos(theta_e), math.sin(theta_e))  # inverse Park
        i_alpha = i_alpha_beta.real
        return i_alpha, _HALF_SQRT3 * i_alpha_beta.imag - 0.5 * i_alpha  # inverse Clarke


class CurrentLoop:
    """SimpleFOC foc_current torque mode: Clarke + Park of the measured phase currents with
    the MEASURED electrical angle, PI on i_q (reference i_q*) and i_d (reference 0).

    Gains by pole-zero cancellation, wc = 2 pi current_bandwidth_hz: kp = L wc (V/A),
    ki = R wc (V/(A s)), so the closed loop is first order with time constant 1 / wc. The
    voltage vector is limited to the circle max_voltage_v with d priority: the q PI's limit
    is sqrt(Vmax^2 - v_d^2), so both integrators respect the voltage actually available."""

    __slots__ = ("_pi_d", "_pi_q", "_v_max", "_v_max_sq", "i_d", "i_q")

    def __init__(self, motor: MotorParams) -> None:
        wc = 2.0 * math.pi * motor.current_bandwidth_hz
        self._v_max = motor.max_voltage_v
        self._v_max_sq = self._v_max * self._v_max
        kp = motor.phase_inductance_h * wc
        ki = motor.phase_resistance_ohm * wc
        self._pi_d = PIController(kp, ki, self._v_max)
        self._pi_q = PIController(kp, ki, self._v_max)
        self.reset()

    def reset(self) -> None:
        self._pi_d.reset()
        self._pi_q.reset()
        self.i_d = 0.0
        self.i_q = 0.0

    def measure(self, i_a: float, i_b: float, theta_e_meas: float) -> None:
        """Update the measured i_d, i_q (A) from phase currents and the measured angle."""
        self.i_d, self.i_q = park(*clarke(i_a, i_b), theta_e_meas)

    def step(
        self, i_q_ref: float, i_a: float, i_b: float, theta_e_meas: float, dt: float
    ) -> tuple[float, float]:
        """Measure, run both PIs over dt s, return the voltage command (v_alpha, v_beta)."""
        # Park and inverse Park share one rotation, as complex space vectors (hot path).
        rotor = complex(math.cos(theta_e_meas), math.sin(theta_e_meas))
        i_dq = complex(i_a, (i_a + 2.0 * i_b) * _INV_SQRT3) * rotor.conjugate()
        i_d = self.i_d = i_dq.real
        i_q = self.i_q = i_dq.imag
        v_d = self._pi_d.step(-i_d, dt)
        pi_q = self._pi_q
        pi_q.limit = math.sqrt(max(self._v_max_sq - v_d * v_d, 1e-12))
        v_alpha_beta = complex(v_d, pi_q.step(i_q_ref - i_q, dt)) * rotor
        return v_alpha_beta.real, v_alpha_beta.imag


class MotorDrive:
    """One motor: CurrentLoop driving MotorElectricalModel, joined to the outer impedance
    loop by one setpoint, i_q* = torque / kt (set_torque)."""

    __slots__ = (
        "_bus_current_a",
        "_i_q_ref",
        "_inv_bus_v",
        "_kt",
        "_pole_pairs",
        "_torque_limit",
        "_torque_nm",
        "loop",
        "model",
    )

    def __init__(self, motor: MotorParams) -> None:
        self.loop = CurrentLoop(motor)
        self.model = MotorElectricalModel(motor)
        self._kt = motor.kt_nm_per_a
        self._torque_limit = motor.torque_limit_nm
        self._pole_pairs = float(motor.pole_pairs)
        self._inv_bus_v = 1.0 / motor.bus_voltage_v
        self.reset()

    def reset(self) -> None:
        self.loop.reset()
        self.model.reset()
        self._i_q_ref = 0.0
        self._torque_nm = 0.0
        self._bus_current_a = 0.0

    def set_torque(self, torque_nm: float) -> None:
        """Command a motor torque (Nm), clamped to +-torque_limit_nm; NaN/inf rejected."""
        if not math.isfinite(torque_nm):
            raise HandModelError(f"torque command must be finite (got {torque_nm})")
        limited = max(-self._torque_limit, min(self._torque_limit, torque_nm))
        self._i_q_ref = limited / self._kt

    @property
    def i_q_ref_a(self) -> float:
        """The q-axis current setpoint, A."""
        return self._i_q_ref

    def step_tick(
        self,
        rotor_angle_rad: float,
        rotor_velocity_rad_s: float,
        measured_angle_rad: float,
        tick_s: float,
        substeps: int,
    ) -> None:
        """Run `substeps` electrical sub-steps over one tick of tick_s s.

        The true rotor angle (rad, mechanical) advances as angle + velocity t within the
        tick; the controller sees measured_angle_rad (the encoder-quantised angle) advanced
        the same way."""
        if not (tick_s > 0.0 and substeps >= 1):
            raise HandModelError(f"need tick_s > 0 and substeps >= 1 (got {tick_s}, {substeps})")
        h = tick_s / substeps
        p = self._pole_pairs
        omega_e = p * rotor_velocity_rad_s
        advance = omega_e * h
        loop, model = self.loop, self.model
        pi_d, pi_q = loop._pi_d, loop._pi_q
        kp, ki = pi_d.kp, pi_d.ki
        if pi_q.kp != kp or pi_q.ki != ki:
            raise HandModelError("step_tick needs the same PI gains on d and q (CurrentLoop's)")
        kdt = ki * h
        # The hot path: CurrentLoop.step driving MotorElectricalModel.step, sub-step for
        # sub-step, with the rotations folded. True and measured angle advance together,
        # so the controller's frame is the rotor's turned by delta = theta - theta_meas for
        # the whole tick: the measured dq current is z e^(j delta) and the commanded voltage
        # reaches the winding's frame turned by e^-j(delta + advance / 2) (the mid-step
        # angle). Both PIs have the same gains, so while no limit acts they are one complex
        # PI on e = j i_q* - z e^(j delta) with integrator w = int_d + j int_q; a sub-step
        # in which a limit acts (v_d or int_d beyond the d limit, v_q or int_q beyond the
        # d-priority circle) runs the two PIs as CurrentLoop.step does. Two rotations per
        # tick instead of three per sub-step: 24 -> 12 us per motor and tick (10 sub-steps,
        # this VM); equal to the composed methods within 1e-11 of each quantity's scale
        # (floating-point rounding, 7e-13 seen: tests/hand_model/test_hand_model_foc.py).
        delta = p * (rotor_angle_rad - measured_angle_rad)
        to_meas = complex(math.cos(delta), math.sin(delta))
        lead = -delta - 0.5 * advance
        to_true = complex(math.cos(lead), math.sin(lead))
        decay, gain = model.prepare(h, omega_e)
        emf = 1j * omega_e * model._lambda
        lim_d, v_max_sq = pi_d.limit, loop._v_max_sq
        ref = 1j * self._i_q_ref
        z = model._z
        w = complex(pi_d._integral, pi_q._integral)
        lim_q = pi_q.limit
        power = model._power
        i_q_sum = 0.0
        power_sum = 0.0
        i_q_before = z.imag
        room = -1.0  # v_max^2 - v_d^2 of the last sub-step if no limit acted in it
        for _ in range(substeps):
            e = ref - z * to_meas
            w_next = w + kdt * e
            v = kp * e + w_next
            v_d, v_q = v.real, v.imag
            room = v_max_sq - v_d * v_d
            w_d, w_q = w_next.real, w_next.imag
            if (
                -lim_d <= v_d <= lim_d
                and -lim_d <= w_d <= lim_d
                and v_q * v_q <= room
                and w_q * w_q <= room
                and room >= 1e-12
            ):
                w = w_next
            else:  # a limit acts: the two PIs apart (CurrentLoop.step)
                room = -1.0
                v_d, int_d = pi_step(e.real, kp, kdt, w.real, lim_d)
                lim_q = math.sqrt(max(v_max_sq - v_d * v_d, 1e-12))  # d priority
                v_q, int_q = pi_step(e.imag, kp, kdt, w.imag, lim_q)
                v = complex(v_d, v_q)
                w = complex(int_d, int_q)
            v_dq = v * to_true  # model.step from here
            z_next = decay * z + gain * (v_dq - emf)
            mean = z + z_next
            power = 0.75 * (v_dq.real * mean.real + v_dq.imag * mean.imag)
            i_q_after = z_next.imag
            i_q_sum += i_q_before + i_q_after
            i_q_before = i_q_after
            power_sum += power
            z = z_next
        if room >= 0.0:
            lim_q = math.sqrt(room)
        model._z = z
        model._power = power
        pi_d._integral, pi_q._integral, pi_q.limit = w.real, w.imag, lim_q
        end = substeps * advance
        theta = p * rotor_angle_rad + end
        loop.measure(*model.phase_currents(theta), p * measured_angle_rad + end)
        self._torque_nm = self._kt * i_q_sum / (2.0 * substeps)
        self._bus_current_a = power_sum / substeps * self._inv_bus_v

    @property
    def torque_nm(self) -> float:
        """Mean electromagnetic torque over the last tick, Nm."""
        return self._torque_nm

    @property
    def i_q_a(self) -> float:
        """Measured q-axis current at the end of the last tick, A."""
        return self.loop.i_q

    @property
    def i_d_a(self) -> float:
        """Measured d-axis current at the end of the last tick, A."""
        return self.loop.i_d

    @property
    def bus_current_a(self) -> float:
        """Mean bus current over the last tick, A: electrical power / bus voltage
        (inverter lossless; negative when regenerating)."""
        return self._bus_current_a


def supply_current_a(params: HandParams, bus_currents_a: Iterable[float]) -> float:
    """Whole-hand supply current, A: quiescent electronics current + the motors' bus currents."""
    return params.motor.quiescent_current_a + sum(bus_currents_a)
