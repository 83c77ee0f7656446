import math
import random

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from qddhand.hand_model.encoder import angle_from_counts, counts_from_angle
from qddhand.hand_model.errors import HandModelError
from qddhand.hand_model.foc import (
    CurrentLoop,
    LowPassFilter,
    MotorDrive,
    MotorElectricalModel,
    PIController,
    clarke,
    inverse_clarke,
    inverse_park,
    park,
    supply_current_a,
)
from qddhand.hand_model.params import DEFAULT_PARAMS

MOTOR = DEFAULT_PARAMS.motor
CPR = DEFAULT_PARAMS.encoder_cpr
value = st.floats(-100.0, 100.0)
angle = st.floats(-50.0, 50.0)
# Documented bound on the locked-rotor 10-90 % rise time: the designed closed loop is first
# order with tau = 1 / (2 pi 500 Hz) = 0.32 ms, so 2.2 tau = 0.70 ms; allow discretisation.
RISE_TIME_BOUND_S = 1.0e-3


@given(a=value, b=value)
def test_clarke_round_trip(a: float, b: float) -> None:
    alpha, beta = clarke(a, b)
    back = inverse_clarke(alpha, beta)
    np.testing.assert_allclose(back, (a, b, -a - b), atol=1e-9)


@given(alpha=value, beta=value, theta=angle)
def test_park_round_trip(alpha: float, beta: float, theta: float) -> None:
    d, q = park(alpha, beta, theta)
    assert math.hypot(d, q) == pytest.approx(math.hypot(alpha, beta), abs=1e-9)
    np.testing.assert_allclose(inverse_park(d, q, theta), (alpha, beta), atol=1e-9)


def test_amplitude_invariance() -> None:
    theta = 0.7
    a, b, _ = inverse_clarke(*inverse_park(0.0, 2.0, theta))
    assert park(*clarke(a, b), theta) == pytest.approx((0.0, 2.0))
    assert max(abs(x) for x in inverse_clarke(*inverse_park(0.0, 2.0, theta))) <= 2.0 + 1e-12


def test_pi_anti_windup_and_reset() -> None:
    pi = PIController(kp=0.5, ki=100.0, limit=1.0)
    for _ in range(10_000):  # long saturation
        assert pi.step(5.0, 1e-3) == 1.0
    # error reverses: output leaves the limit at once instead of unwinding a huge integral
    assert pi.step(-0.5, 1e-3) < 1.0
    pi.reset()
    assert pi.step(0.0, 1e-3) == 0.0
    assert pi.step(1.0, 1e-3) == pytest.approx(0.5 + 0.1)
    for _ in range(100):
        assert pi.step(-10.0, 1e-3) >= -1.0


def test_low_pass_filter() -> None:
    lpf = LowPassFilter(0.01)
    for _ in range(1000):
        y = lpf.step(2.0, 1e-3)
    assert y == pytest.approx(2.0)
    lpf.reset(1.0)
    assert lpf.step(1.0, 1e-3) == 1.0
    assert LowPassFilter(0.0).step(3.0, 1e-3) == 3.0


def test_electrical_model_locked_steady_state() -> None:
    model = MotorElectricalModel(MOTOR)
    for _ in range(100):  # huge dt: exact discretisation stays stable
        model.step(*inverse_park(0.0, 0.5, 0.4), 0.4, 0.0, 1.0)
    assert model.i_q == pytest.approx(0.5 / MOTOR.phase_resistance_ohm)
    assert model.i_d == pytest.approx(0.0, abs=1e-12)
    assert model.torque_nm == pytest.approx(MOTOR.kt_nm_per_a * model.i_q)
    assert model.electrical_power_w == pytest.approx(1.5 * MOTOR.phase_resistance_ohm * 2.5**2)
    i_a, i_b = model.phase_currents(0.4)
    assert park(*clarke(i_a, i_b), 0.4) == pytest.approx((0.0, model.i_q))
    model.reset()
    assert (model.i_d, model.i_q) == (0.0, 0.0)


def test_electrical_model_back_emf_open_circuit_speed() -> None:
    # zero applied voltage while spinning: the winding is shorted through R, L (braking)
    model = MotorElectricalModel(MOTOR)
    omega_e = 7 * 100.0
    for _ in range(1000):
        model.step(0.0, 0.0, 0.0, omega_e, 1e-4)
    assert model.i_q < 0.0  # braking torque
    emf = omega_e * MOTOR.flux_linkage_wb
    r, x = MOTOR.phase_resistance_ohm, omega_e * MOTOR.phase_inductance_h
    assert math.hypot(model.i_d, model.i_q) == pytest.approx(emf / math.hypot(r, x), rel=1e-6)


