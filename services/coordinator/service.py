"""coordinator service: impedance control and task state machines at the impedance rate.

Lockstep: at every impedance tick k (k % impedance_every == 0) wait encoder(k) of every
finger, answer pending control queries, publish torque command(k) per finger (acting from
k+1), the coordinator state and any events. Subscribes to encoder readings only.
"""

from __future__ import annotations

import dataclasses
import time

from hand_model.params import N_FINGERS
from proto import keys
from proto import messages as m
from proto.errors import ProtoError
from scenarios.loader import load_scenario
from services.coordinator.controller import Coordinator
from services.errors import ConfigError
from services.shell.bus import Bus, Inbox, Publisher, Queryable
from services.shell.config import ServiceConfig
from services.shell.health import HealthReporter, InputStats, LoopStats, admit_input
from services.shell.lockstep import TickCollector
from services.shell.log import ServiceLog
from services.shell.pacer import Pacer, apply_realtime_policy
from services.shell.params import hand_params

FOCS = [f"foc{f}" for f in range(N_FINGERS)]


@dataclasses.dataclass
class CoordinatorIo:
    encoders: Inbox
    control: Queryable
    commands: list[Publisher]
    state: Publisher
    events: Publisher
    stats: LoopStats
    inputs: InputStats
    health: HealthReporter
    period_s: float


def body(cfg: ServiceConfig, bus: Bus, log: ServiceLog) -> None:
    params = hand_params(cfg)
    scenario = load_scenario(cfg.scenario, cfg.overrides())
    h = cfg.hand_id
    try:
        coordinator = Coordinator(params, scenario.task, scenario.dt_s)
    except ValueError as e:
        raise ConfigError(f"scenario {scenario.name} [task]: {e}") from None
    period = scenario.dt_s * scenario.impedance_every
    stats = LoopStats(deadline_s=period * 1.5 if cfg.clock == "realtime" else None)
    inputs = InputStats()
    io = CoordinatorIo(
        encoders=bus.inbox(keys.encoder_all(h), m.EncoderReading, sources=FOCS, capacity=4096),
        control=bus.queryable(keys.control(h)),
        commands=[bus.publisher(keys.command(h, f)) for f in range(N_FINGERS)],
        state=bus.publisher(keys.state(h)),
        events=bus.publisher(keys.event(h, "coordinator")),
        stats=stats,
        inputs=inputs,
        health=HealthReporter(bus, stats, inputs=inputs),
        period_s=period,
    )
    bus.declare_token()
    log.info("running", task=coordinator.task.name, clock=cfg.clock, period_s=period)
    if cfg.clock == "realtime":
        realtime(cfg, bus, log, coordinator, io)
    else:
        lockstep(bus, log, coordinator, io, scenario)
    n = scenario.n_ticks
    io.health.poll(n, n * scenario.dt_ns, state="done", force=True)


def answer_queries(
    bus: Bus, coordinator: Coordinator, io: CoordinatorIo, tick: int, t_ns: int
) -> None:
    """Reply to pending control queries (applied at this step)."""
    key = io.control.key
    for query in io.control.drain():
        try:
            req = m.ControlRequest.decode(query.payload.to_bytes() if query.payload else b"")
            reply = coordinator.request(tick, req, t_ns)
        except ProtoError as e:
            bus.reject(key, e)
            reply = m.ControlReply(tick=tick, t_ns=t_ns, accepted=False, reason=str(e))
        query.reply(key, reply.encode())
        query.drop()


def publish(log: ServiceLog, io: CoordinatorIo, out) -> None:
    for f, c in enumerate(out.commands):
        io.commands[f].put(c)
    io.state.put(out.state)
    for e in out.events:
        io.events.put(e)
        log.info("event", kind=e.kind, detail=f'"{e.detail}"', tick=e.tick)


def lockstep(
    bus: Bus, log: ServiceLog, coordinator: Coordinator, io: CoordinatorIo, scenario
) -> None:
    """At every impedance tick k wait encoder(k) of every finger; command(k) acts from k+1."""
    every = scenario.impedance_every
    encoders = TickCollector(
        io.encoders,
        range(N_FINGERS),
        horizon=4 * every,
        count_stale=False,
        source_of=dict(enumerate(FOCS)),
        first_timeout_s=bus.cfg.startup_timeout_s + bus.cfg.timeout_s,  # after the barrier
    )
    for k in range(0, scenario.n_ticks, every):
        encs = encoders.collect(k)
        answer_queries(bus, coordinator, io, k, encs[0].t_ns)
        publish(log, io, coordinator.step(k, encs))
        io.stats.mark(time.monotonic())
        io.health.poll(k, encs[0].t_ns)


def realtime(
    cfg: ServiceConfig, bus: Bus, log: ServiceLog, coordinator: Coordinator, io: CoordinatorIo
) -> None:
    """Paced at the impedance period with the newest encoder reading of every finger (stale
    or future t_ns refused: :class:`InputStats`). A finger whose readings are older than
    ``stale_s`` or whose foc vanished stops the task: zero torque on every finger and an
    event saying why; ``set_task`` restarts it. When the session is over (physics ended or
    vanished, or a stop signal) a last step commands zero torque with a ``stop`` event, so
    the boards are left at rest rather than to their watchdogs."""
    pacer = Pacer(io.period_s, io.stats)
    apply_realtime_policy(log, cfg.rt_priority, cfg.cpus)
    latest: list = [None] * N_FINGERS
    t0 = time.monotonic()
    while True:
        now = pacer.wait()
        tick = round((now - t0) / coordinator.dt_s)
        readings = io.encoders.drain()
        t_ns = time.monotonic_ns()  # after the drain: nothing drained is newer than it
        for e in readings:
            if e.finger < N_FINGERS and admit_input(bus, io.inputs, io.encoders.key, e, t_ns):
                latest[e.finger] = e
        answer_queries(bus, coordinator, io, tick, t_ns)
        if bus.stop.is_set():
            ended = bus.stop_reason or "stop requested"
        else:
            ended = "physics ended the session" if bus.ended_by("physics") else ""
        if ended:
            log.info("session over: zero torque", reason=ended)
            coordinator.halt(tick, ended, t_ns, kind="stop")
        if None in latest:
            if ended:
                return
            continue
        for e in latest:
            io.inputs.used(e.t_ns, t_ns)
        why = [
            f"foc{f} vanished"
            if f"foc{f}" in bus.lost
            else f"foc{f} readings {age * 1e3:.0f} ms old"
            for f, age in enumerate((t_ns - e.t_ns) * 1e-9 for e in latest)
            if f"foc{f}" in bus.lost or age > cfg.stale_s
        ]
        if why and not coordinator.stopped:
            coordinator.halt(tick, "; ".join(why), t_ns)
        publish(log, io, coordinator.step(tick, latest, t_ns))
        io.health.poll(tick, t_ns, state="fault" if why else "running")
        if ended:
            return
