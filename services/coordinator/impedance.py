"""The one impedance core every task shares: encoders in, motor torque commands out.

Sees the hand only through encoder counts and velocity estimates (as on the real hand):
q = counts * 2 pi / CPR, theta = D q, x = FK(theta), xdot = J thetadot. Cartesian
(tau = J^T (K (x_d - x) - B xdot)) or joint-space (tau = K (theta_d - theta) - B thetadot)
impedance plus the model's gravity torque (optional; gravity's direction in the hand frame
comes from the task), then tau_q = D^T tau_theta, scaled
down as a vector when a motor would exceed its torque limit.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from qddhand.hand_model.gravity import DOWN_HAND, gravity_torque_nm
from qddhand.hand_model.impedance import cartesian_impedance, joint_impedance
from qddhand.hand_model.kinematics import FingerKinematics
from qddhand.hand_model.params import HandParams
from qddhand.hand_model.transmission import Differential
from qddhand.proto.messages import EncoderReading

SPACES = ("cartesian", "joint")


@dataclasses.dataclass(frozen=True)
class FingerEstimate:
    """One finger's state as estimated from its encoders."""

    theta_rad: np.ndarray
    thetadot_rad_s: np.ndarray
    x_m: np.ndarray
    xdot_m_s: np.ndarray
    jacobian: np.ndarray


@dataclasses.dataclass(frozen=True)
class FingerGoal:
    """What the impedance core should do with one finger this step.

    ``space`` cartesian: target = x_d (m, hand frame), k in N/m, b in N*s/m;
    ``space`` joint: target = theta_d (rad), k in N*m/rad, b in N*m*s/rad.
    """

    space: str
    target: tuple[float, float]
    k: tuple[float, float]
    b: tuple[float, float]

    def __post_init__(self) -> None:
        if self.space not in SPACES:
            raise ValueError(f"space must be one of {SPACES} (got {self.space!r})")
        for name in ("target", "k", "b"):
            v = getattr(self, name)
            if len(v) != 2 or not all(math.isfinite(x) for x in v):
                raise ValueError(f"{name} must be 2 finite numbers (got {v!r})")
        if min(self.k) < 0 or min(self.b) < 0:
            raise ValueError("stiffness and damping must be >= 0")


#: The longest prediction, s: older readings halt the task long before (the coordinator's
#: stale limits), and a speed estimate says little about 20 ms ahead.
MAX_HORIZON_S = 0.02


def loop_delay_s(age_s: float) -> float:
    """The delay from a reading's sampling to its command's effect, s, from the reading's
    age when the command is computed (``age_s``, on the stamp clock): the way back (command
    to board to the world) assumed as long as the way in, so twice the age, within
    [0, :data:`MAX_HORIZON_S`]. 0 in lockstep (every reading is the tick's own); a few ms
    across a network, whose delay would otherwise take the impedance's phase margin
    (docs/design.md §4, Delay)."""
    return min(max(2.0 * age_s, 0.0), MAX_HORIZON_S)


class ImpedanceCore:
    """Estimation and the impedance law for every finger of one hand."""

    def __init__(self, params: HandParams) -> None:
        self.params = params
        self.diff = Differential.from_params(params)
        self.kin = [FingerKinematics.from_params(f) for f in params.fingers]
        self.rad_per_count = 2.0 * math.pi / params.encoder_cpr
        self.torque_limit_nm = params.motor.torque_limit_nm

    def estimate(self, finger: int, enc: EncoderReading, horizon_s: float = 0.0) -> FingerEstimate:
        """The finger's state from ``enc``, its angles predicted ``horizon_s`` ahead at the
        estimated speed (theta + thetadot * horizon): where the finger will be when the
        command takes effect (:func:`loop_delay_s`)."""
        q = np.array(enc.counts, dtype=float) * self.rad_per_count
        theta = self.diff.joint_from_motor(q)
        thetadot = self.diff.joint_from_motor(enc.velocity_rad_s)
        if horizon_s > 0.0:
            theta = theta + thetadot * horizon_s
        kin = self.kin[finger]
        jac = kin.jacobian(theta)
        return FingerEstimate(theta, thetadot, kin.fk(theta), jac @ thetadot, jac)

    def target_point(self, finger: int, goal: FingerGoal) -> np.ndarray:
        """The goal as a fingertip point (x_d, or FK(theta_d) for joint space)."""
        if goal.space == "cartesian":
            return np.asarray(goal.target, dtype=float)
        return self.kin[finger].fk(goal.target)

    def torques(
        self,
        finger: int,
        est: FingerEstimate,
        goal: FingerGoal,
        gravity_comp: bool = True,
        down_hand: Sequence[float] = DOWN_HAND,
    ) -> tuple[float, float]:
        """Motor torque commands, Nm, clamped to the torque limit; ``down_hand``: gravity's
        direction in the hand frame (X, Y) for the compensation."""
        if goal.space == "cartesian":
            tau_theta = cartesian_impedance(
                est.jacobian, est.x_m, est.xdot_m_s, goal.target, goal.k, goal.b
            )
        else:
            tau_theta = joint_impedance(
                est.theta_rad, est.thetadot_rad_s, goal.target, goal.k, goal.b
            )
        if gravity_comp:
            tau_theta = tau_theta + gravity_torque_nm(
                self.params.fingers[finger], est.theta_rad, down_hand=down_hand
            )
        return self.motor_torques(tau_theta)

    def motor_torques(self, tau_theta: Sequence[float]) -> tuple[float, float]:
        """Motor torque commands of joint torques ``tau_theta`` (N*m), Nm: D^T tau_theta,
        scaled down as a vector to the torque limit."""
        tau_q = self.diff.motor_torque_from_joint_torque(tau_theta)
        # saturate the vector, not each motor, so the fingertip force keeps its direction
        peak = max(abs(tau_q[0]), abs(tau_q[1]))
        scale = self.torque_limit_nm / peak if peak > self.torque_limit_nm else 1.0
        return (float(tau_q[0] * scale), float(tau_q[1] * scale))