def run_ticks(drive: MotorDrive, n: int, velocity: float, tick_s: float, substeps: int):
    """Step n ticks from angle 0.3 rad at constant speed; returns the end-of-tick i_q."""
    samples = []
    rotor = 0.3
    for _ in range(n):
        measured = angle_from_counts(counts_from_angle(rotor, CPR), CPR)
        drive.step_tick(rotor, velocity, measured, tick_s, substeps)
        samples.append(drive.i_q_a)
        rotor += velocity * tick_s
    return np.array(samples)


def rise_time_s(samples: np.ndarray, target: float, dt: float) -> float:
    """10-90 % rise time of a monotonic rise sampled every dt s (sample k at (k + 1) dt)."""
    rising = samples[: int(np.argmax(samples >= 0.9 * target)) + 1]
    t = np.arange(1, len(rising) + 1) * dt
    return float(np.interp(0.9 * target, rising, t) - np.interp(0.1 * target, rising, t))


def test_locked_rotor_step_response() -> None:
    drive = MotorDrive(MOTOR)
    drive.set_torque(0.05)
    target = drive.i_q_ref_a
    # 0.1 ms ticks with one sub-step each: the same 10 kHz loop, sampled every sub-step
    samples = run_ticks(drive, 200, 0.0, 1e-4, 1)
    assert np.all(np.diff(samples[:10]) > 0.0)
    assert 0.3e-3 < rise_time_s(samples, target, 1e-4) < RISE_TIME_BOUND_S
    assert samples.max() < 1.10 * target
    assert samples[-1] == pytest.approx(target, rel=1e-4)


def test_spinning_rotor_tracks() -> None:
    drive = MotorDrive(MOTOR)
    drive.set_torque(0.05)
    samples = run_ticks(drive, 20, 100.0, 1e-3, MOTOR.foc_substeps)
    assert samples[-1] == pytest.approx(drive.i_q_ref_a, rel=1e-3)
    assert abs(drive.i_d_a) < 0.01 * drive.i_q_ref_a
    assert drive.torque_nm == pytest.approx(0.05, rel=1e-3)


def test_stall_torque_and_clamp() -> None:
    for command in (0.01, -0.08, 0.11):
        drive = MotorDrive(MOTOR)
        drive.set_torque(command)
        run_ticks(drive, 10, 0.0, 1e-3, MOTOR.foc_substeps)
        assert drive.torque_nm == pytest.approx(command, rel=0.01)
        assert MOTOR.kt_nm_per_a * drive.i_q_a == pytest.approx(command, rel=0.01)
    limit = MOTOR.torque_limit_nm
    for command in (1.0, -5.0):
        drive = MotorDrive(MOTOR)
        drive.set_torque(command)
        assert abs(drive.i_q_ref_a) == pytest.approx(MOTOR.current_limit_a)
        for _ in range(10):
            run_ticks(drive, 1, 0.0, 1e-3, MOTOR.foc_substeps)
            assert abs(drive.torque_nm) <= limit * (1 + 1e-6)
        assert drive.torque_nm == pytest.approx(math.copysign(limit, command), rel=0.01)
    with pytest.raises(HandModelError):
        drive.set_torque(math.nan)


def test_stall_bus_current_is_copper_loss() -> None:
    drive = MotorDrive(MOTOR)
    drive.set_torque(0.1)
    run_ticks(drive, 10, 0.0, 1e-3, MOTOR.foc_substeps)
    copper_w = 1.5 * MOTOR.phase_resistance_ohm * drive.i_q_a**2
    assert drive.bus_current_a == pytest.approx(copper_w / MOTOR.bus_voltage_v, rel=1e-3)
    assert supply_current_a(DEFAULT_PARAMS, [drive.bus_current_a, 0.0]) == pytest.approx(
        MOTOR.quiescent_current_a + drive.bus_current_a
    )
    drive.reset()
    assert (drive.torque_nm, drive.i_q_a, drive.bus_current_a) == (0.0, 0.0, 0.0)


