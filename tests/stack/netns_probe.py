"""A test's eyes inside one of scripts/netns-hosts' namespaces (a test process cannot open a
Zenoh session in another namespace): a client of that host's router that prints one line
per event and, every 50 ms of physics time, one per ground truth sample, then flushes.

    truth T_NS HELD        HELD 1 when the ball is held (helpers.holds_ball), else 0
    event SOURCE KIND T_NS

    ip netns exec NS python tests/stack/netns_probe.py HAND_ID
"""

from __future__ import annotations

import sys
import threading
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from helpers import client, holds_ball

from qddhand.proto import keys
from qddhand.proto import messages as m

EVERY_NS = 50_000_000


def main(hand_id: str) -> None:
    lock, last = threading.Lock(), [0]

    def say(line: str) -> None:
        with lock:
            print(line, flush=True)

    def truth(s) -> None:
        t = m.GroundTruth.decode(s.payload.to_bytes())
        if t.t_ns - last[0] >= EVERY_NS:
            last[0] = t.t_ns
            say(f"truth {t.t_ns} {int(holds_ball(t))}")

    def event(s) -> None:
        e = m.Event.decode(s.payload.to_bytes())
        say(f"event {e.source} {e.kind} {e.t_ns}")

    with client(7447) as session:
        session.declare_subscriber(keys.truth(hand_id), truth)
        session.declare_subscriber(f"{keys.hand(hand_id)}/event/*", event)
        say("probe up")
        sys.stdin.read()  # until the test closes our stdin


if __name__ == "__main__":
    main(sys.argv[1])
