"""Judge kind ``force_displacement`` (docs/design.md §5), with a ``press_sweep`` task.

Per stage (:func:`qddhand.scenarios.schedules.press_sweep_schedule`), mean scale force vs
displacement (actual ground-truth fingertip y minus the commanded y_d, orthogonal to the
scale); the fitted slope must be within ``slope_tol_frac`` of ``slope_n_cm``. With the
encoder readings (``needs_encoders``) it also computes the supply current (quiescent + bus
currents, :func:`qddhand.hand_model.foc.supply_current_a`) and efficiency = force / supply current
per stage; optional ``efficiency_peak_n = [lo, hi]`` and ``max_force_n`` checks.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from qddhand.hand_model.errors import TableError
from qddhand.hand_model.foc import supply_current_a
from qddhand.hand_model.params import finger_index
from qddhand.hand_model.tables import entry, vector
from qddhand.proto import messages as m
from qddhand.scenarios.schedules import press_sweep_schedule
from qddhand.services.physics.judges.base import Judge


class ForceDisplacementJudge(Judge):
    name = "force_displacement"
    needs_encoders = True

    def __init__(self, spec: Mapping[str, Any], dt_s: float, task=None, params=None) -> None:
        super().__init__(spec, dt_s)
        if task is None or task.get("kind") != "press_sweep":
            raise TableError("task.kind must be press_sweep for a force_displacement judge")
        self.dt_s = dt_s
        self.params = params
        self.finger = entry(task, "task", "finger", 0, finger_index, n_fingers=params.n_fingers)
        self.schedule = press_sweep_schedule(task)
        self.settle_s = entry(spec, "success", "settle_s", 0.15, minimum=0.0)
        self.slope = entry(spec, "success", "slope_n_cm", positive=True)
        self.slope_tol = entry(spec, "success", "slope_tol_frac", 0.05, minimum=0.0)
        self.eff_range = entry(spec, "success", "efficiency_peak_n", check=vector, n=2)
        self.max_force = entry(spec, "success", "max_force_n", positive=True)
        self.max_force_tol = entry(spec, "success", "max_force_tol_frac", 0.05, minimum=0.0)
        n = len(self.schedule)
        self.sum_f = [0.0] * n
        self.sum_y = [0.0] * n
        self.cnt = [0] * n
        self.bus: dict[int, list[float]] = {}

    def _stage(self, t: float) -> int:
        for i, (a, b, _) in enumerate(self.schedule):
            if a + self.settle_s <= t < b:
                return i
        return -1

    def observe(self, truth: m.GroundTruth) -> None:
        i = self._stage(truth.tick * self.dt_s)
        if i >= 0:
            self.sum_f[i] += truth.scale_force_n
            self.sum_y[i] += truth.fingertip_m[self.finger][1]
            self.cnt[i] += 1

    def observe_encoder(self, enc: m.EncoderReading) -> None:
        if self._stage(enc.tick * self.dt_s) >= 0:
            self.bus.setdefault(enc.tick, []).append(enc.bus_current_a)

    def evaluate(self) -> tuple[bool, str, dict[str, float]]:
        metrics: dict[str, float] = {}
        disp, force, eff = [], [], []
        supply = [[] for _ in self.schedule]
        for tick, cur in self.bus.items():
            if len(cur) == self.params.n_fingers:
                supply[self._stage(tick * self.dt_s)].append(supply_current_a(self.params, cur))
        for i, (_, _, y_d) in enumerate(self.schedule):
            if not self.cnt[i]:
                continue
            f = self.sum_f[i] / self.cnt[i]
            d = (self.sum_y[i] / self.cnt[i] - y_d) * 100.0  # cm, actual - desired
            disp.append(d)
            force.append(f)
            metrics[f"stage{i}_disp_cm"] = d
            metrics[f"stage{i}_force_n"] = f
            if supply[i]:
                s = sum(supply[i]) / len(supply[i])
                metrics[f"stage{i}_supply_a"] = s
                metrics[f"stage{i}_efficiency_n_a"] = f / s
                eff.append((f / s, f))
        ok, why = True, []
        metrics["max_force_n"] = max(force) if force else 0.0
        if len(disp) >= 2:
            a, b = np.polyfit(disp, force, 1)
            metrics["slope_n_cm"], metrics["intercept_n"] = float(a), float(b)
            why.append(f"slope {a:.4f} N/cm")
            if self.slope is not None:
                err = abs(a - self.slope) / self.slope
                metrics["slope_error_frac"] = err
                ok &= err <= self.slope_tol
                why[-1] += f" vs {self.slope:.3f} ({100 * err:.1f}% off)"
        elif self.slope is not None:
            ok, why = False, ["fewer than 2 stages measured"]
        if eff:
            e_max, f_at = max(eff)
            metrics["efficiency_max_n_a"], metrics["efficiency_peak_force_n"] = e_max, f_at
            why.append(f"efficiency peak {e_max:.2f} N/A at {f_at:.2f} N (best stage)")
            if len(eff) >= 3:
                # supply current = a + c F^2 (quiescent + copper loss): F/I peaks at sqrt(a/c)
                fs = np.array([f for _, f in eff])
                cur = np.array([f / e for e, f in eff])
                (c, a), *_ = np.linalg.lstsq(np.c_[fs**2, np.ones_like(fs)], cur, rcond=None)
                if a > 0 and c > 0:
                    f_at = float(math.sqrt(a / c))
                    metrics["efficiency_peak_fit_force_n"] = f_at
                    why[-1] += f", fitted I = {a:.4f} A + {c:.5f} A/N^2 F^2: peak at {f_at:.2f} N"
            if self.eff_range is not None:
                lo, hi = self.eff_range
                ok &= lo <= f_at <= hi
        elif self.eff_range is not None:
            ok, why = False, [*why, "no supply current measured"]
        if self.max_force is not None:
            err = abs(metrics["max_force_n"] - self.max_force) / self.max_force
            metrics["max_force_error_frac"] = err
            ok &= err <= self.max_force_tol
            why.append(f"max force {metrics['max_force_n']:.3f} N vs {self.max_force} N")
        if not ok:
            why.insert(0, "failed: force/displacement criteria")
        return bool(ok), "; ".join(why), metrics
