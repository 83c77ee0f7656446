"""The grasp judge folds its figures tick by tick (an hour's hold keeps no per-tick list)
and its metrics stay bit-equal to computing them from the whole run at the end, as it did
before: a lockstep recording's verdict, hence its digest, must not change. The reference
below is that batch computation (``numpy.unwrap`` over every yaw, ranges over every tick)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from qddhand.hand_model.params import load_params
from qddhand.proto import messages as m
from qddhand.services.physics.judges import make_judge
from qddhand.services.physics.judges.grasp import Unwrapped

DT = 1e-3
SPEC = {
    "kind": "grasp",
    "object": "ball",
    "t_ref_s": 0.05,
    "max_drift_m": 0.002,
    "min_rotation_deg": 5.0,
    "min_translation_m": 0.001,
    "settle_s": 0.02,
    "peak_window_s": [0.1, 0.15],
}


def yaw_quaternion(deg: float) -> tuple[float, float, float, float]:
    h = math.radians(deg) / 2
    return (0.0, math.sin(h), 0.0, math.cos(h))


def batch_metrics(rows: list[tuple[float, float, float, float, float]]) -> dict[str, float]:
    """The judge's former evaluate(), from every (t, x, y, z, yaw_deg) after t_ref."""
    rel = [r[:4] for r in rows]
    yaws = [r[4] for r in rows]
    _, rx0, ry0, rz0 = rel[0]
    drift = [math.hypot(x - rx0, y - ry0, z - rz0) for _, x, y, z in rel]

    def spread(part):
        xs, ys, zs = ([r[i] for r in part] for i in (1, 2, 3))
        return max(max(xs) - min(xs), max(zs) - min(zs), max(ys) - min(ys))

    yaw = np.unwrap(np.radians(yaws))
    a, b = SPEC["peak_window_s"]
    inside = [d for (t, *_), d in zip(rel, drift, strict=True) if a <= t < b]
    before = [d for (t, *_), d in zip(rel, drift, strict=True) if t < a]
    yaw_deg = np.degrees(yaw)
    rot_in = [abs(y - yaw_deg[0]) for (t, *_), y in zip(rel, yaw_deg, strict=True) if a <= t < b]
    n = max(1, round(SPEC["settle_s"] / DT))
    return {
        "max_drift_mm": max(drift) * 1e3,
        "final_drift_mm": drift[-1] * 1e3,
        "rotation_deg": math.degrees(float(yaw.max() - yaw.min())),
        "translation_mm": spread(rel) * 1e3,
        "pulse_peak_displacement_mm": (max(inside) - (before[-1] if before else 0.0)) * 1e3
        if inside
        else 0.0,
        "pulse_peak_rotation_deg": float(max(rot_in)) if rot_in else 0.0,
        "settle_spread_mm": spread(rel[-n:]) * 1e3,
    }


def random_walk(seed: int, n: int) -> list[tuple[float, float, float, float]]:
    """n steps of (dx, dy, dz m, dyaw deg); some yaw steps jump by about +-180 deg."""
    rng = np.random.default_rng(seed)
    steps = rng.uniform(-2e-3, 2e-3, (n, 4))
    steps[:, 3] *= 15e3  # +-30 deg
    jumps = rng.random(n) < 0.05
    steps[jumps, 3] = rng.choice([179.9, -179.9, 180.0, -180.0], jumps.sum())
    return [tuple(map(float, s)) for s in steps]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(200, 260))
def test_the_folded_metrics_equal_the_batch_ones_bit_for_bit(seed, n):
    walk = random_walk(seed, n)
    judge = make_judge(SPEC, DT, params=load_params())
    pos, yaw = np.array([0.0, 0.0, 0.18]), 170.0
    rows = []
    for k, (dx, dy, dz, dyaw) in enumerate(walk):
        pos += (dx, dy, dz)
        yaw = (yaw + dyaw + 180.0) % 360.0 - 180.0  # wraps through +-180 deg
        q = yaw_quaternion(yaw)
        o = m.ObjectState(
            name="ball", position_m=tuple(pos), orientation_xyzw=q, contact_force_n=0.0
        )
        judge.observe(
            m.GroundTruth(
                tick=k,
                t_ns=k * 1_000_000,
                wrist_position_m=(0.0, 0.0, 0.25),
                fingertip_m=((0.0, -0.1),) * 2,
                joint_angle_rad=((0.0, 0.5),) * 2,
                scale_force_n=0.0,
                finger_contact_force_n=(0.0, 0.0),
                objects=(o,),
            )
        )
        t = k * DT
        if t >= SPEC["t_ref_s"]:
            x, y_, z = (pos[i] - (0.0, 0.0, 0.25)[i] for i in range(3))
            x0, y0, z0, w0 = q
            yaw_deg = math.degrees(math.atan2(2 * (w0 * y0 - z0 * x0), 1 - 2 * (x0 * x0 + y0 * y0)))
            rows.append((t, x, y_, z, yaw_deg))
    _, _, metrics = judge.evaluate()
    want = batch_metrics(rows)
    assert {k: metrics[k] for k in want} == want  # ==, not approx: the digests depend on it


@given(st.lists(st.floats(-10.0, 10.0), min_size=1, max_size=50))
def test_unwrapped_equals_numpy_unwrap(values):
    u = Unwrapped()
    assert [u(v) for v in values] == list(np.unwrap(values))
