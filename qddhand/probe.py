"""Health probe of a running service (compose healthcheck, `qddhand health`)."""

from __future__ import annotations

import threading

from qddhand.proto import keys
from qddhand.services.shell.bus import open_session
from qddhand.services.shell.config import ServiceConfig


def check_health(cfg: ServiceConfig, name: str, timeout_s: float) -> tuple[bool, str]:
    """(ok, one line): the liveliness token of ``name`` exists and it published health."""
    got = threading.Event()
    with open_session(cfg) as session:
        session.declare_subscriber(keys.health(cfg.hand_id, name), lambda s: got.set())
        replies = session.liveliness().get(keys.alive(cfg.hand_id, name), timeout=timeout_s)
        alive = any(r.ok is not None for r in replies)
        if not alive:
            return False, f"{name}: no liveliness token on hand {cfg.hand_id}"
        if not got.wait(timeout_s):
            return False, f"{name}: alive but no health message within {timeout_s:g} s"
    return True, f"{name}: healthy"
