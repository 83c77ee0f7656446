"""Task kind ``hold``: keep a pose, with timed setpoint steps and an optional pre-grasp."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from qddhand.hand_model.maths import smoothstep
from qddhand.hand_model.params import finger_index
from qddhand.hand_model.tables import array, entry, reject_unknown, require, table, vector
from qddhand.services.coordinator.impedance import FingerEstimate, FingerGoal
from qddhand.services.coordinator.tasks.base import DEFAULT_GAINS, Task, lerp


class HoldTask(Task):
    """Keep a pose with the given K, B; optional timed setpoint steps.

    ``x_d_m`` / ``theta_d_rad`` per finger (default: where the finger is at the start),
    reached by a smooth ramp over ``ramp_s``; ``steps = [{t_s, finger, x_d_m}, ...]`` jump a
    finger's target at t_s (task time, s: a step input, for settling tests).

    ``pregrasp_theta_rad`` (per finger, optional): first open to this joint posture over
    ``pregrasp_s`` (joint space, the default joint gains), then ramp from there to the
    targets. A (re)started grasp so begins from a known opened pose whatever a stop left: an
    object resting on the tips falls back, a finger sagged straight onto its joint limit (a
    singular pose, where a Cartesian target cannot bend it) comes back to the approach the
    grasp was made for.
    """

    name = "hold"
    KNOWN = Task.KNOWN | {"steps", "pregrasp_theta_rad", "pregrasp_s"}

    def __init__(self, spec: Mapping[str, Any], n_fingers: int) -> None:
        super().__init__(spec, n_fingers)
        self.fixed_targets = self.per_finger(spec, "task", self.target_key)
        self.steps = []
        for i, s in enumerate(entry(spec, "task", "steps", [], array, of="tables")):
            spath = f"task.steps[{i}]"
            keys = ("t_s", "finger", self.target_key)
            reject_unknown(table(s, spath), keys, spath)
            require(s, keys, spath)
            self.steps.append(
                (
                    entry(s, spath, "t_s"),
                    entry(s, spath, "finger", check=finger_index, n_fingers=n_fingers),
                    entry(s, spath, self.target_key, check=vector, n=2),
                )
            )
        self.steps.sort()
        # finger -> (from, to, t_s): live targets (set_target), each by its own ramp
        self.live: dict[int, tuple[tuple[float, float] | None, tuple[float, float], float]] = {}
        self.last: dict[int, tuple[float, float]] = {}  # each finger's latest target
        self.pregrasp = self.per_finger(spec, "task", "pregrasp_theta_rad")
        self.pregrasp_s = entry(spec, "task", "pregrasp_s", 0.4, minimum=0.0)

    def set_target(self, finger: int, xy: tuple[float, float], t_s: float) -> None:
        """Finger ``finger``'s fingertip target from now on: ``xy`` (hand frame, m), reached
        by a smoothstep over ``ramp_s`` from its current target (Cartesian space only)."""
        if self.space != "cartesian":
            raise ValueError("set_target moves a Cartesian hold task; this one is joint-space")
        self.live[finger] = (self.last.get(finger), (float(xy[0]), float(xy[1])), t_s)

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
        self.targets = list(self.fixed_targets or self.start)
        self.phase = "ramp"

    def goals(self, t_s: float, est: Sequence[FingerEstimate]) -> list[FingerGoal]:
        if self.phase == "pregrasp":
            s = smoothstep((t_s - self.t0) / self.pregrasp_s) if self.pregrasp_s > 0 else 1.0
            if s < 1.0:
                k, b = DEFAULT_GAINS["joint"]
                return [
                    FingerGoal("joint", lerp(self.open_from[f], self.pregrasp[f], s), k, b)
                    for f in self.fingers
                ]
            self.close_from(t_s, est)
        out = []
        stepped = [t for t in self.steps if t[0] <= t_s]
        for f in self.fingers:
            target = self.ramp(t_s, self.start[f], self.targets[f])
            for _, finger, tgt in stepped:
                if finger == f:
                    target = tgt
            if f in self.live:
                frm, to, t0 = self.live[f]
                if frm is None:  # set before the first step: from where it was headed
                    frm = target
                    self.live[f] = (frm, to, t_s)
                    t0 = t_s
                s = smoothstep((t_s - t0) / self.ramp_s) if self.ramp_s > 0 else 1.0
                target = lerp(frm, to, s)
            self.last[f] = target
            out.append(self.goal(f, target))
        if t_s - self.t0 >= self.ramp_s:
            self.phase = "step" if stepped else "hold"
        return out
