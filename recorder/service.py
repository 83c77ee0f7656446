"""recorder service: every message of one hand into one MCAP file (docs/design.md §6), or a
split recording, a directory of them (``split_size_mb``, ``split_duration_s``:
recorder.splits).

One FIFO subscription on ``hand/{id}/**`` read in the loop thread (no Python callback per
message: docs/design.md §9); the liveliness token is declared after it, so physics (which
waits for the recorder) starts only once the recorder is subscribed. The file is flushed
every ``FLUSH_S``; the session ends on SIGTERM/SIGINT (queued samples are drained within
``DRAIN_S``) or when every watched service (:func:`watched`: the graph's lockstep
participants) seen alive is gone, the queue is empty once, and the verdict arrived (or
``GRACE_S`` after that): a backlog is recorded in full however long it takes. Log time
follows the session's time base (recorder.timebase: control time in lockstep, wall epoch ns
in realtime); a stamp outside the session is refused like a malformed message. Each
sender's health is checked against what was received, and each loss filed as a ``gap``
event (recorder.losses). Publishes nothing but its health and token.

A file that cannot be written (a full disk) is finished at its last flush, valid
(recorder.sink): one error line says so, and the recorder goes on reading (its health in
state ``fault``) to the session's end, so that no sender waits on it; the launcher judges
the run from the file's ``stopped`` record.

User streams (keys outside the built-in contract, recorder.user_streams): the first sample
of one asks its publisher's schema (services.shell.schemas, a query answered in the loop's
own polls: the loop never waits for it) and parks the key's samples until the schema
arrives (then they are recorded under it) or ``SCHEMA_TIMEOUT_S`` passes (then they are
refused and counted, one log line for the key). At the end, schemas still awaited are
waited for at most that long before the file is finished.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import zenoh

from qddhand.hand_model.params import HandParams, hand_path
from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError
from qddhand.recorder import format as fmt
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.losses import Gap, LossTracker, gap_event
from qddhand.recorder.splits import SplitPolicy
from qddhand.recorder.timebase import TimeBase
from qddhand.recorder.user_streams import UserStreams
from qddhand.recorder.writer import SessionWriter
from qddhand.scenarios.loader import Scenario, load_scenario
from qddhand.services.errors import ServiceError
from qddhand.services.shell.bus import WAKE, Bus
from qddhand.services.shell.config import ServiceConfig
from qddhand.services.shell.graph import Graph
from qddhand.services.shell.health import HealthReporter, LoopStats
from qddhand.services.shell.log import ServiceLog
from qddhand.services.shell.memory import release_free_memory
from qddhand.services.shell.params import hand_params, hand_source, node_graph
from qddhand.services.shell.schemas import SCHEMA_TIMEOUT_S, SchemaClient
from qddhand.services.shell.stamps import StampClock

QUEUE = 65536  # samples; a full FIFO blocks the network thread (nothing is dropped)
FLUSH_S = 0.5  # wall s between durable flushes: the most a killed recorder loses
GRACE_S = 2.0  # wall s to wait for a verdict once every watched service is gone, queue empty
DRAIN_S = 0.5  # wall s at most spent draining the queue when stopping
BATCH = 4096  # samples handled between two checks of the loop conditions
#: samples in one pass that make a backlog (about 60 ms of a 2-finger hand's streams, 4.5 MiB
#: of Zenoh buffers; a pass takes about 90 when the loop keeps up): once it has drained, the
#: heap's free pages go back (a 30-min soak kept 12 MiB of a smaller one than BATCH for good)
BACKLOG = 512
IDLE_S = 0.01  # wall s asleep when the queue is empty: the loop drains it in batches


def output_path(cfg: ServiceConfig, scenario_name: str, now_s: float | None = None) -> Path:
    """``cfg.record_path``, else ``{record_dir}/{YYYYmmdd-HHMMSS}_{scenario}_{hand}.mcap``."""
    if cfg.record_path:
        return Path(cfg.record_path)
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(now_s))
    name = re.sub(r"[^A-Za-z0-9_-]", "-", scenario_name)
    base = Path(cfg.record_dir) / f"{stamp}_{name}_{cfg.hand_id}"
    p, n = base.with_suffix(".mcap"), 1
    while p.exists():  # two sessions started within one second
        n += 1
        p = base.parent / f"{base.name}-{n}.mcap"
    return p


def split_policy(cfg: ServiceConfig) -> SplitPolicy | None:
    """How the recording splits (None: one file)."""
    if not (cfg.split_size_mb or cfg.split_duration_s):
        return None
    return SplitPolicy(round(cfg.split_size_mb * 1e6), round(cfg.split_duration_s * 1e9))


def watched(graph: Graph) -> frozenset[str]:
    """The services whose end ends the session: the graph's lockstep participants."""
    return frozenset(graph.barrier)


