"""The env's observation and action spaces, and what an action commands (pure: no bus, no
clock; docs/how-to/train-a-policy.md).

Observation (a ``Dict``, float32 arrays with one row per finger): what the coordinator sees,
from each finger's encoder reading of the control tick: ``joint_angle_rad`` and
``joint_velocity_rad_s`` (theta = D q from the counts, and the board's velocity estimate),
``motor_current_a`` (measured i_q of both motors), ``task_target_m`` (the fingertip point
the scenario's own task would command now), ``phase`` (the index of that task's phase, in
the order its phases first occur in the episode: press has ``approach`` 0, ``press`` 1) and
``time_s``. With ``privileged=True`` also the ground truth, which the real hand has not:
``truth_fingertip_m``, ``truth_scale_force_n``, ``truth_object_position_m``.

Action (a ``Box``, one row of two per finger), by ``action``:

- ``cartesian`` (default): fingertip targets x_d, m, in the hand frame, tracked by the
  coordinator's Cartesian impedance with the scenario task's gains;
- ``joint``: joint targets theta_d, rad, tracked by the joint impedance (the task's joint
  gains, else 1 N*m/rad and 0.02 N*m*s/rad);
- ``torque``: joint torques, N*m, sent as D^T tau (no gravity compensation).

An action outside the box is clipped to it; every command is then limited as the
coordinator limits its own (the motor torque limit, the vector scaled down). An action of
the wrong shape, of a non-numeric type or with a NaN or infinity raises ValueError naming
the expected space, and nothing is sent.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from qddhand.hand_model.params import HandParams
from qddhand.proto import messages as m
from qddhand.services.coordinator.impedance import FingerEstimate, FingerGoal, ImpedanceCore
from qddhand.services.coordinator.tasks.base import DEFAULT_GAINS, Task

ACTIONS = ("cartesian", "joint", "torque")
#: What each action kind's rows are.
MEANING = {
    "cartesian": "fingertip targets x_d, m",
    "joint": "joint targets theta_d, rad",
    "torque": "joint torques, N*m",
}
#: The most phases ``phase`` counts; later new phases share the last index.
MAX_PHASES = 8
#: Observation bounds, far past what the hand reaches: joint speed, rad/s; measured current
#: over the limit (a transient, noise); a point of the hand frame, m; a force, N.
MAX_SPEED_RAD_S = 500.0
CURRENT_MARGIN = 4.0
MAX_REACH_M = 0.5
MAX_FORCE_N = 1000.0


def _box(low: Any, high: Any) -> gym.spaces.Box:
    return gym.spaces.Box(np.asarray(low, np.float32), np.asarray(high, np.float32))


class ActionMap:
    """The action space of kind ``kind`` for a hand of ``params`` under ``task`` (the
    scenario's: its gains and gravity compensation), and the commands an action gives."""

    def __init__(self, params: HandParams, task: Task, kind: str) -> None:
        if kind not in ACTIONS:
            raise ValueError(f"action {kind!r}: expected one of {', '.join(ACTIONS)}")
        self.kind, self.task = kind, task
        self.core = ImpedanceCore(params)
        fingers = params.fingers
        if kind == "cartesian":  # the reach of each finger around its base
            reach = np.array([[f.link1_m + f.link2_m] * 2 for f in fingers])
            base = np.array([f.base_xy_m for f in fingers])
            low, high = base - reach, base + reach
        elif kind == "joint":
            low = np.array([f.joint_lower_rad for f in fingers])
            high = np.array([f.joint_upper_rad for f in fingers])
        else:  # the joint torques whose motor torques stay within the limit
            to_joint = self.core.diff.joint_torque_from_motor_torque
            d_inv_t = np.column_stack([to_joint(e) for e in np.eye(2)])
            bound = np.abs(d_inv_t).sum(axis=1) * self.core.torque_limit_nm
            high = np.tile(bound, (len(fingers), 1))
            low = -high
        self.space = _box(low, high)
        self.gains = [self._gains(f) for f in range(len(fingers))]

    def _gains(self, f: int) -> tuple[tuple[float, float], tuple[float, float]]:
        if self.kind == self.task.space:
            return self.task.k[f], self.task.b[f]
        return DEFAULT_GAINS.get(self.kind, ((0.0, 0.0), (0.0, 0.0)))

    def check(self, action: Any) -> np.ndarray:
        """The action as float64 rows, clipped to the box; ValueError naming the space."""
        space = f"a Box of shape {self.space.shape} ({MEANING[self.kind]}, one row per finger)"
        try:
            a = np.asarray(action)
        except Exception as e:  # an object numpy cannot read as an array
            raise ValueError(
                f"action: expected {space}, got {type(action).__name__} ({e})"
            ) from None
        if a.dtype.kind not in "iuf":
            raise ValueError(f"action: expected {space} (real numbers), got dtype {a.dtype}")
        if a.shape != self.space.shape:
            raise ValueError(f"action: expected {space}, got shape {a.shape}")
        a = a.astype(np.float64)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action: expected {space}, got a NaN or infinite value")
        return np.clip(a, self.space.low, self.space.high)

    def torques(self, f: int, est: FingerEstimate, row: np.ndarray) -> tuple[float, float]:
        """Finger ``f``'s motor torque commands for its action row, Nm."""
        if self.kind == "torque":
            return self.core.motor_torques(row)
        k, b = self.gains[f]
        goal = FingerGoal(self.kind, (float(row[0]), float(row[1])), k, b)
        return self.core.torques(f, est, goal, self.task.gravity_comp, self.task.down_hand)


class Observer:
    """The observation space of a hand of ``n_fingers`` (``n_objects`` in the ground truth)
    and each observation, from the estimates and the scenario task run alongside."""

    def __init__(
        self, params: HandParams, n_objects: int, duration_s: float, privileged: bool
    ) -> None:
        pairs = (params.n_fingers, 2)

        def within(bound: float, shape: tuple[int, ...] = pairs) -> gym.spaces.Box:
            return _box(np.full(shape, -bound), np.full(shape, bound))

        spaces: dict[str, gym.spaces.Space] = {
            "joint_angle_rad": within(np.pi),
            "joint_velocity_rad_s": within(MAX_SPEED_RAD_S),
            "motor_current_a": within(CURRENT_MARGIN * params.motor.current_limit_a),
            "task_target_m": within(MAX_REACH_M),
            "phase": gym.spaces.Discrete(MAX_PHASES),
            "time_s": _box([0.0], [duration_s]),
        }
        if privileged:
            spaces["truth_fingertip_m"] = within(MAX_REACH_M)
            spaces["truth_scale_force_n"] = within(MAX_FORCE_N, (1,))
            spaces["truth_object_position_m"] = within(MAX_REACH_M * 10, (n_objects, 3))
        self.space = gym.spaces.Dict(spaces)
        self.privileged = privileged
        self.phases: dict[str, int] = {}

    def reset(self) -> None:
        self.phases = {}

    def phase_index(self, phase: str) -> int:
        return self.phases.setdefault(phase, min(len(self.phases), MAX_PHASES - 1))

    def observe(
        self,
        t_s: float,
        *,
        encoders: Sequence[m.EncoderReading],
        est: Sequence[FingerEstimate],
        targets: Sequence[np.ndarray],
        phase: str,
        truth: m.GroundTruth | None,
    ) -> dict[str, Any]:
        f32 = np.float32
        obs: dict[str, Any] = {
            "joint_angle_rad": np.array([e.theta_rad for e in est], f32),
            "joint_velocity_rad_s": np.array([e.thetadot_rad_s for e in est], f32),
            "motor_current_a": np.array([e.i_q_a for e in encoders], f32),
            "task_target_m": np.array(targets, f32),
            "phase": self.phase_index(phase),
            "time_s": np.array([t_s], f32),
        }
        if self.privileged and truth is not None:
            obs["truth_fingertip_m"] = np.array(truth.fingertip_m, f32)
            obs["truth_scale_force_n"] = np.array([truth.scale_force_n], f32)
            obs["truth_object_position_m"] = np.array(
                [o.position_m for o in truth.objects], f32
            ).reshape(-1, 3)
        return obs


def goals_of(task: Task, t_s: float, est: Sequence[FingerEstimate]) -> list[FingerGoal]:
    """The scenario task's goals now (it begins at the first call)."""
    if not task.start:
        task.begin(t_s, est)
    return task.goals(t_s, est)
