"""Episode stacks (qddhand.gym; docs/design.md §3.5): one process, one session per episode.

With the ``episodes`` option a service process does not run one session and exit. It
subscribes to :class:`~qddhand.proto.messages.EpisodeRequest` on ``hand/{id}/episode`` and
announces itself ready there (its token ``hand/{id}/@alive/NAME``), then runs each episode N
as a fresh session under hand id ``{id}-eN`` with the request's seed and recording path: its
bus, node and world built anew, so an episode depends on its seed alone, not on the ones
before. An ``abort`` request ends episode N's session at once (its waits raise
:class:`~qddhand.services.errors.Stopping`); an aborted episode still queued is skipped. A
recorder skips the episodes that are not recorded. SIGTERM/SIGINT, or the launcher's exit,
end the process between episodes and during one; a failed episode (a participant lost, a
wait timed out) ends it with the exit code of :mod:`~qddhand.services.shell.runner`, which
the env reports.
"""

from __future__ import annotations

import dataclasses
import os
import queue
import signal
import threading
from collections.abc import Callable
from typing import Any

from qddhand.hand_model.params import MAX_FINGERS
from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError
from qddhand.services.errors import Stopping
from qddhand.services.shell.bus import Bus, open_session
from qddhand.services.shell.config import ServiceConfig
from qddhand.services.shell.log import ServiceLog
from qddhand.services.shell.topology import service_graph

#: How often a process waiting for its next episode looks for its launcher, s.
POLL_S = 0.1

Body = Callable[[ServiceConfig, Bus, ServiceLog], None]


def episode_config(cfg: ServiceConfig, req: m.EpisodeRequest) -> ServiceConfig:
    """The configuration of episode ``req.episode`` of the stack ``cfg`` serves."""
    return dataclasses.replace(
        cfg,
        hand_id=keys.episode_hand(cfg.hand_id, req.episode),
        seed=req.seed,
        record=bool(req.record_path),
        record_path=req.record_path,
        episodes=False,
    )


class EpisodeServer:
    """Runs ``body`` once per episode request (see the module docstring)."""

    def __init__(self, cfg: ServiceConfig, body: Body, log: ServiceLog) -> None:
        self.cfg, self.body, self.log = cfg, body, log
        graph = service_graph(cfg.graph, None, MAX_FINGERS)
        self.recorder = cfg.name in graph.recorders
        self.requests: queue.Queue[m.EpisodeRequest] = queue.Queue()
        self.aborted: set[int] = set()
        self.current: tuple[int, Bus] | None = None
        self.ending = ""
        self._lock = threading.Lock()
        self._parent = int(os.environ.get("QDD_PARENT_PID") or 0)

    def _on_request(self, sample: Any) -> None:
        try:
            req = m.EpisodeRequest.decode(sample.payload.to_bytes())
        except ProtoError as e:
            self.log.warning("rejected message", key=str(sample.key_expr), error=str(e))
            return
        if not req.abort:
            self.requests.put(req)
            return
        with self._lock:
            self.aborted.add(req.episode)
            if self.current is not None and self.current[0] == req.episode:
                self.current[1].request_stop(f"episode {req.episode} aborted")

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self.ending = f"{signal.Signals(signum).name} received"

    def serve(self) -> None:
        """Until a stop signal or the launcher's exit; raises what a failed episode raised."""
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
        session = open_session(self.cfg)
        try:
            sub = session.declare_subscriber(keys.episode(self.cfg.hand_id), self._on_request)
            token = session.liveliness().declare_token(keys.alive(self.cfg.hand_id, self.cfg.name))
            self.log.info("serving episodes", key=keys.episode(self.cfg.hand_id))
            while not self.ending:
                if self._parent and os.getppid() != self._parent:
                    self.ending = "launcher exited"
                    break
                try:
                    req = self.requests.get(timeout=POLL_S)
                except queue.Empty:
                    continue
                self._episode(req)
            self.log.info("stopping", reason=self.ending)
            token.undeclare()
            sub.undeclare()
        finally:
            session.close()
            for s, h in old.items():
                signal.signal(s, h)

    def _episode(self, req: m.EpisodeRequest) -> None:
        if req.episode in self.aborted or (self.recorder and not req.record_path):
            return
        cfg = episode_config(self.cfg, req)
        self.log.info("episode", episode=req.episode, seed=req.seed, hand=cfg.hand_id)
        with Bus(cfg, self.log) as bus:
            with self._lock:
                self.current = (req.episode, bus)
                if req.episode in self.aborted:
                    bus.request_stop(f"episode {req.episode} aborted")
            try:
                self.body(cfg, bus, self.log)
            except Stopping as e:
                if req.episode not in self.aborted:
                    self.ending = str(e)  # a stop signal during the episode
            finally:
                with self._lock:
                    self.current = None
