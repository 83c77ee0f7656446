"""The recorder's own health never goes through its own subscription: with its queue full, a
put delivered there would block the one thread that drains it, for good (a 30 s lockstep
press under SCHED_FIFO hung so; docs/design.md §9)."""

from __future__ import annotations

import threading

import zenoh
from helpers import standalone_router

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.services.shell.bus import Bus
from qddhand.services.shell.config import resolve
from qddhand.services.shell.health import HealthReporter, LoopStats
from qddhand.services.shell.log import service_log


def test_own_health_bypasses_a_full_own_queue(hand_id, tmp_path):
    with standalone_router(tmp_path / "router.log") as port:
        env = {"QDD_CONNECT": f"tcp/127.0.0.1:{port}", "QDD_HAND_ID": hand_id}
        cfg = resolve("recorder", env=env)
        with Bus(cfg, service_log(cfg.name, "error")) as bus:
            sub = bus.session.declare_subscriber(
                keys.everything(hand_id), zenoh.handlers.FifoChannel(2)
            )
            own: list[tuple[str, bytes]] = []
            health = HealthReporter(bus, LoopStats(), own=lambda k, p: own.append((k, p)))
            done = threading.Event()

            def publish() -> None:
                for tick in range(20):  # ten times what the queue holds, nothing drains it
                    health.poll(tick, tick * 1_000_000, force=True)
                done.set()

            threading.Thread(target=publish, daemon=True).start()
            assert done.wait(10), "a health put blocked on the recorder's own full queue"
            assert [m.Health.decode(p).tick for _, p in own] == list(range(20))
            assert {k for k, _ in own} == {keys.health(hand_id, "recorder")}
            assert sub.try_recv() is None  # none of it came back through the subscription
            sub.undeclare()
