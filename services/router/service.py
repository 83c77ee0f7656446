"""router service: the stack's Zenoh router (Python zenoh in router mode, JSON5 config).

Listens on ``--connect`` endpoints (loopback by default) and links to the routers of
``--router-links`` (one router per host, services on a host clients of its own:
docs/deployment.md); declares a liveliness token and publishes health so compose
healthchecks and ``qddhand status`` can see it.
"""

from __future__ import annotations

import time

from qddhand.services.shell.bus import Bus
from qddhand.services.shell.config import ServiceConfig
from qddhand.services.shell.health import HealthReporter, LoopStats
from qddhand.services.shell.log import ServiceLog
from qddhand.services.shell.pacer import apply_realtime_policy

PERIOD_S = 0.25


def body(cfg: ServiceConfig, bus: Bus, log: ServiceLog) -> None:
    # the loops' messages cross it (between hosts, in the secure profile): its Zenoh threads
    # run where the loops' own do, one step below them (docs/design.md §9)
    apply_realtime_policy(log, cfg.rt_priority, cfg.cpus)
    stats = LoopStats()
    health = HealthReporter(bus, stats)
    bus.declare_token()
    log.info("listening", endpoints=",".join(cfg.connect), links=",".join(cfg.router_links))
    while not bus.stop.wait(PERIOD_S):
        stats.mark(time.monotonic())
        health.poll(0, 0)
    bus.check_stop()
