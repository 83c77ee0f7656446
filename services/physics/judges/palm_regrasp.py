"""Judge kind ``palm_regrasp``: the regrasp by palm push (docs/design.md §5, experiment 6),
on ground truth.

``[success]`` with a ``palm_regrasp`` task (its schedule:
:func:`qddhand.scenarios.schedules.palm_regrasp_schedule`): ``object``,
``min_slide_m``, ``max_reset_m``, ``max_drift_m``. Hand frame throughout (object centre minus
wrist); ``rel`` is the object's height above the fingertips (its y minus the mean y of
every finger's tip).
Per repeat, from the push's start:

- ``to_palm``: how far the object moved toward the palm (the tips carry it there);
- ``slide``: how far it slid relative to the tips: rel at the push's start minus its
  minimum during push and return (the tips keep rising along it once the palm stops it);
- ``reset``: |rel| change and ``back``: hand-frame position change from the push's start to
  the end of the rest (gravity brought it back into the same place).

Passes when every repeat slid at least ``min_slide_m``, both resets are at most
``max_reset_m``, and the object never dropped: it stays within ``max_drift_m`` of its place
at the first push.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from qddhand.hand_model.errors import TableError
from qddhand.hand_model.tables import entry, require, string
from qddhand.proto import messages as m
from qddhand.scenarios.schedules import palm_regrasp_schedule
from qddhand.services.physics.judges.base import Judge, outcome


class PalmRegraspJudge(Judge):
    name = "palm_regrasp"

    def __init__(self, spec: Mapping[str, Any], dt_s: float, task=None, **_: Any) -> None:
        super().__init__(spec, dt_s)
        if task is None or task.get("kind") != "palm_regrasp":
            raise TableError("task.kind must be palm_regrasp for a palm_regrasp judge")
        self.dt_s = dt_s
        require(spec, ("object",), "success")
        self.obj = entry(spec, "success", "object", check=string)
        self.min_slide = entry(spec, "success", "min_slide_m", 0.005, minimum=0.0)
        self.max_reset = entry(spec, "success", "max_reset_m", 0.001, minimum=0.0)
        self.max_drift = entry(spec, "success", "max_drift_m", 0.015, minimum=0.0)
        self.schedule = palm_regrasp_schedule(task)
        n = len(self.schedule)
        self.start: list[tuple[float, float, float] | None] = [None] * n  # x, y, rel
        self.end: list[tuple[float, float, float] | None] = [None] * n
        self.slide = [0.0] * n
        self.to_palm = [0.0] * n
        self.ref: tuple[float, float] | None = None
        self.drift = 0.0

    def observe(self, truth: m.GroundTruth) -> None:
        o = next((o for o in truth.objects if o.name == self.obj), None)
        t = truth.tick * self.dt_s
        if o is None or t < self.schedule[0][0]:
            return
        w = truth.wrist_position_m
        x, y = o.position_m[0] - w[0], o.position_m[2] - w[2]
        if self.ref is None:
            self.ref = (x, y)
        self.drift = max(self.drift, math.hypot(x - self.ref[0], y - self.ref[1]))
        tips = truth.fingertip_m
        now = (x, y, y - sum(tip[1] for tip in tips) / len(tips))
        for i, (a, _, c, d) in enumerate(self.schedule):
            if a <= t < d:
                s = self.start[i] = self.start[i] or now
                if t < c:
                    self.slide[i] = max(self.slide[i], s[2] - now[2])
                    self.to_palm[i] = max(self.to_palm[i], now[1] - s[1])
                self.end[i] = now

    def evaluate(self) -> tuple[bool, str, dict[str, float]]:
        done = [i for i, s in enumerate(self.start) if s is not None]
        if not done:
            return False, f"object {self.obj!r} not observed during the pushes", {}
        resets, backs = [], []
        for i in done:
            (x0, y0, r0), (x1, y1, r1) = self.start[i], self.end[i]
            resets.append(abs(r1 - r0))
            backs.append(math.hypot(x1 - x0, y1 - y0))
        slides = [self.slide[i] for i in done]
        metrics: dict[str, float] = {}
        for j, i in enumerate(done):
            metrics |= {
                f"slide{i}_mm": slides[j] * 1e3,
                f"to_palm{i}_mm": self.to_palm[i] * 1e3,
                f"reset{i}_mm": resets[j] * 1e3,
                f"back{i}_mm": backs[j] * 1e3,
            }
        metrics |= {
            "repeats": float(len(done)),
            "min_slide_mm": min(slides) * 1e3,
            "max_reset_mm": max(resets) * 1e3,
            "max_back_mm": max(backs) * 1e3,
            "max_drift_mm": self.drift * 1e3,
        }
        fails = []
        if len(done) < len(self.schedule):
            fails.append(f"only {len(done)} of {len(self.schedule)} repeats observed")
        if min(slides) < self.min_slide:
            fails.append(f"slid {min(slides) * 1e3:.1f} mm < {self.min_slide * 1e3:.1f}")
        if max(*resets, *backs) > self.max_reset:
            fails.append(f"not reset within {self.max_reset * 1e3:.1f} mm")
        if self.drift > self.max_drift:
            fails.append(f"dropped: {self.drift * 1e3:.1f} mm from its place")
        why = (
            f"{self.obj}: {len(done)} pushes, slid {min(slides) * 1e3:.1f}-"
            f"{max(slides) * 1e3:.1f} mm along the tips, reset within {max(resets) * 1e3:.2f} mm"
            f" (tips) / {max(backs) * 1e3:.2f} mm (hand), drift {self.drift * 1e3:.1f} mm"
        )
        return outcome(fails, why, metrics)
