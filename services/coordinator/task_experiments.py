"""Task state machines of the paper's experiments (DESIGN.md section 5).

All of them share the one impedance core; they see only the encoder estimates
(:class:`FingerEstimate`) and time. Registered in :data:`services.coordinator.tasks.TASKS`.

- ``press_sweep``: one fingertip presses into a surface; y_d steps deeper in stages, each
  held for ``stage_s`` (force vs displacement, efficiency, maximum force).
- ``trajectory``: piecewise-linear targets per finger (Cartesian or joint space) with gains
  that change at waypoints (grasps, in-hand rolling, regrasp by palm push, coin pick).
- ``smack_snatch``: zero stiffness until a fingertip is pushed up by ``trigger_m`` relative
  to its free-hanging pose (from the encoders), then stiffness on and the fingers close.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from services.coordinator.impedance import FingerEstimate, FingerGoal, pair
from services.coordinator.tasks import DEFAULT_GAINS, N_FINGERS, Task, per_finger, smoothstep


def press_sweep_schedule(spec: Mapping[str, Any]) -> list[tuple[float, float, float]]:
    """(t_begin_s, t_end_s, y_d_m) of every stage of a press_sweep task table.

    Stage 0 is reached by the approach ramp (``ramp_s``) and held ``stage_s``; each further
    stage starts with a ``step_s`` smooth step from the previous y_d. Shared with the judge,
    which compares the ground-truth fingertip with these commanded y_d.
    """
    ramp = float(spec.get("ramp_s", 0.5))
    stage = float(spec.get("stage_s", 0.3))
    ys = [float(y) for y in spec["y_d_m"]]
    out = []
    for i, y in enumerate(ys):
        t0 = ramp + i * stage
        out.append((t0, t0 + stage, y))
    return out


class PressSweepTask(Task):
    """``finger`` presses at x = ``x_d_m``'s x; y_d = ``y_d_m[i]`` during stage i.

    The approach ramp goes from the start pose to (x_d, y_d[0]) over ``ramp_s``; stage
    changes are smooth steps of ``step_s``. The other finger holds its start pose with
    ``hold_k_n_m`` / ``hold_b_ns_m``.
    """

    name = "press_sweep"
    SPACES = ("cartesian",)
    KNOWN = Task.KNOWN | {"finger", "y_d_m", "stage_s", "step_s", "hold_k_n_m", "hold_b_ns_m"}

    def __init__(self, spec: Mapping[str, Any]) -> None:
        super().__init__(spec)
        self.finger = int(spec.get("finger", 0))
        if not 0 <= self.finger < N_FINGERS:
            raise ValueError(f"task press_sweep: finger must be 0..{N_FINGERS - 1}")
        if "x_d_m" not in spec or not spec.get("y_d_m"):
            raise ValueError("task press_sweep: x_d_m and a non-empty y_d_m list are required")
        self.x_press = pair(spec["x_d_m"], "x_d_m")[0]
        self.schedule = press_sweep_schedule(spec)
        self.step_s = float(spec.get("step_s", 0.05))
        other = 1 - self.finger
        self.k[other] = pair(spec.get("hold_k_n_m", DEFAULT_GAINS["cartesian"][0]), "hold_k_n_m")
        self.b[other] = pair(spec.get("hold_b_ns_m", DEFAULT_GAINS["cartesian"][1]), "hold_b_ns_m")

    def goals(self, t_s: float, est: Sequence[FingerEstimate]) -> list[FingerGoal]:
        t = t_s - self.t0
        first = (self.x_press, self.schedule[0][2])
        if t < self.schedule[0][0]:
            self.phase = "approach"
            target = self.ramp(t_s, self.start[self.finger], first)
        else:
            i = max(j for j, s in enumerate(self.schedule) if s[0] <= t)
            self.phase = f"stage{i}"
            y = self.schedule[i][2]
            if i > 0 and self.step_s > 0:
                u = smoothstep((t - self.schedule[i][0]) / self.step_s)
                y = self.schedule[i - 1][2] + u * (y - self.schedule[i - 1][2])
            target = (self.x_press, y)
        other = 1 - self.finger
        out = [None, None]
        out[self.finger] = self.goal(self.finger, target)
        out[other] = self.goal(other, self.start[other])
        return out  # type: ignore[return-value]


class TrajectoryTask(Task):
    """Piecewise-linear targets and stepwise gains from ``waypoints``.

    ``waypoints = [{t_s, x_d_m | theta_d_rad = [[f0], [f1]], k_n_m?, b_ns_m? (or
    k_nm_rad?, b_nms_rad?), phase?}, ...]`` with increasing t_s: the target of each finger
    moves linearly from one waypoint to the next (from the start pose to the first one);
    gains given at a waypoint take effect from its t_s (one pair or one pair per finger);
    ``phase`` (default ``wp<i>``) is the task phase from that waypoint's t_s on.
    """

    name = "trajectory"
    KNOWN = Task.KNOWN | {"waypoints"}

    def __init__(self, spec: Mapping[str, Any]) -> None:
        super().__init__(spec)
        k_key, b_key, tkey = (
            ("k_n_m", "b_ns_m", "x_d_m")
            if self.space == "cartesian"
            else ("k_nm_rad", "b_nms_rad", "theta_d_rad")
        )
        self.waypoints = []
        last = -1.0
        for i, w in enumerate(spec.get("waypoints", [])):
            try:
                t = float(w["t_s"])
                tgt = per_finger(w[tkey], f"waypoints[{i}].{tkey}")
            except (KeyError, TypeError) as e:
                msg = f"task trajectory: waypoints[{i}] needs t_s and {tkey}: {e}"
                raise ValueError(msg) from None
            if t <= last:
                raise ValueError(f"task trajectory: waypoints[{i}].t_s must increase")
            last = t
            k = per_finger(w[k_key], f"waypoints[{i}].{k_key}") if k_key in w else None
            b = per_finger(w[b_key], f"waypoints[{i}].{b_key}") if b_key in w else None
            self.waypoints.append((t, tgt, k, b, str(w.get("phase", f"wp{i}"))))
        if not self.waypoints:
            raise ValueError("task trajectory: at least one waypoint is required")
        self.k0, self.b0 = list(self.k), list(self.b)

    def goals(self, t_s: float, est: Sequence[FingerEstimate]) -> list[FingerGoal]:
        t = t_s - self.t0
        prev_t, prev = 0.0, list(self.start)
        k, b = list(self.k0), list(self.b0)
        phase = "approach"
        nxt = None
        for wt, tgt, wk, wb, name in self.waypoints:
            if wt <= t:
                prev_t, prev, phase = wt, tgt, name
                k = wk if wk is not None else k
                b = wb if wb is not None else b
            else:
                nxt = (wt, tgt)
                break
        self.phase = phase
        self.k, self.b = list(k), list(b)
        out = []
        for f in range(N_FINGERS):
            if nxt is None:
                target = prev[f]
            else:
                u = (t - prev_t) / (nxt[0] - prev_t)
                a, c = np.asarray(prev[f]), np.asarray(nxt[1][f])
                v = a + u * (c - a)
                target = (float(v[0]), float(v[1]))
            out.append(self.goal(f, target))
        return out


class SmackSnatchTask(Task):
    """Zero stiffness while the hand comes down; close on a contact detected from the
    encoders only.

    ``free_b_ns_m`` damping (default 0.5 N s/m) keeps the stiffness-free fingers from
    swinging; the trigger fires when either fingertip's estimated y exceeds its
    free-hanging y (its pose at the start) by ``trigger_m``. Then ``k_n_m``/``b_ns_m`` come on
    and x_d goes to ``grasp_x_m`` (per finger; inside the object: the grip force is k_x times
    the difference), y_d to the fingertip's y at the trigger plus ``grasp_dy_m``, reached by a
    smooth ramp of ``close_s``. ``free_k_n_m`` (default 0) keeps a little stiffness if wanted.
    """

    name = "smack_snatch"
    SPACES = ("cartesian",)
    KNOWN = Task.KNOWN | {
        "trigger_m",
        "grasp_x_m",
        "grasp_dy_m",
        "close_s",
        "free_k_n_m",
        "free_b_ns_m",
    }

    def __init__(self, spec: Mapping[str, Any]) -> None:
        super().__init__(spec)
        self.trigger_m = float(spec.get("trigger_m", 0.005))
        if self.trigger_m <= 0:
            raise ValueError("task smack_snatch: trigger_m must be > 0")
        gx = spec.get("grasp_x_m", [0.0, 0.0])
        self.grasp_x = [float(gx[0]), float(gx[1])]
        self.grasp_dy = float(spec.get("grasp_dy_m", 0.0))
        self.close_s = float(spec.get("close_s", 0.05))
        self.k_grasp, self.b_grasp = list(self.k), list(self.b)
        self.free_k = per_finger(spec.get("free_k_n_m", (0.0, 0.0)), "free_k_n_m")
        self.free_b = per_finger(spec.get("free_b_ns_m", (0.5, 0.5)), "free_b_ns_m")
        self.t_trigger: float | None = None

    def begin(self, t_s: float, est: Sequence[FingerEstimate]) -> None:
        super().begin(t_s, est)
        self.phase = "free"

    def goals(self, t_s: float, est: Sequence[FingerEstimate]) -> list[FingerGoal]:
        if self.t_trigger is None:
            lift = [float(est[f].x_m[1]) - self.start[f][1] for f in range(N_FINGERS)]
            if max(lift) >= self.trigger_m:
                self.t_trigger = t_s
                self.from_pose = [self.current(e) for e in est]
                self.grasp = [
                    (self.grasp_x[f], self.from_pose[f][1] + self.grasp_dy)
                    for f in range(N_FINGERS)
                ]
                self.phase = "close"
        if self.t_trigger is None:
            return [
                FingerGoal("cartesian", self.start[f], self.free_k[f], self.free_b[f])
                for f in range(N_FINGERS)
            ]
        u = smoothstep((t_s - self.t_trigger) / self.close_s) if self.close_s > 0 else 1.0
        if u >= 1.0:
            self.phase = "hold"
        out = []
        for f in range(N_FINGERS):
            a, c = np.asarray(self.from_pose[f]), np.asarray(self.grasp[f])
            v = a + u * (c - a)
            out.append(
                FingerGoal(
                    "cartesian", (float(v[0]), float(v[1])), self.k_grasp[f], self.b_grasp[f]
                )
            )
        return out
