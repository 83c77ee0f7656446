"""Judge kind ``coin_pick`` (docs/design.md §5, experiment 7), on ground truth.

``[success]``: ``object`` (the coin), ``up`` (world vector against
gravity), ``min_lift_m``, ``min_slide_m``, ``hold_window_s``, ``min_grip_n``. Passes when

- the coin slid at least ``min_slide_m`` along the table (its displacement across ``up``
  while its height stayed within ON_TABLE_M of its resting height);
- over the last ``hold_window_s`` it is at least ``min_lift_m`` above its resting height
  (never dropped back), the hand pushes on it with at least ``min_grip_n`` and both
  fingers touch something with at least that force;
- at the end it is between the fingertips: its centre projects inside the segment between
  the two tip centres and lies within half the coin's width (COIN_HALF_WIDTH_M) of it.

Metrics: lift and slide distances, the hand's normal force on the coin while it slid
(mean and standard deviation: the constant normal force), the final grip force and the
coin's offset from the tip-to-tip segment.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from qddhand.hand_model.errors import TableError
from qddhand.hand_model.tables import entry, require, string, vector
from qddhand.proto import messages as m
from qddhand.services.physics.judges.base import Judge, outcome

ON_TABLE_M = 0.0005  # the coin still rests on the table: height within 0.5 mm
SLIDING_M_S = 0.01  # the coin slides: in-plane speed above 10 mm/s
COIN_HALF_WIDTH_M = 0.012


class CoinPickJudge(Judge):
    name = "coin_pick"

    def __init__(self, spec: Mapping[str, Any], dt_s: float, params: Any, **_: Any) -> None:
        super().__init__(spec, dt_s)
        if params.n_fingers != 2:  # the coin lies between two fingertips
            raise TableError(
                f"success.kind coin_pick needs a two-finger hand (got {params.n_fingers})"
            )
        self.dt_s = dt_s
        require(spec, ("object", "min_lift_m", "min_slide_m"), "success")
        self.obj = entry(spec, "success", "object", check=string)
        up = np.asarray(entry(spec, "success", "up", (0.0, 0.0, 1.0), vector, n=3), dtype=float)
        if not up.any():
            raise TableError(f"success.up must not be the zero vector (got {list(up)})")
        self.up = up / np.linalg.norm(up)
        self.min_lift = entry(spec, "success", "min_lift_m")
        self.min_slide = entry(spec, "success", "min_slide_m")
        self.hold_n = max(1, round(entry(spec, "success", "hold_window_s", 0.2) / dt_s))
        self.min_grip = entry(spec, "success", "min_grip_n", 0.3, minimum=0.0)
        self.p0: np.ndarray | None = None
        self.rows: list[tuple[float, float, float, float, float]] = []  # lift, slide, f, f0, f1
        self.last: m.GroundTruth | None = None

    def observe(self, truth: m.GroundTruth) -> None:
        o = next((o for o in truth.objects if o.name == self.obj), None)
        if o is None:
            return
        p = np.asarray(o.position_m, dtype=float)
        if self.p0 is None:
            self.p0 = p
        d = p - self.p0
        lift = float(d @ self.up)
        slide = float(np.linalg.norm(d - lift * self.up))
        f0, f1 = truth.finger_contact_force_n
        self.rows.append((lift, slide, o.contact_force_n, f0, f1))
        self.last = truth

    def _between_tips(self) -> tuple[float, float]:
        """(position along the tip-to-tip segment 0..1, distance from it, m) of the coin's
        centre at the end, in the finger plane (hand frame)."""
        t = self.last
        o = next(o for o in t.objects if o.name == self.obj)
        c = np.array(
            [o.position_m[0] - t.wrist_position_m[0], o.position_m[2] - t.wrist_position_m[2]]
        )
        a, b = np.asarray(t.fingertip_m[0]), np.asarray(t.fingertip_m[1])
        ab = b - a
        u = float((c - a) @ ab / (ab @ ab))
        return u, float(np.linalg.norm(c - (a + u * ab)))

    def evaluate(self) -> tuple[bool, str, dict[str, float]]:
        if self.last is None:
            return False, f"object {self.obj!r} never observed", {}
        rows = np.array(self.rows)
        lift, slide, force = rows[:, 0], rows[:, 1], rows[:, 2]
        on_table = np.abs(lift) <= ON_TABLE_M
        slid = float(slide[on_table].max()) if on_table.any() else 0.0
        speed = np.abs(np.gradient(slide, self.dt_s))
        sliding = on_table & (speed > SLIDING_M_S)
        tail = rows[-self.hold_n :]
        u, off = self._between_tips()
        metrics = {
            "lift_mm": float(lift[-1]) * 1e3,
            "min_lift_end_mm": float(tail[:, 0].min()) * 1e3,
            "slide_mm": slid * 1e3,
            "slide_normal_force_n": float(force[sliding].mean()) if sliding.any() else 0.0,
            "slide_normal_force_std_n": float(force[sliding].std()) if sliding.any() else 0.0,
            "sliding_s": float(sliding.sum()) * self.dt_s,
            "grip_force_n": float(tail[:, 2].mean()),
            "tip_segment_u": u,
            "tip_segment_offset_mm": off * 1e3,
        }
        fails = []
        if slid < self.min_slide:
            fails.append(f"slid {slid * 1e3:.1f} mm < {self.min_slide * 1e3:.0f}")
        if metrics["min_lift_end_mm"] < self.min_lift * 1e3:
            fails.append(
                f"not lifted: {metrics['min_lift_end_mm']:.1f} mm < {self.min_lift * 1e3:.0f}"
            )
        if min(tail[:, 2].min(), tail[:, 3].min(), tail[:, 4].min()) < self.min_grip:
            fails.append(f"not gripped by both fingers (>= {self.min_grip} N) at the end")
        if not (0.0 < u < 1.0 and off <= COIN_HALF_WIDTH_M):
            fails.append(f"not between the fingertips (u {u:.2f}, offset {off * 1e3:.1f} mm)")
        why = (
            f"{self.obj}: slid {slid * 1e3:.1f} mm at {metrics['slide_normal_force_n']:.2f}"
            f" +- {metrics['slide_normal_force_std_n']:.2f} N, lifted {metrics['lift_mm']:.1f} mm"
            f", grip {metrics['grip_force_n']:.2f} N, {off * 1e3:.1f} mm off the tip line"
        )
        return outcome(fails, why, metrics)
