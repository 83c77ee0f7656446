"""Wrist motions added on top of the keyframe path (``[world.wrist.shake]``).

A shake is a sinusoidal translation of the palm, world frame::

    [world.wrist.shake]
    t0_s = 1.2                       # start
    cycles = 6                       # whole periods, >= 2
    frequency_hz = 3.0
    amplitude_m = [0.010, 0.0, 0.010]   # peak offset along world x, y, z

offset(t) = A e(t) sin(2 pi f (t - t0)) for t0 <= t < t0 + cycles / f, else 0. The envelope
e rises over the first period and falls over the last one (smoothstep), so the palm's
velocity is continuous (no velocity step at the start or the end). Peak acceleration
A (2 pi f)^2: 3.6 m/s^2 for 10 mm at 3 Hz.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from qddhand.hand_model.maths import Vec3, smoothstep
from qddhand.hand_model.tables import entry, integer, reject_unknown, require, table, vector


@dataclass(frozen=True)
class ShakeSpec:
    t0_s: float
    cycles: int
    frequency_hz: float
    amplitude_m: Vec3

    @property
    def duration_s(self) -> float:
        return self.cycles / self.frequency_hz

    def _profile(self, t_s: float) -> tuple[float, float]:
        """e sin(w tau) and its time derivative (0, 0 outside the shake)."""
        tau = t_s - self.t0_s
        if not 0.0 <= tau < self.duration_s:
            return 0.0, 0.0
        f = self.frequency_hz
        w = 2.0 * math.pi * f
        cyc = tau * f
        # u: periods from the nearer end of the shake; the envelope rises, then falls
        u, sign = (cyc, 1.0) if cyc < self.cycles / 2 else (self.cycles - cyc, -1.0)
        e = smoothstep(u)
        de = sign * 6.0 * u * (1.0 - u) * f if u < 1.0 else 0.0
        return e * math.sin(w * tau), de * math.sin(w * tau) + e * w * math.cos(w * tau)

    def offset_at(self, t_s: float) -> Vec3:
        """Palm offset at t_s, m."""
        s = self._profile(t_s)[0]
        ax, ay, az = self.amplitude_m
        return (ax * s, ay * s, az * s)

    def velocity_at(self, t_s: float) -> Vec3:
        """Palm velocity of the shake at t_s, m/s."""
        v = self._profile(t_s)[1]
        ax, ay, az = self.amplitude_m
        return (ax * v, ay * v, az * v)

    @staticmethod
    def from_dict(d: Mapping[str, Any], path: str) -> ShakeSpec:
        """Validate a ``[world.wrist.shake]`` table at ``path``; raises TableError."""
        keys = ("t0_s", "cycles", "frequency_hz", "amplitude_m")
        t = table(d, path)
        reject_unknown(t, keys, path)
        require(t, keys, path)
        return ShakeSpec(
            t0_s=entry(t, path, "t0_s", minimum=0.0),
            cycles=entry(t, path, "cycles", check=integer, minimum=2),
            frequency_hz=entry(t, path, "frequency_hz", positive=True),
            amplitude_m=entry(t, path, "amplitude_m", check=vector, n=3),
        )
