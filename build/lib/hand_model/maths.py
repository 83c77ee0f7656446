"""Small maths shared by the model and the services: a 3-vector type, smoothstep, a turn
about world Z."""

from __future__ import annotations

import math

Vec3 = tuple[float, float, float]  # x, y, z: metres, m/s, N or N m as the name says
Quat = tuple[float, float, float, float]  # x, y, z, w: a unit quaternion


def yaw_quaternion(yaw_rad: float) -> Quat:
    """A turn by ``yaw_rad`` about world Z (a finger plane's yaw); the identity for 0."""
    return (0.0, 0.0, math.sin(yaw_rad / 2.0), math.cos(yaw_rad / 2.0))


def smoothstep(u: float) -> float:
    """3 u^2 - 2 u^3 of u clamped to [0, 1]: 0 to 1 with zero slope at both ends."""
    u = min(1.0, max(0.0, u))
    return u * u * (3.0 - 2.0 * u)
