"""A small deterministic fake session (no zenoh, no physics) for tests and demos, of a hand
of ``n_fingers`` (default: the paper's two).

Per 1 ms tick: rotor, encoder per finger and truth; every 5 ticks command per
finger and coordinator state; every 50 ticks a health message (wall-clock ``wall_ns``,
publish time = now); a verdict at the end.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.recorder.writer import SessionWriter

DT_NS = 1_000_000
FINGERS = 2  # the paper's hand


def messages(
    hand_id: str = "h0", ticks: int = 100, seed: int = 0, n_fingers: int = FINGERS
) -> Iterator[tuple[str, object]]:
    """(key, message) of a fake session, in publication order."""
    h, fingers = hand_id, range(n_fingers)
    for k in range(ticks):
        t = k * DT_NS
        a = 0.001 * k + 0.1 * seed
        rotors = ((a, -a),) * n_fingers
        yield keys.rotor(h), m.RotorState(k, t, rotors, ((1.0, -1.0),) * n_fingers)
        for f in fingers:
            yield (
                keys.encoder(h, f),
                m.EncoderReading(
                    k,
                    t,
                    f,
                    (k, -k),
                    (1.0, -1.0),
                    (0.1, 0.2),
                    (0.0, 0.0),
                    0.5,
                    (25.0, 25.0),
                    m.Status.OK,
                    (0.01, -0.01),
                ),
            )
        obj = m.ObjectState("ball", (0.0, 0.0, 0.03), (0.0, 0.0, 0.0, 1.0), 0.2)
        yield (
            keys.truth(h),
            m.GroundTruth(
                k,
                t,
                (0, 0, 0.1),
                tuple((a, 0.1 * (f + 1)) for f in fingers),
                ((a, 0.5),) * n_fingers,
                1.5,
                tuple(0.1 * (f + 1) for f in fingers),
                (obj,),
            ),
        )
        if k % 5 == 0:
            for f in fingers:
                yield keys.command(h, f), m.TorqueCommand(k, t, f, (0.01, -0.01), k == 0)
            mat = tuple((2.0 * f + 1, 2.0 * f + 2) for f in fingers)
            space = tuple(("cartesian", "joint")[f % 2] for f in fingers)
            yield (
                keys.state(h),
                m.CoordinatorState(k, t, "press", "approach", space, mat, mat, mat, mat, mat, mat),
            )
        if k % 50 == 0:
            yield (
                keys.health(h, "physics"),
                m.Health(
                    k,
                    t,
                    "physics",
                    "running",
                    1000.0,
                    1.0,
                    2.0,
                    3.0,
                    0,
                    0,
                    0,
                    4.0,
                    5.0,
                    6.0,
                    0,
                    {},
                    time.time_ns(),
                    0.5,
                    20.0,
                ),
            )
    t = ticks * DT_NS
    yield keys.verdict(h), m.Verdict(ticks, t, "press", True, "ok", {"peak_force_n": 1.5})


def write_session(
    path: str | os.PathLike[str],
    ticks: int = 100,
    seed: int = 0,
    hand_id: str = "h0",
    n_fingers: int = FINGERS,
) -> SessionWriter:
    """Write a finished fake recording; returns the (finished) writer. Its ``hand_params``
    list ``n_fingers`` fingers (the paper's hand has no list here: older recordings)."""
    hand: dict = {"n1": 2.57}
    if n_fingers != FINGERS:
        hand["fingers"] = [{"yaw_rad": 2 * math.pi * f / n_fingers} for f in range(n_fingers)]
    w = SessionWriter(
        path,
        {
            "session": {"scenario": "press", "seed": seed, "clock": "lockstep", "hand_id": hand_id},
            "hand_params": hand,
        },
        [("press.toml", b'name = "press"\n')],
    )
    verdict = None
    for key, msg in messages(hand_id, ticks, seed, n_fingers):
        w.record(key, msg.encode(), time.time_ns(), None)
        verdict = msg
    w.finish(verdict.to_dict())
    return w