def session_records(cfg: ServiceConfig, scenario: Scenario, params: HandParams) -> dict[str, dict]:
    """The ``session`` and ``hand_params`` metadata records (units in names)."""
    return {
        fmt.SESSION: {
            "scenario": scenario.name,
            "seed": cfg.seed,
            "clock": cfg.clock,
            "hand_id": cfg.hand_id,
            "duration_s": scenario.duration_s,
            "dt_s": scenario.dt_s,
            "impedance_every": scenario.impedance_every,
            "health_hz": cfg.health_hz,
            "overrides": cfg.overrides(),
            "config": cfg.to_dict(),
        },
        fmt.HAND_PARAMS: params.to_dict(),
    }


def time_base(cfg: ServiceConfig, scenario: Scenario, stamps: StampClock) -> TimeBase:
    """Lockstep: control time up to the scenario's end; realtime: this moment as the start,
    the stamps on ``stamps`` (the bus's)."""
    if cfg.clock == "realtime":
        return TimeBase.realtime(stamps=stamps)
    return TimeBase.lockstep(scenario.duration_s)


def attachments(cfg: ServiceConfig, scenario: Scenario) -> list[tuple[str, bytes]]:
    """The scenario TOML and the hand parameter file (if any: ``--params`` or the scenario's
    ``hand``), by file name."""
    hand = hand_source(cfg, scenario)
    files = [Path(scenario.source)] + ([hand_path(hand)] if hand else [])
    try:
        return [(p.name, p.read_bytes()) for p in files]
    except OSError as e:
        raise ServiceError(f"cannot read a file to attach: {e}") from None


def body(cfg: ServiceConfig, bus: Bus, log: ServiceLog) -> None:
    scenario = load_scenario(cfg.scenario, cfg.overrides())
    params = hand_params(cfg, scenario)
    path = output_path(cfg, scenario.name)
    sub = bus.session.declare_subscriber(
        keys.everything(cfg.hand_id), zenoh.handlers.FifoChannel(QUEUE)
    )
    try:
        writer = SessionWriter(
            path,
            session_records(cfg, scenario, params),
            attachments(cfg, scenario),
            time_base(cfg, scenario, bus.stamps),
            split_policy(cfg),
        )
    except RecordingError as e:
        raise ServiceError(str(e)) from None
    path = writer.path
    log.info("recording", path=str(path))
    try:
        with writer:
            outcome = _record(
                cfg, bus, log, sub, writer, services=watched(node_graph(cfg, params.n_fingers))
            )
            writer.finish(outcome)
    except RecordingError as e:
        raise ServiceError(str(e)) from None
    finally:
        sub.undeclare()
    totals = writer.totals()
    for key, st in totals.items():
        log.info("channel", key=keys.split(key)[1], messages=st["count"], rejected=st["rejected"])
    splits = {} if writer.splitter is None else {"splits": writer.splitter.index + 1}
    log.info("recording", path=str(path), messages=sum(writer.counts().values()), **splits)


