"""Judges of the paper's experiments, evaluated on ground truth in the physics process.

- ``force_displacement``: per press_sweep stage, mean scale force vs displacement (actual
  ground-truth fingertip y minus the commanded y_d, orthogonal to the scale); the fitted
  slope must be within ``slope_tol_frac`` of ``slope_n_cm``. With the encoder readings
  (``needs_encoders``) it also computes the supply current (quiescent + bus currents,
  :func:`hand_model.foc.supply_current_a`) and efficiency = force / supply current per
  stage; optional ``efficiency_peak_n = [lo, hi]`` and ``max_force_n`` checks.
- ``grasp``: an object stays in the grasp: its position relative to the wrist moves at most
  ``max_drift_m`` from where it was at ``t_ref_s`` (until the end), it ends at least
  ``min_lift_m`` above its start height, optional ``max_contact_force_n`` (a fragile
  object's breaking threshold, peak over the run; with ``contact_window_s`` the peak of
  the contact force averaged over sliding windows of that length, see below),
  ``min_rotation_deg`` /
  ``min_translation_m`` (in-hand manipulation: range of its rotation about world Y and of
  its hand-frame position after t_ref_s), ``settle_s``/``settle_tol_m`` (relative position
  steady at the end), ``peak_window_s = [a, b]`` (peak displacement during a disturbance).

Contact force of a fragile object: PyBullet's contacts are rigid (LCP), so at an impact
the solver returns the impulse needed to stop the relative velocity within one step; the
per-step "force" is that impulse / dt and reaches hundreds of N for one 1 ms step even at
walking-pace impacts (measured: smack_snatch with a 0.6 m/s dip). A real egg shell and a
real fingertip pad are compliant: an impact lasts several ms and the crush criterion is a
quasi-static force. ``contact_window_s`` (e.g. 0.005) judges the peak of the sliding
mean over that window, i.e. the impulse delivered in any window divided by its length; the
raw one-step peak is still reported as ``peak_contact_force_n``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np

from hand_model.foc import supply_current_a
from proto import messages as m
from services.coordinator.task_experiments import press_sweep_schedule
from services.physics.judge import Judge


class ForceDisplacementJudge(Judge):
    needs_encoders = True

    def __init__(self, spec: Mapping[str, Any], dt_s: float, task=None, params=None) -> None:
        super().__init__(spec, dt_s)
        if task is None or task.get("kind") != "press_sweep":
            raise ValueError("task: force_displacement needs a press_sweep task")
        self.dt_s = dt_s
        self.params = params
        self.finger = int(task.get("finger", 0))
        self.schedule = press_sweep_schedule(task)
        self.settle_s = float(spec.get("settle_s", 0.15))
        self.slope = spec.get("slope_n_cm")
        self.slope_tol = float(spec.get("slope_tol_frac", 0.05))
        self.eff_range = spec.get("efficiency_peak_n")
        self.max_force = spec.get("max_force_n")
        self.max_force_tol = float(spec.get("max_force_tol_frac", 0.05))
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
            if len(cur) == 2:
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
                err = abs(a - float(self.slope)) / float(self.slope)
                metrics["slope_error_frac"] = err
                ok &= err <= self.slope_tol
                why[-1] += f" vs {float(self.slope):.3f} ({100 * err:.1f}% off)"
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
                lo, hi = (float(x) for x in self.eff_range)
                ok &= lo <= f_at <= hi
        elif self.eff_range is not None:
            ok, why = False, [*why, "no supply current measured"]
        if self.max_force is not None:
            err = abs(metrics["max_force_n"] - float(self.max_force)) / float(self.max_force)
            metrics["max_force_error_frac"] = err
            ok &= err <= self.max_force_tol
            why.append(f"max force {metrics['max_force_n']:.3f} N vs {float(self.max_force)} N")
        if not ok:
            why.insert(0, "failed: force/displacement criteria")
        return bool(ok), "; ".join(why), metrics


def _yaw_deg(q: tuple[float, float, float, float]) -> float:
    """Rotation about world Y (the finger-plane normal) of a quaternion (x, y, z, w), deg."""
    x, y, z, w = q
    return math.degrees(math.atan2(2 * (w * y - z * x), 1 - 2 * (x * x + y * y)))


class GraspJudge(Judge):
    def __init__(self, spec: Mapping[str, Any], dt_s: float, task=None, params=None) -> None:
        super().__init__(spec, dt_s)
        self.dt_s = dt_s
        self.obj = str(spec["object"])
        self.t_ref = float(spec.get("t_ref_s", 0.5))
        self.max_drift = float(spec.get("max_drift_m", 0.02))
        self.min_lift = spec.get("min_lift_m")
        self.max_contact = spec.get("max_contact_force_n")
        self.min_rot = spec.get("min_rotation_deg")
        self.min_trans = spec.get("min_translation_m")
        self.settle_s = spec.get("settle_s")
        self.settle_tol = float(spec.get("settle_tol_m", 0.002))
        self.peak_window = spec.get("peak_window_s")
        cw = float(spec.get("contact_window_s", 0.0))
        self.contact_n = max(1, round(cw / dt_s)) if cw > 0 else 0
        self.contact_buf: deque[float] = deque(maxlen=max(1, self.contact_n))
        self.contact_sum = 0.0
        self.peak_contact_window = 0.0
        self.z0: float | None = None
        self.ref: tuple[float, float] | None = None
        self.rel: list[tuple[float, float, float]] = []  # (t, x, z) hand frame after t_ref
        self.yaw: list[float] = []
        self.peak_contact = 0.0
        self.last = None

    def observe(self, truth: m.GroundTruth) -> None:
        o = next((o for o in truth.objects if o.name == self.obj), None)
        if o is None:
            return
        t = truth.tick * self.dt_s
        w = truth.wrist_position_m
        if self.z0 is None:
            self.z0 = o.position_m[2]
        self.peak_contact = max(self.peak_contact, o.contact_force_n)
        if self.contact_n:
            if len(self.contact_buf) == self.contact_n:
                self.contact_sum -= self.contact_buf[0]
            self.contact_buf.append(o.contact_force_n)
            self.contact_sum += o.contact_force_n
            mean = self.contact_sum / self.contact_n
            self.peak_contact_window = max(self.peak_contact_window, mean)
        self.last = (o.position_m, w)
        if t >= self.t_ref:
            rx, rz = o.position_m[0] - w[0], o.position_m[2] - w[2]
            if self.ref is None:
                self.ref = (rx, rz)
            self.rel.append((t, rx, rz))
            self.yaw.append(_yaw_deg(o.orientation_xyzw))

    def evaluate(self) -> tuple[bool, str, dict[str, float]]:
        if self.last is None or self.ref is None:
            return False, f"object {self.obj!r} not observed after t_ref", {}
        rx0, rz0 = self.ref
        drift = [math.hypot(x - rx0, z - rz0) for _, x, z in self.rel]
        metrics = {
            "max_drift_mm": max(drift) * 1e3,
            "final_drift_mm": drift[-1] * 1e3,
            "lift_mm": (self.last[0][2] - self.z0) * 1e3,
            "peak_contact_force_n": self.peak_contact,
        }
        fails: list[str] = []

        def check(name: str, cond: bool) -> None:
            if not cond:
                fails.append(name)

        check("dropped/slipped (drift)", max(drift) <= self.max_drift)
        why = [
            f"{self.obj}: max drift {max(drift) * 1e3:.1f} mm (limit {self.max_drift * 1e3:.0f})"
        ]
        if self.min_lift is not None:
            check("not lifted", metrics["lift_mm"] >= float(self.min_lift) * 1e3)
            why.append(f"lifted {metrics['lift_mm']:.1f} mm (min {float(self.min_lift) * 1e3:.0f})")
        peak, what = self.peak_contact, "peak contact force"
        if self.contact_n:
            metrics["peak_contact_force_window_n"] = peak = self.peak_contact_window
            what = f"peak {self.contact_n * self.dt_s * 1e3:.0f} ms mean contact force"
        if self.max_contact is not None:
            check("force over the breaking threshold", peak <= float(self.max_contact))
            why.append(
                f"{what} {peak:.2f} N (limit {float(self.max_contact)}; "
                f"one-step peak {self.peak_contact:.0f} N)"
            )
        if self.min_rot is not None:
            yaw = np.unwrap(np.radians(self.yaw))
            rot = math.degrees(float(yaw.max() - yaw.min()))
            metrics["rotation_deg"] = rot
            check("rotation too small", rot >= float(self.min_rot))
            why.append(f"rotation range {rot:.0f} deg (min {float(self.min_rot):.0f})")
        if self.min_trans is not None:
            zs = [z for _, _, z in self.rel]
            xs = [x for _, x, _ in self.rel]
            tr = max(max(zs) - min(zs), max(xs) - min(xs))
            metrics["translation_mm"] = tr * 1e3
            check("translation too small", tr >= float(self.min_trans))
            why.append(
                f"translation range {tr * 1e3:.1f} mm (min {float(self.min_trans) * 1e3:.0f})"
            )
        if self.peak_window is not None:
            a, b = (float(v) for v in self.peak_window)
            inside = [d for (t, _, _), d in zip(self.rel, drift, strict=True) if a <= t < b]
            before = [d for (t, _, _), d in zip(self.rel, drift, strict=True) if t < a]
            base = before[-1] if before else 0.0
            metrics["pulse_peak_displacement_mm"] = (max(inside) - base) * 1e3 if inside else 0.0
            yaw = np.degrees(np.unwrap(np.radians(self.yaw)))
            rot_in = [
                abs(y - yaw[0]) for (t, _, _), y in zip(self.rel, yaw, strict=True) if a <= t < b
            ]
            metrics["pulse_peak_rotation_deg"] = float(max(rot_in)) if rot_in else 0.0
            why.append(
                f"peak displacement during the pulse {metrics['pulse_peak_displacement_mm']:.1f} mm"
                f", rotation {metrics['pulse_peak_rotation_deg']:.1f} deg"
            )
        if self.settle_s is not None:
            n = max(1, round(float(self.settle_s) / self.dt_s))
            tail = self.rel[-n:]
            xs = [x for _, x, _ in tail]
            zs = [z for _, _, z in tail]
            spread = max(max(xs) - min(xs), max(zs) - min(zs))
            metrics["settle_spread_mm"] = spread * 1e3
            check("not settled", spread <= self.settle_tol)
            why.append(
                f"settled within {spread * 1e3:.2f} mm over the last {float(self.settle_s)} s"
            )
        if fails:
            why.insert(0, "failed: " + ", ".join(fails))
        return not fails, "; ".join(why), metrics
