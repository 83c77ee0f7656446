"""The Zenoh bus of one service: exactly one session, counted publishers, validated inboxes.

Loops read their inputs in their own thread from FIFO channels (no Python callback on the
network thread: docs/design.md §9). zenoh-python's ``recv()`` has no timeout, and a thread
blocked in it runs no Python signal handler, so one *alarm* thread per process watches the
signal wake-up fd, liveliness losses and wait deadlines, and wakes a blocked inbox with a
session-local sample carrying the ``WAKE`` attachment. The inbox then raises
:class:`Stopping`, :class:`ParticipantLost` or :class:`WaitTimeout`.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import threading
import time
from collections.abc import Callable, Iterable
from importlib import resources
from typing import Any

import zenoh

from qddhand.proto import keys
from qddhand.proto.errors import ProtoError
from qddhand.services.errors import (
    ConfigError,
    ParticipantLost,
    ServiceError,
    Stopping,
    WaitTimeout,
)
from qddhand.services.shell.config import ServiceConfig
from qddhand.services.shell.log import ServiceLog
from qddhand.services.shell.security import profile
from qddhand.services.shell.stamps import StampClock, is_off_clock

WAKE = b"qdd-wake"
_ALARM_PERIOD_S = 0.02
#: Wall s between two log lines of stamps refused as on another clock (the first at once).
CLOCK_LOG_S = 10.0
#: A watched participant's loss fails a blocked wait only this long after its liveliness
#: token went: its last messages may still be on their way, since Zenoh sends the token's
#: removal at a higher priority than data (a lockstep coordinator's last command arrived
#: after its token's removal, across routers). The realtime safety chain reads ``lost`` at
#: once and does not wait.
LOSS_GRACE_S = 0.5


def zenoh_config(cfg: ServiceConfig, router: bool = False) -> zenoh.Config:
    """The session config: the packaged JSON5 file (or ``cfg.zenoh_config``) plus options."""
    if cfg.zenoh_config:
        try:
            conf = zenoh.Config.from_file(cfg.zenoh_config)
        except Exception as e:  # zenoh raises ZError with the parser's message
            raise ConfigError(f"zenoh config {cfg.zenoh_config}: {e}") from None
    else:
        name = "router.json5" if router else "client.json5"
        conf = zenoh.Config.from_json5(
            resources.files("qddhand.services.zenoh").joinpath(name).read_text()
        )
    if not router:
        conf.insert_json5("connect/timeout_ms", str(round(cfg.connect_timeout_s * 1000)))
    if cfg.profile == "secure":
        profile.insert(conf, profile.settings(cfg, router))
        return conf
    eps = json.dumps(list(cfg.connect))
    if router:
        conf.insert_json5("listen/endpoints", eps)
        if cfg.router_links:  # (else a --zenoh-config file's own links stand)
            conf.insert_json5("connect/endpoints", json.dumps(list(cfg.router_links)))
    else:
        conf.insert_json5("mode", json.dumps(cfg.mode))
        conf.insert_json5("connect/endpoints", eps)
        if cfg.mode == "peer":  # direct links between services, found through the router
            conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
            conf.insert_json5("scouting/gossip/enabled", "true")
    return conf


def open_session(cfg: ServiceConfig, router: bool = False) -> zenoh.Session:
    """The session of a service or tool; a one-line error when it cannot be opened."""
    conf = zenoh_config(cfg, router)
    if router and cfg.profile == "secure":
        zenoh.init_log_from_env_or(profile.ROUTER_LOG)  # ACL decisions in the router's log
    try:
        return zenoh.open(conf)
    except zenoh.ZError as e:
        if router:
            raise ConfigError(f"cannot open the router on {','.join(cfg.connect)}: {e}") from None
        hint, eps = "is the stack running?", cfg.connect
        if cfg.profile == "secure":
            hint, eps = profile.refused_hint(cfg), profile.tls_endpoints(cfg.connect)
        raise ConfigError(
            f"cannot reach a Zenoh router at {','.join(eps)} ({hint}): "
            + str(e).split(" at /", 1)[0]
        ) from None


class Publisher:
    """A declared publisher that encodes messages, counts them (reported in health) and sums
    the wall time spent publishing (``busy_s``, s: the lockstep driver's timing split).

    ``block``: a put waits for room on a congested link (lockstep: nothing is lost); else
    it drops the message there (realtime: a loop never waits for a stalled reader; the
    recorder counts what it lost, recorder.losses)."""

    __slots__ = ("_put", "busy_s", "count", "key", "zpub")

    def __init__(
        self, session: zenoh.Session, key: str, remote_only: bool = False, block: bool = True
    ) -> None:
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        pub = session.declare_publisher(
            key,
            congestion_control=cc,
            allowed_destination=zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY,
        )
        self.zpub = pub
        self._put = pub.put
        self.key = key
        self.count = 0
        self.busy_s = 0.0

    def put(self, msg: Any) -> None:
        t0 = time.perf_counter()
        self._put(msg.encode())
        self.busy_s += time.perf_counter() - t0
        self.count += 1

    def put_raw(self, payload: bytes) -> None:
        self._put(payload)
        self.count += 1


class Inbox:
    """A subscription read in the loop thread; ``get()`` returns the next *valid* message."""

    def __init__(
        self,
        bus: Bus,
        key: str,
        msg_type: type,
        capacity: int,
        sources: Iterable[str],
        *,
        decode: Callable[[bytes], Any] | None = None,
    ) -> None:
        self.bus = bus
        self.sources = frozenset(sources)
        # who the current wait still needs (a lockstep wait narrows it): a participant that
        # finished and left after sending what we need is not lost to us
        self.waiting_for: frozenset[str] | None = None
        self.key = key
        self.msg_type = msg_type
        self._decode = decode or msg_type.decode
        self._sub = bus.session.declare_subscriber(key, zenoh.handlers.FifoChannel(capacity))
        self._recv = self._sub.recv
        self._try = self._sub.try_recv
        self.wake_key = "/".join("_wake" if c in ("*", "**") else c for c in key.split("/"))
        self.waiting_since: float | None = None
        self.timeout_s = bus.cfg.timeout_s
        self.timed_out = False

    def get(self, timeout_s: float | None = None) -> Any:
        """Block for the next valid message; malformed ones are counted and skipped."""
        if timeout_s is not None:
            self.timeout_s = timeout_s
        decode = self._decode
        while True:
            s = self._try()
            if s is None:
                self.waiting_since = time.monotonic()
                s = self._recv()
                self.waiting_since = None
            att = s.attachment
            if att is not None and att.to_bytes() == WAKE:
                self.bus.check_wake(self)
                continue
            try:
                return decode(s.payload.to_bytes())
            except ProtoError as e:
                self.bus.reject(self.key, e)

    def needed(self) -> frozenset[str]:
        """The sources whose loss fails the current wait."""
        return self.sources if self.waiting_for is None else self.waiting_for

    def drain(self) -> list:
        """Every valid message already received (non-blocking)."""
        out = []
        while (s := self._try()) is not None:
            att = s.attachment
            if att is not None and att.to_bytes() == WAKE:
                continue
            try:
                out.append(self._decode(s.payload.to_bytes()))
            except ProtoError as e:
                self.bus.reject(self.key, e)
        return out


class Queryable:
    """A queryable read in the loop thread: ``drain()`` returns pending queries to answer."""

    def __init__(self, session: zenoh.Session, key: str, capacity: int) -> None:
        self._q = session.declare_queryable(key, zenoh.handlers.FifoChannel(capacity))
        self.key = key

    def drain(self) -> list:
        out = []
        while (q := self._q.try_recv()) is not None:
            out.append(q)
        return out


class Bus:
    """One service's Zenoh session and everything declared on it; closed on every exit path."""

    def __init__(
        self, cfg: ServiceConfig, log: ServiceLog, router: bool = False, signals: bool = True
    ) -> None:
        """``signals`` False: a bus hosted in another program's thread (qddhand.gym), which
        keeps its own SIGINT/SIGTERM; its owner ends a session by setting :attr:`stop`."""
        self.cfg = cfg
        self.log = log
        self.name = cfg.name
        self.stop = threading.Event()
        self.stop_reason = ""
        self.stamps = StampClock(cfg.stamp_clock)  # realtime t_ns: read and compared on it
        self.rejected = 0
        self.off_clock = 0
        self._reject_logged = 0.0
        self._clock_logged = -CLOCK_LOG_S
        self.publishers: list[Publisher] = []
        self.inboxes: list[Inbox] = []
        self.alive: set[str] = set()
        self.watched: set[str] = set()
        self.lost: set[str] = set()
        self._lost_at: dict[str, float] = {}  # monotonic s of each loss in ``lost``
        self.seen: set[str] = set()  # every service ever seen alive (the callback adds)
        self._closed = False
        self._parent = int(os.environ.get("QDD_PARENT_PID") or 0)
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        self._signals = signals
        if signals:
            self._install_signals()
        try:
            self.session = open_session(cfg, router)
        except ServiceError:
            self._uninstall()
            raise
        self._alarm = threading.Thread(target=self._alarm_loop, name="alarm", daemon=True)
        self._alarm.start()

    # -- declarations -------------------------------------------------------------------
    def publisher(
        self, key: str, remote_only: bool = False, block: bool | None = None
    ) -> Publisher:
        """``remote_only``: never delivered to this session's own subscribers (a put into
        its own full queue would block the one thread that drains it). ``block``: wait for
        room on a congested link (:class:`Publisher`; default: in lockstep only)."""
        block = self.cfg.clock == "lockstep" if block is None else block
        p = Publisher(self.session, key, remote_only, block)
        self.publishers.append(p)
        return p

    def inbox(
        self,
        key: str,
        msg_type: type,
        sources: Iterable[str] = (),
        capacity: int = 1024,
        decode: Callable[[bytes], Any] | None = None,
    ) -> Inbox:
        """Subscribe ``key``; a blocked ``get()`` fails if one of ``sources`` vanishes.
        ``decode``: the validating decoder of a payload (``msg_type.decode`` by default)."""
        box = Inbox(self, key, msg_type, capacity, sources, decode=decode)
        self.watch(box.sources)
        self.inboxes.append(box)
        return box

    def queryable(self, key: str, capacity: int = 64) -> Queryable:
        q = Queryable(self.session, key, capacity)
        return q

    def declare_token(self) -> None:
        """Announce this service alive (call after every subscription is declared)."""
        self._token = self.session.liveliness().declare_token(
            keys.alive(self.cfg.hand_id, self.name)
        )

    def watch(self, names: Iterable[str]) -> None:
        """Track the liveliness of these services (see :meth:`inbox` and :meth:`wait_alive`)."""
        self.watched |= set(names)
        if self.watched:
            self._liveliness()

    def _liveliness(self) -> None:
        """The liveliness subscription (``alive``, ``seen``), once."""
        if not hasattr(self, "_live_sub"):
            self._live_sub = self.session.liveliness().declare_subscriber(
                keys.alive_all(self.cfg.hand_id), self._on_liveliness, history=True
            )

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        if sample.kind == zenoh.SampleKind.PUT:
            self.alive.add(name)
            self.seen.add(name)  # it may be gone before anyone looks at ``alive``
            self.lost.discard(name)  # back (e.g. restarted by compose)
            self._lost_at.pop(name, None)
        else:
            self.alive.discard(name)
            if name in self.watched:
                self._lost_at.setdefault(name, time.monotonic())
                self.lost.add(name)
                self._poke()

    def gone(self, names: Iterable[str]) -> list[str]:
        """Those of ``names`` lost at least :data:`LOSS_GRACE_S` ago, sorted."""
        before = time.monotonic() - LOSS_GRACE_S
        return sorted(n for n in self.lost & set(names) if self._lost_at.get(n, 0.0) <= before)

    def wait_alive(
        self,
        names: Iterable[str],
        timeout_s: float,
        publishers: Iterable[Publisher] = (),
        watch: bool = True,
    ) -> None:
        """Start barrier: every named service alive and every given publisher matched.
        ``watch`` False: their loss later is no error (see :meth:`watch`)."""
        names = set(names)
        pubs = list(publishers)
        if watch:
            self.watch(names)
        else:
            self._liveliness()
        deadline = time.monotonic() + timeout_s
        while not names <= self.alive or not all(p.zpub.matching_status for p in pubs):
            self.check_stop()
            if time.monotonic() > deadline:
                missing = sorted(names - self.alive) or ["(subscriptions not matched)"]
                raise WaitTimeout(
                    f"participants not up after {timeout_s:.0f} s: {', '.join(missing)}"
                )
            time.sleep(0.01)

    # -- stop, loss, timeouts -----------------------------------------------------------
    def ended_by(self, name: str) -> bool:
        """Realtime loops: whether ``name`` (watched) was alive and has now gone."""
        self.watch([name])
        return name in self.seen and name in self.lost

    def check_stop(self, sources: Iterable[str] | None = None) -> None:
        """Raise Stopping on a stop request, ParticipantLost if one of ``sources`` is
        :meth:`gone`."""
        if self.stop.is_set():
            raise Stopping(self.stop_reason or "stop requested")
        gone = self.gone(self.watched if sources is None else sources)
        if gone:
            raise ParticipantLost(f"participant {', '.join(gone)} vanished (liveliness lost)")

    def check_wake(self, box: Inbox) -> None:
        self.check_stop(box.needed())
        if box.timed_out:
            box.timed_out = False
            raise WaitTimeout(f"no message on {box.key} for {box.timeout_s:g} s")

    def reject(self, key: str, err: Exception) -> None:
        """Count a malformed message; log at most one line per second. A stamp refused as
        on another clock (services.shell.stamps) is counted in ``off_clock`` too and logged
        apart: the first at once, then at most every ``CLOCK_LOG_S``."""
        self.rejected += 1
        now = time.monotonic()
        if is_off_clock(str(err)):
            self.off_clock += 1
            if now - self._clock_logged >= CLOCK_LOG_S:
                self._clock_logged = now
                self.log.warning(f"refused {err}", key=key, refused=self.off_clock)
        elif now - self._reject_logged > 1.0:
            self._reject_logged = now
            self.log.warning("rejected message", key=key, error=str(err), rejected=self.rejected)

    def _poke(self) -> None:
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"\0")

    def _alarm_loop(self) -> None:
        while not self._closed:
            r, _, _ = select.select([self._wake_r], [], [], _ALARM_PERIOD_S)
            if r:
                try:
                    os.read(self._wake_r, 512)
                except OSError:
                    return
            if self._parent and os.getppid() != self._parent and not self.stop.is_set():
                self.stop_reason = "launcher exited"
                self.stop.set()
            now = time.monotonic()
            for box in list(self.inboxes):
                since = box.waiting_since
                if since is None:
                    continue
                late = now - since > box.timeout_s
                if late:
                    box.timed_out = True
                if late or self.stop.is_set() or self.gone(box.needed()):
                    self._wake(box)

    def _wake(self, box: Inbox) -> None:
        with contextlib.suppress(zenoh.ZError):
            self.session.put(
                box.wake_key, b"", attachment=WAKE, allowed_destination=zenoh.Locality.SESSION_LOCAL
            )

    def _install_signals(self) -> None:
        self._old_wakeup = signal.set_wakeup_fd(self._wake_w, warn_on_full_buffer=False)
        self._old_handlers = {
            sig: signal.signal(sig, self._on_signal) for sig in (signal.SIGTERM, signal.SIGINT)
        }

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self.request_stop(f"{signal.Signals(signum).name} received")

    def request_stop(self, reason: str) -> None:
        """End the session from any thread: its waits raise :class:`Stopping` (``reason``)."""
        self.stop_reason = reason
        self.stop.set()
        self._poke()

    def _uninstall(self) -> None:
        if self._signals:  # the process's own again (an episode's bus is one of many)
            signal.set_wakeup_fd(self._old_wakeup)
            for sig, handler in self._old_handlers.items():
                signal.signal(sig, handler)
        for fd in (self._wake_r, self._wake_w):
            os.close(fd)

    # -- lifecycle ----------------------------------------------------------------------
    def close(self) -> None:
        """Close the session (a zenoh process that exits unclosed hangs: docs/design.md §9)."""
        if self._closed:
            return
        self._closed = True
        self._poke()
        try:
            self.session.close()
        except zenoh.ZError as e:
            self.log.warning("session close failed", error=str(e))
        self._alarm.join(timeout=1.0)
        self._uninstall()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
