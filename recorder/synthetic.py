"""A small deterministic fake session (no zenoh, no physics) for tests and demos.

Per 1 ms tick: rotor, encoder per finger and truth; every 5 ticks command per
finger and coordinator state; every 50 ticks a health message (wall-clock ``wall_ns``,
publish time = now); a verdict at the end.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator

from proto import keys
from proto import messages as m
from recorder.writer import SessionWriter

DT_NS = 1_000_000
FINGERS = 2


def messages(hand_id: str = "h0", ticks: int = 100, seed: int = 0) -> Iterator[tuple[str, object]]:
    """(key, message) of a fake session, in publication order."""
    h = hand_id
    for k in range(ticks):
        t = k * DT_NS
        a = 0.001 * k + 0.1 * seed
        rotors = ((a, -a),) * FINGERS
        yield keys.rotor(h), m.RotorState(k, t, rotors, ((1.0, -1.0),) * FINGERS)
        for f in range(FINGERS):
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
                ((a, 0.1), (a, 0.2)),
                ((a, 0.5), (a, 0.5)),
                1.5,
                (0.1, 0.2),
                (obj,),
            ),
        )
        if k % 5 == 0:
            for f in range(FINGERS):
                yield keys.command(h, f), m.TorqueCommand(k, t, f, (0.01, -0.01), k == 0)
            mat = ((1.0, 2.0), (3.0, 4.0))
            yield (
                keys.state(h),
                m.CoordinatorState(
                    k, t, "press", "approach", ("cartesian", "joint"), mat, mat, mat, mat, mat, mat
                ),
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
    path: str | os.PathLike[str], ticks: int = 100, seed: int = 0, hand_id: str = "h0"
) -> SessionWriter:
    """Write a finished fake recording; returns the (finished) writer."""
    w = SessionWriter(
        path,
        {
            "session": {"scenario": "press", "seed": seed, "clock": "lockstep", "hand_id": hand_id},
            "hand_params": {"n1": 2.57},
        },
        [("press.toml", b'name = "press"\n')],
    )
    verdict = None
    for key, msg in messages(hand_id, ticks, seed):
        w.record(key, msg.encode(), time.time_ns(), None)
        verdict = msg
    w.finish(verdict.to_dict())
    return w
