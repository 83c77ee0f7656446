"""Impedance control laws (paper eqs.) and the static fingertip force capability."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from qddhand.hand_model.errors import HandModelError
from qddhand.hand_model.kinematics import FingerKinematics
from qddhand.hand_model.params import HandParams
from qddhand.hand_model.transmission import Differential


def cartesian_impedance(  # noqa: PLR0917 (paper order; positional API)
    jacobian: np.ndarray,
    x: Sequence[float],
    xdot: Sequence[float],
    x_d: Sequence[float],
    k_diag: Sequence[float],
    b_diag: Sequence[float],
) -> np.ndarray:
    """Joint torques tau_theta = J^T (K (x_d - x) - B xdot), Nm.

    Positions m, velocities m/s, K = diag(k_diag) N/m, B = diag(b_diag) N s/m."""
    force_n = np.asarray(k_diag, dtype=float) * (
        np.asarray(x_d, dtype=float) - np.asarray(x, dtype=float)
    ) - np.asarray(b_diag, dtype=float) * np.asarray(xdot, dtype=float)
    return np.asarray(jacobian, dtype=float).T @ force_n


def joint_impedance(
    theta: Sequence[float],
    thetadot: Sequence[float],
    theta_d: Sequence[float],
    k_diag: Sequence[float],
    b_diag: Sequence[float],
) -> np.ndarray:
    """Joint torques tau_theta = K (theta_d - theta) - B thetadot, Nm.

    Angles rad, rates rad/s, K = diag(k_diag) Nm/rad, B = diag(b_diag) Nm s/rad."""
    return np.asarray(k_diag, dtype=float) * (
        np.asarray(theta_d, dtype=float) - np.asarray(theta, dtype=float)
    ) - np.asarray(b_diag, dtype=float) * np.asarray(thetadot, dtype=float)


def motor_torque_per_fingertip_force(
    params: HandParams, finger_index: int, theta: Sequence[float], direction: Sequence[float]
) -> np.ndarray:
    """Static motor torques (Nm per N) for a unit fingertip force along `direction`.

    F = f u needs tau_theta = J^T F (virtual work) and tau_q = D^T tau_theta."""
    u = np.asarray(direction, dtype=float)
    norm = float(np.hypot(u[0], u[1])) if u.shape == (2,) else 0.0
    if not norm > 0.0 or not math.isfinite(norm):
        raise HandModelError(f"direction must be a non-zero 2-vector (got {direction!r})")
    jacobian = FingerKinematics.from_params(params.fingers[finger_index]).jacobian(theta)
    return Differential.from_params(params).D.T @ (jacobian.T @ (u / norm))


def max_fingertip_force_n(
    params: HandParams, finger_index: int, theta: Sequence[float], direction: Sequence[float]
) -> float:
    """Largest static force (N) the fingertip can exert purely along `direction` (hand
    frame) with every |tau_q_i| <= the motor torque limit.

    The feasible torques are a box; the ray tau_q = f g leaves it on the edge of the most
    loaded motor, so f = limit / max|g_i|. math.inf if no motor is loaded (a singular
    posture where the links carry that force)."""
    per_newton = motor_torque_per_fingertip_force(params, finger_index, theta, direction)
    worst = float(np.max(np.abs(per_newton)))
    if worst == 0.0:
        return math.inf
    return params.motor.torque_limit_nm / worst
