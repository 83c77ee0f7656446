"""Shared builders of valid wire messages, for the test_proto_* modules.

``EXAMPLES`` holds one hand-written valid wire dict (without ``v``) per message type;
``strategy_for(cls)`` derives a hypothesis strategy of valid instances from the declared
field kinds, so a new field kind or message type is covered as soon as it is declared.
Their own tests (complete and valid) are in test_proto_factories.py.
"""

from __future__ import annotations

import copy
from typing import Any

from hypothesis import strategies as st

from qddhand.proto import messages as m
from qddhand.proto.fields import Array, Bool, Float, Int, Nested, Str, StrMap

Z2 = [0.0, 0.0]
M22 = [[0.1, -0.2], [0.3, 0.4]]

_OBJECT = {
    "name": "scale",
    "position_m": [-0.004, 0.0, 0.138],
    "orientation_xyzw": [0.0, 0.0, 0.0, 1.0],
    "contact_force_n": 1.25,
}

EXAMPLES: dict[type, dict[str, Any]] = {
    m.RotorState: {
        "tick": 7,
        "t_ns": 7_000_000,
        "angle_rad": [[0.5, -1.25], [0.25, 2.0]],
        "velocity_rad_s": [[3.0, -4.5], [0.0, 1.5]],
    },
    m.EncoderReading: {
        "tick": 8,
        "t_ns": 8_000_000,
        "finger": 0,
        "counts": [16384, -42],
        "velocity_rad_s": [0.1, 0.2],
        "i_q_a": [1.5, -1.5],
        "i_d_a": [0.01, -0.02],
        "bus_current_a": 0.75,
        "status": (m.Status.CMD_CLAMPED | m.Status.VOLTAGE_SAT).value,
        "winding_temp_c": [25.0, 31.5],
        "applied_torque_nm": [0.01, 0.02],
    },
    m.TorqueCommand: {
        "tick": 9,
        "t_ns": 9_000_000,
        "finger": 1,
        "torque_nm": [0.05, -0.05],
        "arm": False,
    },
    m.GroundTruth: {
        "tick": 11,
        "t_ns": 11_000_000,
        "wrist_position_m": [0.0, 0.0, 0.25],
        "fingertip_m": [[-0.01, -0.1], [0.01, -0.1]],
        "joint_angle_rad": M22,
        "scale_force_n": 1.0,
        "finger_contact_force_n": [1.0, 0.0],
        "objects": [_OBJECT],
    },
    m.CoordinatorState: {
        "tick": 12,
        "t_ns": 12_000_000,
        "task": "press",
        "phase": "approach",
        "space": ["cartesian", "joint"],
        "x_m": M22,
        "x_d_m": M22,
        "k": [[100.0, 100.0], [5.0, 5.0]],
        "b": [[3.0, 2.0], [0.1, 0.1]],
        "theta_rad": M22,
        "tau_nm": M22,
    },
    m.Event: {
        "tick": 13,
        "t_ns": 13_000_000,
        "source": "coordinator",
        "kind": m.EventKind.PHASE.value,
        "finger": -1,
        "detail": "approach -> press",
    },
    m.Health: {
        "tick": 14,
        "t_ns": 14_000_000,
        "service": "foc0",
        "state": "running",
        "loop_hz": 1000.0,
        "period_p50_us": 1000.0,
        "period_p99_us": 1100.0,
        "period_max_us": 1500.0,
        "deadline_misses": 0,
        "rejected": 2,
        "queue_drops": 0,
        "input_age_p50_us": 1200.0,
        "input_age_p99_us": 2500.0,
        "input_age_max_us": 4100.0,
        "rejected_stale": 1,
        "sent": {"encoder": 14, "health": 1},
        "wall_ns": 1_700_000_000_000_000_000,
        "cpu_s": 1.25,
        "cpu_pct": 31.5,
    },
    m.Verdict: {
        "tick": 2500,
        "t_ns": 2_500_000_000,
        "scenario": "press",
        "passed": True,
        "reason": "steady force 1.01 N within 5 %",
        "metrics": {"force_n": 1.01, "error_frac": 0.01},
    },
    m.ControlRequest: {
        "tick": 0,
        "t_ns": 0,
        "op": "set_gains",
        "task": "",
        "finger": 0,
        "params": {"k_x": 100.0, "k_y": 50.0},
    },
    m.ControlReply: {"tick": 15, "t_ns": 15_000_000, "accepted": False, "reason": "unknown op"},
    m.EpisodeRequest: {
        "tick": 0,
        "t_ns": 0,
        "episode": 3,
        "seed": 7,
        "record_path": "episodes/press_e0003.mcap",
        "abort": False,
    },
}


def wire(cls: type) -> dict[str, Any]:
    """A fresh (deep-copied) valid wire dict of ``cls``, including ``v``."""
    d = copy.deepcopy(EXAMPLES[cls])
    d["v"] = cls.VERSION
    return d


def wire_rows(cls: type, n: int) -> dict[str, Any]:
    """``wire(cls)`` with ``n`` rows in each per-finger array (its rows repeated in turn)."""
    d = wire(cls)
    for r in cls.ROWS:
        d[r] = [d[r][i % len(d[r])] for i in range(n)]
    return d


def example(cls: type) -> Any:
    """A valid instance of ``cls`` built through the validating constructor path."""
    return cls.from_mapping({**EXAMPLES[cls], "v": cls.VERSION})


def _finite(bound: float) -> st.SearchStrategy[float]:
    return st.floats(-bound, bound, allow_nan=False, allow_infinity=False)


def kind_strategy(kind: Any) -> st.SearchStrategy[Any]:
    """Valid canonical (decoded-form) values of one field kind."""
    t = type(kind)
    if t is Int:
        return st.integers(kind.lo, kind.hi)
    if t is Float:
        return _finite(kind.bound)
    if t is Bool:
        return st.booleans()
    if t is Str:
        if kind.choices:
            return st.sampled_from(kind.choices)
        return st.text(max_size=min(kind.max_len, 12))
    if t is Array:
        item = kind_strategy(kind.item)
        if kind.length is not None:
            return st.tuples(*[item] * kind.length)
        return st.lists(item, min_size=kind.min_len, max_size=min(kind.max_len, 3)).map(tuple)
    if t is StrMap:
        return st.dictionaries(
            st.text(max_size=min(kind.key_max_len, 12)),
            kind_strategy(kind.value),
            max_size=min(kind.max_len, 4),
        )
    if t is Nested:
        return strategy_for(kind.cls)
    raise AssertionError(f"no strategy for field kind {kind!r}")


def strategy_for(cls: type) -> st.SearchStrategy[Any]:
    """Valid instances of a message or record class (1 to MAX_FINGERS rows in each of its
    per-finger arrays, the same number in each)."""
    kinds = dict(cls.KINDS)
    if not cls.ROWS:
        return st.builds(cls, **{n: kind_strategy(k) for n, k in kinds.items()})

    def rows(count: int) -> st.SearchStrategy[Any]:
        per_finger = {r: st.tuples(*[kind_strategy(kinds[r].item)] * count) for r in cls.ROWS}
        return st.builds(cls, **{n: kind_strategy(k) for n, k in kinds.items()} | per_finger)

    return st.integers(1, m.MAX_FINGERS).flatmap(rows)
