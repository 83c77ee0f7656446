"""Task state machines: each turns time and encoder estimates into one goal per finger.

Tasks share the one impedance core (:mod:`services.coordinator.impedance`); they only decide
targets, gains and phases. Parameters come from a scenario's ``[task]`` table; gains are
either one pair for every finger or one pair per finger. Units are in the names:
``k_n_m``/``b_ns_m`` (Cartesian), ``k_nm_rad``/``b_nms_rad`` (joint space).
``gravity_comp`` (default true) adds the finger model's gravity torque to every command;
``gravity_dir_hand`` (default [0, -1]: hand -Y down) is gravity's direction in the hand frame
(X, Y) for it: on a real robot the arm's kinematics give the hand's orientation (a known
input, not ground truth); shorter than 1 when the finger plane is tilted.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from hand_model.gravity import DOWN_HAND
from hand_model.params import N_FINGERS
from services.coordinator.impedance import FingerEstimate, FingerGoal, pair

_GAIN_KEYS = {
    "cartesian": ("k_n_m", "b_ns_m", "x_d_m"),
    "joint": ("k_nm_rad", "b_nms_rad", "theta_d_rad"),
}
DEFAULT_GAINS = {"cartesian": ((100.0, 100.0), (3.0, 3.0)), "joint": ((1.0, 1.0), (0.02, 0.02))}


def per_finger(value: Any, what: str) -> list[tuple[float, float]]:
    """One pair for every finger, or a list of one pair per finger."""
    if (
        isinstance(value, Sequence)
        and len(value) == N_FINGERS
        and all(isinstance(v, Sequence) for v in value)
    ):
        return [pair(v, f"{what}[{i}]") for i, v in enumerate(value)]
    return [pair(value, what)] * N_FINGERS


def smoothstep(u: float) -> float:
    u = min(1.0, max(0.0, u))
    return u * u * (3.0 - 2.0 * u)


def lerp(a: Sequence[float], b: Sequence[float], s: float) -> tuple[float, float]:
    """The pair a + s (b - a)."""
    v = np.asarray(a) + s * (np.asarray(b) - np.asarray(a))
    return (float(v[0]), float(v[1]))


class Task:
    """Base: a name, a phase, gains per finger, and ``goals(t, estimates)``."""

    name = "task"
    SPACES: tuple[str, ...] = ("cartesian", "joint")  # the impedance spaces it works in
    KNOWN: frozenset[str] = frozenset(
        {"kind", "space", "ramp_s", "gravity_comp", "gravity_dir_hand"}
    )

    def __init__(self, spec: Mapping[str, Any]) -> None:
        unknown = sorted(
            set(spec) - self.KNOWN - set(_GAIN_KEYS["cartesian"] + _GAIN_KEYS["joint"])
        )
        if unknown:
            raise ValueError(f"task {self.name}: unknown parameter {unknown[0]!r}")
        self.space = str(spec.get("space", "cartesian"))
        if self.space not in self.SPACES:
            raise ValueError(f"task {self.name}: space must be {' or '.join(self.SPACES)}")
        k_key, b_key, self.target_key = _GAIN_KEYS[self.space]
        k0, b0 = DEFAULT_GAINS[self.space]
        self.k = per_finger(spec.get(k_key, k0), k_key)
        self.b = per_finger(spec.get(b_key, b0), b_key)
        self.ramp_s = float(spec.get("ramp_s", 0.5))
        self.gravity_comp = bool(spec.get("gravity_comp", True))
        self.down_hand = pair(spec.get("gravity_dir_hand", DOWN_HAND), "gravity_dir_hand")
        if math.hypot(*self.down_hand) > 1.0 + 1e-9:
            raise ValueError(f"task {self.name}: gravity_dir_hand must not be longer than 1")
        self.phase = "start"
        self.start: list[tuple[float, float]] = []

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
        fingers = range(N_FINGERS) if finger < 0 else [finger]
        for f in fingers:
            if f >= N_FINGERS:
                raise ValueError(f"no finger {f}")
            k, b = list(self.k[f]), list(self.b[f])
            for i, n in enumerate(names[:2]):
                k[i] = params.get(n, k[i])
            for i, n in enumerate(names[2:]):
                b[i] = params.get(n, b[i])
            self.k[f], self.b[f] = (k[0], k[1]), (b[0], b[1])

    def goal(self, f: int, target: tuple[float, float]) -> FingerGoal:
        return FingerGoal(self.space, target, self.k[f], self.b[f])

    def ramp(self, t_s: float, a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
        s = smoothstep((t_s - self.t0) / self.ramp_s) if self.ramp_s > 0 else 1.0
        return lerp(a, b, s)

    def goals(self, t_s: float, est: Sequence[FingerEstimate]) -> list[FingerGoal]:
        raise NotImplementedError


class HoldTask(Task):
    """Keep a pose with the given K, B; optional timed setpoint steps.

    ``x_d_m`` / ``theta_d_rad`` per finger (default: where the finger is at the start),
    reached by a smooth ramp over ``ramp_s``; ``steps = [{t_s, finger, x_d_m}, ...]`` jump a
    finger's target at t_s (a step input, for settling tests).

    ``pregrasp_theta_rad`` (per finger, optional): first open to this joint posture over
    ``pregrasp_s`` (joint space, the default joint gains), then ramp from there to the
    targets. A (re)started grasp so begins from a known opened pose whatever a stop left: an
    object resting on the tips falls back, a finger sagged straight onto its joint limit (a
    singular pose, where a Cartesian target cannot bend it) comes back to the approach the
    grasp was made for.
    """

    name = "hold"
    KNOWN = Task.KNOWN | {"steps", "pregrasp_theta_rad", "pregrasp_s"}

    def __init__(self, spec: Mapping[str, Any]) -> None:
        super().__init__(spec)
        self.targets_spec = spec.get(self.target_key)
        self.steps = []
        for i, s in enumerate(spec.get("steps", [])):
            try:
                self.steps.append(
                    (float(s["t_s"]), int(s["finger"]), pair(s[self.target_key], f"steps[{i}]"))
                )
            except (KeyError, TypeError) as e:
                raise ValueError(
                    f"task hold: steps[{i}] needs t_s, finger, {self.target_key}: {e}"
                ) from None
        self.steps.sort()
        pre = spec.get("pregrasp_theta_rad")
        self.pregrasp = per_finger(pre, "pregrasp_theta_rad") if pre is not None else None
        self.pregrasp_s = float(spec.get("pregrasp_s", 0.4))

    def begin(self, t_s: float, est: Sequence[FingerEstimate]) -> None:
        if self.pregrasp is None:
            self.close_from(t_s, est)
            return
        self.t0 = t_s
        self.open_from = [(float(e.theta_rad[0]), float(e.theta_rad[1])) for e in est]
        self.phase = "pregrasp"

    def close_from(self, t_s: float, est: Sequence[FingerEstimate]) -> None:
        """Start the ramp to the targets from where the fingers are now."""
        super().begin(t_s, est)
        self.targets = (
            per_finger(self.targets_spec, self.target_key)
            if self.targets_spec
            else list(self.start)
        )
        self.phase = "ramp"

    def goals(self, t_s: float, est: Sequence[FingerEstimate]) -> list[FingerGoal]:
        if self.phase == "pregrasp":
            s = smoothstep((t_s - self.t0) / self.pregrasp_s) if self.pregrasp_s > 0 else 1.0
            if s < 1.0:
                k, b = DEFAULT_GAINS["joint"]
                return [
                    FingerGoal("joint", lerp(self.open_from[f], self.pregrasp[f], s), k, b)
                    for f in range(N_FINGERS)
                ]
            self.close_from(t_s, est)
        out = []
        stepped = [t for t in self.steps if t[0] <= t_s]
        for f in range(N_FINGERS):
            target = self.ramp(t_s, self.start[f], self.targets[f])
            for _, finger, tgt in stepped:
                if finger == f:
                    target = tgt
            out.append(self.goal(f, target))
        if t_s - self.t0 >= self.ramp_s:
            self.phase = "step" if stepped else "hold"
        return out


class PressTask(Task):
    """One fingertip presses into a surface: x_d ramps to a point past it and stays.

    ``finger`` presses toward ``x_d_m`` (Cartesian) reached over ``ramp_s``; the other
    finger holds its start pose with ``hold_k_n_m`` / ``hold_b_ns_m``.
    """

    name = "press"
    SPACES = ("cartesian",)
    KNOWN = Task.KNOWN | {"finger", "hold_k_n_m", "hold_b_ns_m"}

    def __init__(self, spec: Mapping[str, Any]) -> None:
        super().__init__(spec)
        self.finger = int(spec.get("finger", 0))
        if not 0 <= self.finger < N_FINGERS:
            raise ValueError(f"task press: finger must be 0..{N_FINGERS - 1}")
        if "x_d_m" not in spec:
            raise ValueError("task press: x_d_m (the point past the surface) is required")
        self.press_target = pair(spec["x_d_m"], "x_d_m")
        other = 1 - self.finger
        self.k[other] = pair(spec.get("hold_k_n_m", DEFAULT_GAINS["cartesian"][0]), "hold_k_n_m")
        self.b[other] = pair(spec.get("hold_b_ns_m", DEFAULT_GAINS["cartesian"][1]), "hold_b_ns_m")

    def goals(self, t_s: float, est: Sequence[FingerEstimate]) -> list[FingerGoal]:
        self.phase = "approach" if t_s - self.t0 < self.ramp_s else "press"
        out = []
        for f in range(N_FINGERS):
            target = (
                self.ramp(t_s, self.start[f], self.press_target)
                if f == self.finger
                else self.start[f]
            )
            out.append(self.goal(f, target))
        return out


TASKS: dict[str, type[Task]] = {"hold": HoldTask, "press": PressTask}


def _register_experiments() -> None:
    from services.coordinator import task_coin, task_regrasp
    from services.coordinator import task_experiments as tx

    for cls in (
        tx.PressSweepTask,
        tx.TrajectoryTask,
        tx.SmackSnatchTask,
        task_coin.CoinPickTask,
        task_regrasp.PalmRegraspTask,
    ):
        TASKS[cls.name] = cls


def make_task(spec: Mapping[str, Any]) -> Task:
    if "press_sweep" not in TASKS:  # registered lazily: task_experiments imports this module
        _register_experiments()
    kind = spec.get("kind")
    if kind not in TASKS:
        raise ValueError(f"unknown task kind {kind!r} (known: {', '.join(TASKS)})")
    params = {k: v for k, v in spec.items()}
    return TASKS[kind](params)
