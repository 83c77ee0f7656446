"""router service: the stack's Zenoh router (Python zenoh in router mode, JSON5 config).

Listens on ``--connect`` endpoints (loopback by default); declares a liveliness token and
publishes health so compose healthchecks and ``qddhand status`` can see it.
"""

from __future__ import annotations

import time

from services.shell.bus import Bus
from services.shell.config import ServiceConfig
from services.shell.health import HealthReporter, LoopStats
from services.shell.log import ServiceLog

PERIOD_S = 0.25


def body(cfg: ServiceConfig, bus: Bus, log: ServiceLog) -> None:
    stats = LoopStats()
    health = HealthReporter(bus, stats)
    bus.declare_token()
    log.info("listening", endpoints=",".join(cfg.connect))
    while not bus.stop.wait(PERIOD_S):
        stats.mark(time.monotonic())
        health.poll(0, 0)
    bus.check_stop()
