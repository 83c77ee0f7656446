"""Static press model of the supply current and of the force / supply-current efficiency.

At stall the only loss modelled is copper loss: per motor P = 1.5 R i_q^2 with
i_q = tau_q / kt, drawn from the bus as P / V. The electronics add a constant quiescent
current I0, so I_supply = I0 + c F^2 / V and F / I_supply peaks at F* = sqrt(I0 V / c)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from qddhand.hand_model.foc import supply_current_a
from qddhand.hand_model.impedance import motor_torque_per_fingertip_force
from qddhand.hand_model.params import HandParams


def _copper_loss_w_per_n2(
    params: HandParams, finger_index: int, theta: Sequence[float], direction: Sequence[float]
) -> float:
    """c in P_copper = c F^2 (W/N^2) for a static fingertip force along `direction`."""
    motor = params.motor
    per_newton_a = motor_torque_per_fingertip_force(params, finger_index, theta, direction)
    per_newton_a = per_newton_a / motor.kt_nm_per_a
    return 1.5 * motor.phase_resistance_ohm * float(np.dot(per_newton_a, per_newton_a))


def static_press_supply_current_a(
    params: HandParams,
    finger_index: int,
    theta: Sequence[float],
    direction: Sequence[float],
    force_n: float,
) -> float:
    """Whole-hand supply current (A) while one finger holds force_n (N) along `direction`."""
    c = _copper_loss_w_per_n2(params, finger_index, theta, direction)
    bus_a = c * force_n * force_n / params.motor.bus_voltage_v
    return supply_current_a(params, (bus_a,))


def peak_efficiency_force_n(
    params: HandParams, finger_index: int, theta: Sequence[float], direction: Sequence[float]
) -> float:
    """Force (N) maximising force / supply current: sqrt(I0 V / c)."""
    c = _copper_loss_w_per_n2(params, finger_index, theta, direction)
    motor = params.motor
    return math.sqrt(motor.quiescent_current_a * motor.bus_voltage_v / c)
