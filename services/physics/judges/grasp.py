"""Judge kind ``grasp``: an ``object`` stays in the grasp.

Its position relative to the wrist (world axes, all three: an object held by fingers in
several planes moves in 3D) moves at most ``max_drift_m`` from where it was at ``t_ref_s``
(until the end); optional: it ends at least ``min_lift_m`` above its start
height, ``max_contact_force_n`` (a fragile object's breaking threshold, peak over the run;
with ``contact_window_s`` the peak of the contact force averaged over sliding windows of
that length, see below), ``min_rotation_deg`` / ``min_translation_m`` (in-hand
manipulation: range of its rotation about world Y and of its hand-frame position after
t_ref_s), ``settle_s``/``settle_tol_m`` (relative position steady at the end),
``peak_window_s = [a, b]`` (peak displacement during a disturbance).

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
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from qddhand.hand_model.tables import entry, require, string, vector
from qddhand.proto import messages as m
from qddhand.services.physics.judges.base import Judge


def _yaw_deg(q: tuple[float, float, float, float]) -> float:
    """Rotation about world Y (the finger-plane normal) of a quaternion (x, y, z, w), deg."""
    x, y, z, w = q
    return math.degrees(math.atan2(2 * (w * y - z * x), 1 - 2 * (x * x + y * y)))


def _spread(rel: Iterable[tuple[float, float, float, float]]) -> float:
    """The largest range of the relative position along one axis (x, z, then y), m."""
    xs, ys, zs = zip(*((r[1], r[2], r[3]) for r in rel), strict=True)
    return max(max(xs) - min(xs), max(zs) - min(zs), max(ys) - min(ys))


class Unwrapped:
    """``numpy.unwrap`` (period 2 pi) of a growing sequence, one value at a time, rad: the
    same float operations in the same order, so its values are bit-equal to unwrapping the
    whole sequence at the end (which kept every tick of an hour-long hold in memory)."""

    def __init__(self) -> None:
        self.prev: np.float64 | None = None
        self.correction = -0.0  # the cumulative sum of corrections; -0.0 + x is x, exactly

    def __call__(self, p: float) -> float:
        p = np.float64(p)
        if self.prev is None:
            self.prev = p
            return float(p)
        dd = p - self.prev
        self.prev = p
        ddmod = np.mod(dd - (-np.pi), 2 * np.pi) + (-np.pi)
        if ddmod == -np.pi and dd > 0:
            ddmod = np.float64(np.pi)
        self.correction += 0.0 if abs(dd) < np.pi else float(ddmod - dd)
        return float(p + self.correction)


class Range:
    """The running minimum and maximum of a sequence."""

    def __init__(self) -> None:
        self.lo = math.inf
        self.hi = -math.inf

    def add(self, v: float) -> None:
        self.lo = min(self.lo, v)
        self.hi = max(self.hi, v)

    @property
    def span(self) -> float:
        return self.hi - self.lo


class GraspJudge(Judge):
    name = "grasp"

    def __init__(self, spec: Mapping[str, Any], dt_s: float, **_: Any) -> None:
        super().__init__(spec, dt_s)

        self.dt_s = dt_s
        require(spec, ("object",), "success")
        self.obj = entry(spec, "success", "object", check=string)
        self.t_ref = entry(spec, "success", "t_ref_s", 0.5, minimum=0.0)
        self.max_drift = entry(spec, "success", "max_drift_m", 0.02, minimum=0.0)
        self.min_lift = entry(spec, "success", "min_lift_m")
        self.max_contact = entry(spec, "success", "max_contact_force_n", minimum=0.0)
        self.min_rot = entry(spec, "success", "min_rotation_deg", minimum=0.0)
        self.min_trans = entry(spec, "success", "min_translation_m", minimum=0.0)
        self.settle_s = entry(spec, "success", "settle_s", positive=True)
        self.settle_tol = entry(spec, "success", "settle_tol_m", 0.002, minimum=0.0)
        self.peak_window = entry(spec, "success", "peak_window_s", check=vector, n=2)
        cw = entry(spec, "success", "contact_window_s", 0.0, minimum=0.0)
        self.contact_n = max(1, round(cw / dt_s)) if cw > 0 else 0
        self.contact_buf: deque[float] = deque(maxlen=max(1, self.contact_n))
        self.contact_sum = 0.0
        self.peak_contact_window = 0.0
        self.z0: float | None = None
        self.ref: tuple[float, float, float] | None = None
        # folded tick by tick after t_ref (an hour's hold keeps no per-tick list): the drift
        # from the reference (m), the hand-frame position's range per axis, the unwrapped yaw
        # (rad) and its range, the last settle_s of positions, the disturbance window's figures
        self.drift_max = -math.inf
        self.drift_last = 0.0
        self.axes = (Range(), Range(), Range())
        self.unwrap = Unwrapped()
        self.yaw = Range()
        self.yaw0_deg: float | None = None
        n_settle = max(1, round(self.settle_s / dt_s)) if self.settle_s is not None else 1
        self.settle: deque[tuple[float, float, float, float]] = deque(maxlen=n_settle)
        self.before_pulse = 0.0  # the drift at the last tick before the window
        self.pulse_drift = -math.inf
        self.pulse_rot = -math.inf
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
            self._fold(t, tuple(o.position_m[i] - w[i] for i in range(3)), o.orientation_xyzw)

    def _fold(self, t: float, rel: tuple[float, ...], q: tuple[float, ...]) -> None:
        if self.ref is None:
            self.ref = rel
        rx0, ry0, rz0 = self.ref
        x, y, z = rel
        d = math.hypot(x - rx0, y - ry0, z - rz0)
        self.drift_max = max(self.drift_max, d)
        self.drift_last = d
        for r, v in zip(self.axes, rel, strict=True):
            r.add(v)
        self.settle.append((t, x, y, z))
        yaw = self.unwrap(np.radians(_yaw_deg(q)))
        self.yaw.add(yaw)
        yaw_deg = float(np.degrees(yaw))
        if self.yaw0_deg is None:
            self.yaw0_deg = yaw_deg
        if self.peak_window is not None:
            a, b = self.peak_window
            if t < a:
                self.before_pulse = d
            elif t < b:
                self.pulse_drift = max(self.pulse_drift, d)
                self.pulse_rot = max(self.pulse_rot, abs(yaw_deg - self.yaw0_deg))

    def evaluate(self) -> tuple[bool, str, dict[str, float]]:
        if self.last is None or self.ref is None:
            return False, f"object {self.obj!r} not observed after t_ref", {}
        metrics = {
            "max_drift_mm": self.drift_max * 1e3,
            "final_drift_mm": self.drift_last * 1e3,
            "lift_mm": (self.last[0][2] - self.z0) * 1e3,
            "peak_contact_force_n": self.peak_contact,
        }
        fails: list[str] = []

        def check(name: str, cond: bool) -> None:
            if not cond:
                fails.append(name)

        check("dropped/slipped (drift)", self.drift_max <= self.max_drift)
        drift_mm = self.drift_max * 1e3
        why = [f"{self.obj}: max drift {drift_mm:.1f} mm (limit {self.max_drift * 1e3:.0f})"]
        if self.min_lift is not None:
            check("not lifted", metrics["lift_mm"] >= self.min_lift * 1e3)
            why.append(f"lifted {metrics['lift_mm']:.1f} mm (min {self.min_lift * 1e3:.0f})")
        peak, what = self.peak_contact, "peak contact force"
        if self.contact_n:
            metrics["peak_contact_force_window_n"] = peak = self.peak_contact_window
            what = f"peak {self.contact_n * self.dt_s * 1e3:.0f} ms mean contact force"
        if self.max_contact is not None:
            check("force over the breaking threshold", peak <= self.max_contact)
            why.append(
                f"{what} {peak:.2f} N (limit {self.max_contact}; "
                f"one-step peak {self.peak_contact:.0f} N)"
            )
        if self.min_rot is not None:
            rot = math.degrees(float(self.yaw.span))
            metrics["rotation_deg"] = rot
            check("rotation too small", rot >= self.min_rot)
            why.append(f"rotation range {rot:.0f} deg (min {self.min_rot:.0f})")
        if self.min_trans is not None:
            x, y, z = (r.span for r in self.axes)
            tr = max(x, z, y)
            metrics["translation_mm"] = tr * 1e3
            check("translation too small", tr >= self.min_trans)
            why.append(f"translation range {tr * 1e3:.1f} mm (min {self.min_trans * 1e3:.0f})")
        if self.peak_window is not None:
            inside = self.pulse_drift > -math.inf
            peak = (self.pulse_drift - self.before_pulse) * 1e3 if inside else 0.0
            metrics["pulse_peak_displacement_mm"] = peak
            metrics["pulse_peak_rotation_deg"] = self.pulse_rot if inside else 0.0
            why.append(
                f"peak displacement during the pulse {metrics['pulse_peak_displacement_mm']:.1f} mm"
                f", rotation {metrics['pulse_peak_rotation_deg']:.1f} deg"
            )
        if self.settle_s is not None:
            spread = _spread(self.settle)
            metrics["settle_spread_mm"] = spread * 1e3
            check("not settled", spread <= self.settle_tol)
            why.append(f"settled within {spread * 1e3:.2f} mm over the last {self.settle_s} s")
        if fails:
            why.insert(0, "failed: " + ", ".join(fails))
        return not fails, "; ".join(why), metrics
