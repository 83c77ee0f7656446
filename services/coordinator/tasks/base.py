"""The base of every task: gains per finger, the approach ramp, live gain changes.

Parameters come from a scenario's ``[task]`` table (or a control request's parameters), all
checked by :mod:`qddhand.hand_model.tables` with paths ``task.<key>``; gains are either one pair for
every finger or one pair per finger of the hand (its ``n_fingers``). Units are in the
names: ``k_n_m``/``b_ns_m`` (Cartesian), ``k_nm_rad``/``b_nms_rad`` (joint space).
``gravity_comp`` (default true) adds the finger model's gravity torque to every command;
``gravity_dir_hand`` (default [0, -1]: hand -Y down) is gravity's direction in the hand
frame (X, Y) for it: on a real robot the arm's kinematics give the hand's orientation (a
known input, not ground truth); shorter than 1 when the finger plane is tilted.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from qddhand.hand_model.errors import TableError
from qddhand.hand_model.gravity import DOWN_HAND
from qddhand.hand_model.maths import smoothstep
from qddhand.hand_model.tables import boolean, choice, entry, is_array, reject_unknown, vector
from qddhand.scenarios.schedules import ramp_s
from qddhand.services.coordinator.impedance import FingerEstimate, FingerGoal

GAIN_KEYS = {  # stiffness, damping and target keys of each impedance space
    "cartesian": ("k_n_m", "b_ns_m", "x_d_m"),
    "joint": ("k_nm_rad", "b_nms_rad", "theta_d_rad"),
}
DEFAULT_GAINS = {"cartesian": ((100.0, 100.0), (3.0, 3.0)), "joint": ((1.0, 1.0), (0.02, 0.02))}


def per_finger(value: Any, path: str, n_fingers: int, **bounds: float) -> list[tuple[float, ...]]:
    """One pair for every finger, or an array of one pair per finger of an ``n_fingers``
    hand (numbers within ``bounds``, see :func:`qddhand.hand_model.tables.number`)."""
    if is_array(value) and value and all(is_array(v) for v in value):
        if len(value) != n_fingers:
            raise TableError(
                f"{path} must be one pair, or one pair per finger: {n_fingers} for this hand"
                f" (got {len(value)})"
            )
        return [vector(v, f"{path}[{i}]", 2, **bounds) for i, v in enumerate(value)]
    return [vector(value, path, 2, **bounds)] * n_fingers


def lerp(a: Sequence[float], b: Sequence[float], s: float) -> tuple[float, float]:
    """The pair a + s (b - a)."""
    v = np.asarray(a) + s * (np.asarray(b) - np.asarray(a))
    return (float(v[0]), float(v[1]))


class Task:
    """Base: a name, a phase, gains per finger of an ``n_fingers`` hand, and
    ``goals(t, estimates)`` (one estimate and one goal per finger)."""

    name = "task"
    SPACES: tuple[str, ...] = ("cartesian", "joint")  # the impedance spaces it works in
    KNOWN: frozenset[str] = frozenset(
        {"kind", "space", "ramp_s", "gravity_comp", "gravity_dir_hand"}
    )

    def __init__(self, spec: Mapping[str, Any], n_fingers: int) -> None:
        reject_unknown(spec, self.KNOWN | set(GAIN_KEYS["cartesian"] + GAIN_KEYS["joint"]), "task")
        self.n_fingers = n_fingers
        self.fingers = range(n_fingers)
        self.space = entry(spec, "task", "space", "cartesian", choice, options=self.SPACES)
        self.k_key, self.b_key, self.target_key = GAIN_KEYS[self.space]
        k0, b0 = DEFAULT_GAINS[self.space]
        self.k = self.per_finger(spec, "task", self.k_key, k0, minimum=0.0)
        self.b = self.per_finger(spec, "task", self.b_key, b0, minimum=0.0)
        self.ramp_s = ramp_s(spec)
        self.gravity_comp = entry(spec, "task", "gravity_comp", True, boolean)
        self.down_hand = entry(spec, "task", "gravity_dir_hand", DOWN_HAND, vector, n=2)
        if math.hypot(*self.down_hand) > 1.0 + 1e-9:
            raise TableError(
                f"task.gravity_dir_hand must not be longer than 1 (got {list(self.down_hand)})"
            )
        self.phase = "start"
        self.start: list[tuple[float, float]] = []

    def per_finger(
        self, t: Mapping[str, Any], path: str, key: str, default: Any = None, **bounds: float
    ) -> list[tuple[float, ...]] | None:
        """Key ``key`` of table ``t`` (at ``path``) as one pair per finger (:func:`per_finger`);
        None when it is absent with no default."""
        return entry(t, path, key, default, per_finger, n_fingers=self.n_fingers, **bounds)

    def begin(self, t_s: float, est: Sequence[FingerEstimate]) -> None:
        """Called once with the first estimates."""
        self.t0 = t_s
        self.start = [self.current(e) for e in est]

    def current(self, e: FingerEstimate) -> tuple[float, float]:
        v = e.x_m if self.space == "cartesian" else e.theta_rad
        return (float(v[0]), float(v[1]))

    def set_gains(self, finger: int, params: Mapping[str, float]) -> None:
        """Live change of stiffness/damping: k_x,k_y,b_x,b_y (cartesian) or k1,k2,b1,b2."""
        names = (
            ("k_x", "k_y", "b_x", "b_y") if self.space == "cartesian" else ("k1", "k2", "b1", "b2")
        )
        unknown = sorted(set(params) - set(names))
        if unknown:
            raise ValueError(
                f"unknown gain {unknown[0]!r} for {self.space} space ({', '.join(names)})"
            )
        if any(v < 0 for v in params.values()):
            raise ValueError("gains must be >= 0")
        fingers = self.fingers if finger < 0 else [finger]
        for f in fingers:
            if f >= self.n_fingers:
                raise ValueError(f"no finger {f} (this hand has {self.n_fingers})")
            k, b = list(self.k[f]), list(self.b[f])
            for i, n in enumerate(names[:2]):
                k[i] = params.get(n, k[i])
            for i, n in enumerate(names[2:]):
                b[i] = params.get(n, b[i])
            self.k[f], self.b[f] = (k[0], k[1]), (b[0], b[1])

    def set_target(self, finger: int, xy: tuple[float, float], t_s: float) -> None:
        """A live fingertip target (the ``set_target`` control request); only a Cartesian
        hold task takes one."""
        raise ValueError(
            f"task {self.name} takes no live fingertip target: start a Cartesian hold task "
            "first (set_task hold)"
        )

    def goal(self, f: int, target: tuple[float, float]) -> FingerGoal:
        return FingerGoal(self.space, target, self.k[f], self.b[f])

    def ramp(self, t_s: float, a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
        """a to b by a smoothstep over ``ramp_s`` from the task's start."""
        s = smoothstep((t_s - self.t0) / self.ramp_s) if self.ramp_s > 0 else 1.0
        return lerp(a, b, s)

    def goals(self, t_s: float, est: Sequence[FingerEstimate]) -> list[FingerGoal]:
        raise NotImplementedError
