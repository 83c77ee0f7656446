"""Motor shaft encoder: counts <-> angle and single-turn to multi-turn counting."""

from __future__ import annotations

import math

from qddhand.hand_model.errors import HandModelError


def angle_from_counts(counts: int, cpr: int) -> float:
    """Multi-turn count -> shaft angle, rad."""
    return counts * (2.0 * math.pi) / cpr


def counts_from_angle(angle_rad: float, cpr: int) -> int:
    """Shaft angle (rad, multi-turn, negative ok) -> count, quantised by floor.

    A value within 1e-9 counts of an integer counts as that integer, so that
    counts_from_angle(angle_from_counts(n)) == n despite rounding in 2 pi."""
    exact = angle_rad * cpr / (2.0 * math.pi)
    nearest = round(exact)
    if abs(exact - nearest) <= 1e-9 * max(1.0, abs(exact)):
        return int(nearest)
    return math.floor(exact)


def single_turn(counts: int, cpr: int) -> int:
    """Raw single-turn reading 0..cpr-1 as the magnetic sensor reports it."""
    return counts % cpr


class TurnCounter:
    """Turns successive single-turn readings into a continuous multi-turn count.

    Like SimpleFOC's full_rotations: correct as long as the shaft moves less than half a
    turn between two readings."""

    def __init__(self, cpr: int, counts: int = 0) -> None:
        if cpr < 4:
            raise HandModelError(f"cpr must be >= 4 (got {cpr})")
        self.cpr = cpr
        self.reset(counts)

    def reset(self, counts: int = 0) -> None:
        """Declare the current multi-turn count (the shaft is at single_turn(counts))."""
        self.counts = counts
        self._raw = counts % self.cpr

    def update(self, raw: int) -> int:
        """Feed one single-turn reading; returns the multi-turn count."""
        if not 0 <= raw < self.cpr:
            raise HandModelError(f"raw reading must be in 0..{self.cpr - 1} (got {raw})")
        delta = raw - self._raw
        half = self.cpr // 2
        if delta > half:
            delta -= self.cpr
        elif delta < -half:
            delta += self.cpr
        self._raw = raw
        self.counts += delta
        return self.counts
