"""Small maths shared by the model and the services: a 3-vector type, smoothstep."""

from __future__ import annotations

Vec3 = tuple[float, float, float]  # x, y, z: metres, m/s, N or N m as the name says


def smoothstep(u: float) -> float:
    """3 u^2 - 2 u^3 of u clamped to [0, 1]: 0 to 1 with zero slope at both ends."""
    u = min(1.0, max(0.0, u))
    return u * u * (3.0 - 2.0 * u)
