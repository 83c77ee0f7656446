"""coordinator service: impedance control and task state machines at the impedance rate.

Lockstep: at every impedance tick k (k % impedance_every == 0) wait encoder(k) of every
finger, answer pending control queries, publish torque command(k) per finger (acting from
k+1), the coordinator state and any events. Subscribes to encoder readings only.
"""

from __future__ import annotations

import time

from proto import keys
from proto import messages as m
from proto.errors import ProtoError
from services.coordinator.controller import Coordinator
from services.errors import ConfigError
from services.scenario import load_scenario
from services.shell.bus import Bus
from services.shell.config import ServiceConfig
from services.shell.health import HealthReporter, LoopStats
from services.shell.lockstep import TickCollector
from services.shell.log import ServiceLog
from services.shell.params import hand_params

N_FINGERS = 2
FOCS = [f"foc{f}" for f in range(N_FINGERS)]


def body(cfg: ServiceConfig, bus: Bus, log: ServiceLog) -> None:
    params = hand_params(cfg)
    scenario = load_scenario(cfg.scenario, cfg.overrides())
    h = cfg.hand_id
    try:
        coordinator = Coordinator(params, scenario.task, scenario.dt_s)
    except ValueError as e:
        raise ConfigError(f"scenario {scenario.name} [task]: {e}") from None
    every = scenario.impedance_every
    encoders = TickCollector(
        bus.inbox(keys.encoder_all(h), m.EncoderReading, sources=FOCS, capacity=4096),
        range(N_FINGERS),
        horizon=4 * every,
        count_stale=False,
    )
    cmd_pubs = [bus.publisher(keys.command(h, f)) for f in range(N_FINGERS)]
    state_pub = bus.publisher(keys.state(h))
    event_pub = bus.publisher(keys.event(h, "coordinator"))
    control = bus.queryable(keys.control(h))
    stats = LoopStats()
    health = HealthReporter(bus, stats)
    bus.declare_token()
    log.info("running", task=coordinator.task.name, ticks=scenario.n_ticks, every=every)
    for k in range(0, scenario.n_ticks, every):
        encs = encoders.collect(k)
        for query in control.drain():
            try:
                req = m.ControlRequest.decode(query.payload.to_bytes() if query.payload else b"")
                reply = coordinator.request(k, req)
            except ProtoError as e:
                bus.reject(keys.control(h), e)
                reply = m.ControlReply(tick=k, t_ns=encs[0].t_ns, accepted=False, reason=str(e))
            query.reply(keys.control(h), reply.encode())
            query.drop()
        out = coordinator.step(k, encs)
        for f, c in enumerate(out.commands):
            cmd_pubs[f].put(c)
        state_pub.put(out.state)
        for e in out.events:
            event_pub.put(e)
            log.info("event", kind=e.kind, detail=f'"{e.detail}"', tick=e.tick)
        stats.mark(time.monotonic())
        health.poll(k, encs[0].t_ns)
    health.poll(scenario.n_ticks, scenario.n_ticks * scenario.dt_ns, state="done", force=True)