@given(speed=st.floats(300.0, 2000.0), command=st.floats(-0.2, 0.2), theta=angle)
def test_voltage_circle_limit_at_high_speed(speed: float, command: float, theta: float) -> None:
    loop = CurrentLoop(MOTOR)
    model = MotorElectricalModel(MOTOR)
    omega_e = MOTOR.pole_pairs * speed
    h = 1e-4
    for _ in range(50):
        v_alpha, v_beta = loop.step(
            command / MOTOR.kt_nm_per_a, *model.phase_currents(theta), theta, h
        )
        assert math.hypot(v_alpha, v_beta) <= MOTOR.max_voltage_v * (1 + 1e-9)
        model.step(v_alpha, v_beta, theta + 0.5 * omega_e * h, omega_e, h)
        theta += omega_e * h


def reference_tick(drive: MotorDrive, rotor, velocity, measured, *, tick_s, substeps):
    """MotorDrive.step_tick as the composition of its parts (CurrentLoop.step driving
    MotorElectricalModel.step each sub-step): what its folded hot path must equal."""
    h = tick_s / substeps
    p = float(MOTOR.pole_pairs)
    omega_e, theta, theta_meas = p * velocity, p * rotor, p * measured
    advance = omega_e * h
    model = drive.model
    i_q_sum = power_sum = 0.0
    i_q_before = model.i_q
    for _ in range(substeps):
        v = drive.loop.step(drive.i_q_ref_a, *model.phase_currents(theta), theta_meas, h)
        model.step(*v, theta + 0.5 * advance, omega_e, h)
        i_q_sum += i_q_before + model.i_q
        i_q_before = model.i_q
        power_sum += model.electrical_power_w
        theta += advance
        theta_meas += advance
    drive.loop.measure(*model.phase_currents(theta), theta_meas)
    return (MOTOR.kt_nm_per_a * i_q_sum / (2.0 * substeps), power_sum / substeps)


#: MotorDrive.step_tick against its parts: the folded rotations round differently; the
#: worst seen is 7e-13 of the quantity's scale (A, V, Nm, W).
FOLDED_REL = 1e-11


def same(fast: float, ref: float, scale: float) -> bool:
    return abs(fast - ref) <= FOLDED_REL * max(scale, abs(ref))


def test_step_tick_equals_its_parts() -> None:
    """Saturating and small commands, still and fast rotors, 1 and 10 sub-steps: every
    current, torque, power, integrator and the q limit equal to the composed methods but
    for floating-point rounding (the hot path folds their rotations), the voltage limits
    included (a limit acts in about a third of the ticks)."""
    rng = random.Random(1)
    v_max, i_max = MOTOR.max_voltage_v, MOTOR.current_limit_a
    for _ in range(40):
        fast, ref = MotorDrive(MOTOR), MotorDrive(MOTOR)
        rotor = rng.uniform(-10.0, 10.0)
        for k in range(100):
            if k % 20 == 0:
                torque = rng.choice([0.0, rng.uniform(-0.5, 0.5), rng.uniform(-5.0, 5.0)])
                fast.set_torque(torque)
                ref.set_torque(torque)
            velocity = rng.choice([0.0, rng.uniform(-50.0, 50.0), rng.uniform(-800.0, 800.0)])
            measured = rotor + rng.choice([0.0, rng.uniform(-1e-3, 1e-3)])
            substeps = rng.choice([10, 10, 1, 3])
            fast.step_tick(rotor, velocity, measured, 1e-3, substeps)
            torque_nm, power_w = reference_tick(
                ref, rotor, velocity, measured, tick_s=1e-3, substeps=substeps
            )
            rotor += velocity * 1e-3
            power_scale = v_max * i_max
            pairs = [
                (fast.torque_nm, torque_nm, MOTOR.torque_limit_nm),
                (fast.bus_current_a, power_w / MOTOR.bus_voltage_v, power_scale),
                (fast.model.electrical_power_w, ref.model.electrical_power_w, power_scale),
                (fast.model.i_d, ref.model.i_d, i_max),
                (fast.model.i_q, ref.model.i_q, i_max),
                (fast.loop.i_d, ref.loop.i_d, i_max),
                (fast.loop.i_q, ref.loop.i_q, i_max),
                (fast.loop._pi_d._integral, ref.loop._pi_d._integral, v_max),
                (fast.loop._pi_q._integral, ref.loop._pi_q._integral, v_max),
                (fast.loop._pi_q.limit, ref.loop._pi_q.limit, v_max),
            ]
            for i, (a, b, scale) in enumerate(pairs):
                assert same(a, b, scale), (i, a, b)


def test_step_tick_refuses_unequal_axis_gains() -> None:
    drive = MotorDrive(MOTOR)
    drive.loop._pi_q.kp *= 2.0
    with pytest.raises(HandModelError, match="same PI gains"):
        drive.step_tick(0.0, 0.0, 0.0, 1e-3, 10)
