"""`qddhand status`: a live table of every service of a running stack.

Follows one hand's health messages, liveliness tokens and fault events through its own Zenoh
session; redraws every ``interval_s`` until Ctrl-C (or prints once with ``once``). One row
per service heard from, and one per service of the hand (:func:`hand_services`: a foc per
finger) even before it answers.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Iterable
from typing import TextIO

import zenoh

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError
from qddhand.services.errors import ServiceError
from qddhand.services.shell.bus import open_session
from qddhand.services.shell.config import ServiceConfig
from qddhand.services.shell.graph import Graph

FAULT_KINDS = (m.EventKind.WATCHDOG, m.EventKind.FAULT, m.EventKind.REARMED)
COLUMNS = (
    ("SERVICE", 12),
    ("STATE", 8),
    ("ALIVE", 5),
    ("LOOP Hz", 8),
    ("P50 us", 8),
    ("P99 us", 8),
    ("MAX us", 8),
    ("MISSES", 7),
    ("REJECTED", 8),
    ("DROPS", 6),
    ("IN P99 ms", 9),
    ("IN MAX ms", 9),
    ("STALE", 6),
    ("CPU %", 6),
    ("AGE s", 6),
    ("LAST FAULT", 0),
)


def hand_services(graph: Graph) -> tuple[str, ...]:
    """The services of a hand's graph that report health and run a loop: each has a row
    from the start."""
    return tuple(n.name for n in graph.nodes.values() if n.health and n.sched == "loop")


class StackView:
    """What the operator knows of one hand's services (fed by Zenoh callbacks); the
    ``expected`` ones have a row from the start."""

    def __init__(self, expected: Iterable[str] = ()) -> None:
        self.expected = frozenset(expected)
        self.lock = threading.Lock()
        self.health: dict[str, tuple[m.Health, float]] = {}
        self.alive: set[str] = set()
        self.fault: dict[str, str] = {}

    def on_health(self, s: zenoh.Sample) -> None:
        with contextlib.suppress(ProtoError), self.lock:
            h = m.Health.decode(s.payload.to_bytes())
            self.health[h.service] = (h, time.monotonic())

    def on_event(self, s: zenoh.Sample) -> None:
        with contextlib.suppress(ProtoError), self.lock:
            e = m.Event.decode(s.payload.to_bytes())
            if e.kind in FAULT_KINDS:
                self.fault[e.source] = f"{e.kind}: {e.detail}"

    def on_alive(self, s: zenoh.Sample) -> None:
        name = str(s.key_expr).rsplit("/", 1)[-1]
        with self.lock:
            (self.alive.add if s.kind == zenoh.SampleKind.PUT else self.alive.discard)(name)

    def table(self) -> str:
        now = time.monotonic()
        with self.lock:
            names = sorted(set(self.health) | self.alive | self.expected)
            rows = [" ".join(f"{t:<{w}}" if w else t for t, w in COLUMNS)]
            for n in names:
                h, seen = self.health.get(n, (None, now))
                cells = [n, h.state if h else "?", "yes" if n in self.alive else "no"]
                if h:
                    cells += [
                        f"{h.loop_hz:.0f}",
                        f"{h.period_p50_us:.0f}",
                        f"{h.period_p99_us:.0f}",
                        f"{h.period_max_us:.0f}",
                        str(h.deadline_misses),
                        str(h.rejected),
                        str(h.queue_drops),
                        f"{h.input_age_p99_us / 1e3:.1f}",
                        f"{h.input_age_max_us / 1e3:.1f}",
                        str(h.rejected_stale),
                        f"{h.cpu_pct:.0f}",
                        f"{now - seen:.1f}",
                    ]
                else:
                    cells += ["-"] * (len(COLUMNS) - 4)
                cells.append(self.fault.get(n, ""))
                rows.append(
                    " ".join(
                        f"{c:<{w}}" if w else c for c, (_, w) in zip(cells, COLUMNS, strict=True)
                    )
                )
        return "\n".join(rows)


def status(
    cfg: ServiceConfig,
    once: bool,
    interval_s: float = 0.5,
    out: TextIO = sys.stdout,
    expected: Iterable[str] = (),
) -> int:
    """The table of hand ``cfg.hand_id``'s services, ``expected`` ones included."""
    view = StackView(expected)
    h = cfg.hand_id
    with open_session(cfg) as session:
        session.declare_subscriber(keys.health_all(h), view.on_health)
        session.declare_subscriber(keys.event_all(h), view.on_event)
        session.liveliness().declare_subscriber(keys.alive_all(h), view.on_alive, history=True)
        if once:
            time.sleep(max(1.5, interval_s))
            if not view.health and not view.alive:
                raise ServiceError(f"no service of hand {h} answers on {','.join(cfg.connect)}")
            print(view.table(), file=out)
            return 0
        try:
            while True:
                print(
                    f"\x1b[H\x1b[2Jhand {h} on {','.join(cfg.connect)}  (Ctrl-C to quit)\n",
                    file=out,
                )
                print(view.table(), file=out, flush=True)
                time.sleep(interval_s)
        except KeyboardInterrupt:
            return 0
