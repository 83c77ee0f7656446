"""Task kind ``trajectory``: piecewise-linear targets per finger (Cartesian or joint space)
with gains that change at waypoints (grasps, in-hand rolling, form closure)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from qddhand.hand_model.errors import TableError
from qddhand.hand_model.tables import array, entry, reject_unknown, require, string, table
from qddhand.services.coordinator.impedance import FingerEstimate, FingerGoal
from qddhand.services.coordinator.tasks.base import Task


class TrajectoryTask(Task):
    """Piecewise-linear targets and stepwise gains from ``waypoints``.

    ``waypoints = [{t_s, x_d_m | theta_d_rad = [[f0], [f1], ...], k_n_m?, b_ns_m? (or
    k_nm_rad?, b_nms_rad?), phase?}, ...]`` with increasing t_s (task time, s): the target
    of each finger moves linearly from one waypoint to the next (from the start pose to the
    first one); gains given at a waypoint take effect from its t_s (one pair or one pair per
    finger); ``phase`` (default ``wp<i>``) is the task phase from that waypoint's t_s on.
    """

    name = "trajectory"
    KNOWN = Task.KNOWN | {"waypoints"}

    def __init__(self, spec: Mapping[str, Any], n_fingers: int) -> None:
        super().__init__(spec, n_fingers)
        require(spec, ("waypoints",), "task")
        self.waypoints = []
        waypoints = entry(spec, "task", "waypoints", check=array, of="tables", non_empty=True)
        for i, w in enumerate(waypoints):
            wpath = f"task.waypoints[{i}]"
            keys = ("t_s", "phase", self.target_key, self.k_key, self.b_key)
            reject_unknown(table(w, wpath), keys, wpath)
            require(w, ("t_s", self.target_key), wpath)
            t = entry(w, wpath, "t_s", minimum=0.0)
            if self.waypoints and t <= self.waypoints[-1][0]:
                raise TableError(
                    f"{wpath}.t_s must increase (got {t} after {self.waypoints[-1][0]})"
                )
            self.waypoints.append(
                (
                    t,
                    self.per_finger(w, wpath, self.target_key),
                    self.per_finger(w, wpath, self.k_key, minimum=0.0),
                    self.per_finger(w, wpath, self.b_key, minimum=0.0),
                    entry(w, wpath, "phase", f"wp{i}", string),
                )
            )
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
        for f in self.fingers:
            if nxt is None:
                target = prev[f]
            else:
                u = (t - prev_t) / (nxt[0] - prev_t)
                a, c = np.asarray(prev[f]), np.asarray(nxt[1][f])
                v = a + u * (c - a)
                target = (float(v[0]), float(v[1]))
            out.append(self.goal(f, target))
        return out