def _record(
    cfg: ServiceConfig,
    bus: Bus,
    log: ServiceLog,
    sub: zenoh.Subscriber,
    w: SessionWriter,
    *,
    services: frozenset[str],
) -> dict | None:
    """The receive loop until ``services`` have ended; returns the verdict as a dict (None
    if none arrived)."""
    stats = LoopStats()
    recorded = [0]
    verdict: m.Verdict | None = None
    losses = LossTracker(cfg.hand_id, cfg.name, exact_start=cfg.clock == "lockstep")
    health_prefix = keys.health_all(cfg.hand_id)[:-1]
    origin_ns = w.time_base.origin_ns if w.time_base is not None else 0

    def refused(key: str, n: int, why: str) -> None:
        bus.rejected += n  # counted like any refusal; one line for the key, not one per sample
        log.warning("user stream refused", key=key, error=why, rejected=n)

    def registered(key: str, cls: type) -> None:
        log.info("user stream", key=key, schema=fmt.schema_name(cls), version=cls.VERSION)

    users = UserStreams(w, SchemaClient(bus.session), refused=refused, registered=registered)

    def keep(key: str, payload: bytes, pub_ns: int | None) -> None:
        key = keys.recorded(key)
        if users.parks(key):
            why = users.take(key, payload, time.time_ns(), pub_ns)
            if why:
                bus.reject(key, RecordingError(why))
            return
        write(key, payload, time.time_ns(), pub_ns)

    def write(key: str, payload: bytes, rx_ns: int, pub_ns: int | None) -> None:
        nonlocal verdict
        if not w.stopped:  # else the file is finished: only the verdict still matters
            why = w.record(key, payload, rx_ns, pub_ns)
            if why:
                bus.reject(key, RecordingError(why))
                return
            recorded[0] += 1
        if key == verdict_key and verdict is None:
            try:
                verdict = m.Verdict.decode(payload)
            except ProtoError as e:
                bus.reject(key, e)

    def check(payload: bytes) -> None:
        """A sender's health: file an event for each stream short of its count."""
        try:
            h = m.Health.decode(payload)
        except ProtoError:
            return  # refused and counted by the writer
        if h.service not in bus.seen:  # no live sender: a replay (tokens are not replayed)
            return
        file_gaps(losses.health(h, (h.t_ns - origin_ns) * 1e-9))

    def file_gaps(gaps: list[tuple[Gap, int, int]]) -> None:
        for gap, tick, t_ns in gaps:
            event = gap_event(gap, cfg.name, tick, t_ns)
            keep(keys.event(cfg.hand_id, cfg.name), event.encode(), None)
            log.warning(
                "messages lost",
                key=keys.split(gap.key)[1],
                lost=gap.lost,
                from_s=f"{gap.from_s:.3f}",
                to_s=f"{gap.to_s:.3f}",
            )

    verdict_key = keys.verdict(cfg.hand_id)
    # its own health straight to the file: delivered through its own full queue, the put
    # would block the thread that drains it (and so the recorder, for good)
    health = HealthReporter(
        bus,
        stats,
        extra_counts=lambda: {"recorded": recorded[0], "lost": losses.lost},
        own=lambda k, p: keep(k, p, None),
    )
    bus.watch(services)
    bus.declare_token()
    try_recv = sub.try_recv
    gone_since: float | None = None
    told = False  # the stop's error line logged
    next_flush = time.monotonic() + FLUSH_S
    backlog = False  # a pass took BACKLOG samples or more: they had queued

    def handle(s: zenoh.Sample) -> None:
        att = s.attachment
        if att is not None and att.to_bytes() == WAKE:
            return
        ts = s.timestamp
        key, payload = str(s.key_expr), s.payload.to_bytes()
        losses.receive(key)
        keep(key, payload, ts.get_time_as_ntp64().as_nanos() if ts is not None else None)
        if key.startswith(health_prefix):
            check(payload)

    while True:
        n = 0
        while n < BATCH and (s := try_recv()) is not None:
            handle(s)
            n += 1
        if n >= BACKLOG:
            backlog = True
        elif backlog:  # drained: give back what the queued samples' buffers held
            backlog = False
            release_free_memory()
        users.poll(write)
        now = time.monotonic()
        if now >= next_flush:
            w.flush()
            next_flush = now + FLUSH_S
        stats.mark(now)
        told = told or _tell_stop(w, log)
        health.poll(w.last_tick, w.last_t_ns, state="fault" if w.stopped else "running")
        if bus.stop.is_set():
            log.info("stopping", reason=bus.stop_reason or "stop requested")
            break
        # seen by the liveliness callback, not here: a short run (a starved recorder) can
        # come and go between two looks at ``alive``
        seen = bus.seen & services
        if seen and not bus.alive & services:
            # the grace runs from the first pass that emptied the queue: a backlog (a
            # starved recorder's, up to QUEUE samples) is recorded whatever it takes
            if n < BATCH and gone_since is None:
                gone_since = now
            if gone_since is not None and (verdict is not None or now - gone_since > GRACE_S):
                log.info("session over", participants=",".join(sorted(seen)))
                break
        else:
            gone_since = None
        if n == 0:
            time.sleep(IDLE_S)
    deadline = time.monotonic() + DRAIN_S
    while time.monotonic() < deadline and (s := try_recv()) is not None:
        handle(s)
    if users.waiting:
        end = time.monotonic() + SCHEMA_TIMEOUT_S + 0.5

        def wait() -> bool:
            time.sleep(IDLE_S)
            return time.monotonic() < end

        users.settle(write, wait)
    file_gaps(losses.finish())
    if not told:
        _tell_stop(w, log)
    health.poll(w.last_tick, w.last_t_ns, state="done", force=True)
    if losses.lost:
        log.warning("messages lost in all", lost=losses.lost)
    if verdict is None:
        log.warning("no verdict received")
    return verdict.to_dict() if verdict is not None else None


def _tell_stop(w: SessionWriter, log: ServiceLog) -> bool:
    """Log the one error line of a file finished early (:attr:`SessionWriter.stopped`);
    whether it was."""
    if not w.stopped:
        return False
    kept = w.out.kept
    n = kept.message_count if kept is not None else 0
    base = w.time_base
    origin = base.log_ns(base.origin_ns) if base is not None else 0
    end_s = (kept.message_end_time - origin) * 1e-9 if n else 0.0
    log.error(
        "recording stopped: the file is finished at its last flush, valid; the rest of the "
        "session is not recorded",
        path=str(w.path),
        error=w.stopped,
        messages=n,
        up_to_s=f"{end_s:.3f}",
    )
    return True
