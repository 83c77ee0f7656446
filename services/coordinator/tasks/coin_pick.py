"""Task kind ``coin_pick``: at a table edge (docs/design.md §5, experiment 7; the paper's
coin figure).

The arm holds the hand beside the table with hand X along the table's normal (up): finger 1
above the table top, on the coin; finger 0 below the table top, under it. Cartesian
impedance only; every decision comes from the encoder estimates:

- ``approach``: both x_d close toward each other at ``close_speed_m_s``; a finger is in
  contact once its tip lags its closing target by ``contact_m`` (it is blocked); its x_d
  then stays ``normal_force_n / k_x`` past the contact point (below the coin's top for
  finger 1, above the underside for finger 0): a constant normal force.
- ``slide``: once both touch, y_d of both moves toward the palm (+Y) at
  ``slide_speed_m_s``; the coin slides with finger 1, finger 0 drags along the underside.
- ``hold``: finger 0 rose ``edge_m`` past its contact: it has passed the edge (found
  without knowing where it is); y_d stops for ``hold_s``.
- ``pinch``: finger 0 closes again, its y_d moving ``pinch_dy_m`` toward the palm at the
  same speed (it rounds the table's edge), until contact (the coin's overhanging
  underside); then both fingers squeeze with ``pinch_force_n``.
- ``lift``: both targets move by ``lift_m`` (hand frame) over ``lift_s``; then ``done``.
  The two contacts are offset along the coin (finger 0 had to round the edge), so the
  pinched coin turns until the line between the tips is normal to it (about 25 deg).
- ``no_edge``: ``slide_max_m`` slid without an edge: targets stay where they are.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from qddhand.hand_model.errors import TableError
from qddhand.hand_model.maths import smoothstep
from qddhand.hand_model.tables import entry, vector
from qddhand.services.coordinator.impedance import FingerEstimate, FingerGoal
from qddhand.services.coordinator.tasks.base import Task

CLOSING = (1.0, -1.0)  # finger 0 (at -X) closes toward +X, finger 1 toward -X
TABLE, COIN = 0, 1  # finger 0 stays on the table, finger 1 moves the coin
MAX_CLOSE_M = 0.06  # a closing target never runs further than this from where it started


class CoinPickTask(Task):
    name = "coin_pick"
    SPACES = ("cartesian",)
    KNOWN = Task.KNOWN | {
        "close_speed_m_s",
        "contact_m",
        "normal_force_n",
        "slide_speed_m_s",
        "slide_max_m",
        "edge_m",
        "hold_s",
        "pinch_dy_m",
        "pinch_force_n",
        "lift_m",
        "lift_s",
    }

    def __init__(self, spec: Mapping[str, Any], n_fingers: int) -> None:
        super().__init__(spec, n_fingers)
        if n_fingers != len(CLOSING):
            raise TableError(
                f"task.kind coin_pick needs a hand of {len(CLOSING)} fingers, one each side of"
                f" the table's edge (this hand has {n_fingers})"
            )
        self.close_speed = entry(spec, "task", "close_speed_m_s", 0.05, positive=True)
        self.contact_m = entry(spec, "task", "contact_m", 0.003, positive=True)
        self.normal_n = entry(spec, "task", "normal_force_n", (1.0, 1.0), vector, n=2, minimum=0.0)
        self.slide_speed = entry(spec, "task", "slide_speed_m_s", 0.04, minimum=0.0)
        self.slide_max = entry(spec, "task", "slide_max_m", 0.05, minimum=0.0)
        self.edge_m = entry(spec, "task", "edge_m", 0.0015, minimum=0.0)
        self.hold_s = entry(spec, "task", "hold_s", 0.1, minimum=0.0)
        self.pinch_dy = entry(spec, "task", "pinch_dy_m", 0.004, minimum=0.0)
        self.pinch_n = entry(spec, "task", "pinch_force_n", 1.5, minimum=0.0)
        self.lift = entry(spec, "task", "lift_m", (0.015, 0.015), vector, n=2)
        self.lift_s = entry(spec, "task", "lift_s", 0.3, minimum=0.0)

    def begin(self, t_s: float, est: Sequence[FingerEstimate]) -> None:
        super().begin(t_s, est)
        self.target = [list(s) for s in self.start]
        self.contact_x: list[float | None] = [None, None]
        self._to(t_s, "approach")
        self.close_from = [s[0] for s in self.start]

    def _to(self, t_s: float, phase: str) -> None:
        self.phase, self.t_phase = phase, t_s

    def _press_x(self, f: int, x_contact: float, force_n: float) -> float:
        """x_d that holds ``force_n`` against a surface touched at ``x_contact``."""
        return x_contact + CLOSING[f] * force_n / self.k[f][0]

    def _close(self, f: int, t_s: float, x_m: float) -> bool:
        """Move finger f's x_d toward the other finger; True once it is blocked."""
        travel = min(self.close_speed * (t_s - self.t_phase), MAX_CLOSE_M)
        self.target[f][0] = self.close_from[f] + CLOSING[f] * travel
        return CLOSING[f] * (self.target[f][0] - x_m) > self.contact_m

    def goals(self, t_s: float, est: Sequence[FingerEstimate]) -> list[FingerGoal]:
        x = [(float(e.x_m[0]), float(e.x_m[1])) for e in est]
        dt = t_s - self.t_phase
        if self.phase == "approach":
            for f in self.fingers:
                if self.contact_x[f] is None and self._close(f, t_s, x[f][0]):
                    self.contact_x[f] = x[f][0]
                    self.target[f][0] = self._press_x(f, x[f][0], self.normal_n[f])
            if None not in self.contact_x:
                self.slide_from = [t[1] for t in self.target]
                self._to(t_s, "slide")
        elif self.phase == "slide":
            slid = min(self.slide_speed * dt, self.slide_max)
            for f in self.fingers:
                self.target[f][1] = self.slide_from[f] + slid
            if CLOSING[TABLE] * (x[TABLE][0] - self.contact_x[TABLE]) > self.edge_m:
                self.target = [[t[0], xf[1]] for t, xf in zip(self.target, x, strict=True)]
                self._to(t_s, "hold")
            elif slid >= self.slide_max:
                self._to(t_s, "no_edge")
        elif self.phase == "hold" and dt >= self.hold_s:
            self.close_from = [xf[0] for xf in x]
            self.pinch_from_y = self.target[TABLE][1]
            self._to(t_s, "pinch")
        elif self.phase == "pinch":
            dy = min(self.close_speed * dt, self.pinch_dy)
            self.target[TABLE][1] = self.pinch_from_y + dy
            if self._close(TABLE, t_s, x[TABLE][0]):
                for f in self.fingers:
                    self.target[f][0] = self._press_x(f, x[f][0], self.pinch_n)
                self.lift_from = [list(t) for t in self.target]
                self._to(t_s, "lift")
        elif self.phase == "lift":
            u = smoothstep(dt / self.lift_s) if self.lift_s > 0 else 1.0
            for f in self.fingers:
                self.target[f] = [self.lift_from[f][i] + u * self.lift[i] for i in range(2)]
            if u >= 1.0:
                self._to(t_s, "done")
        return [self.goal(f, (self.target[f][0], self.target[f][1])) for f in self.fingers]
