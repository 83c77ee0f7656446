"""coordinator service: impedance control and task state machines, as a node.

Each step (every ``impedance_every`` ticks, from every finger's encoder reading of that
tick): answer pending control queries, run :meth:`Coordinator.step`, publish one torque
command per finger (acting from k+1), the coordinator state and any events. Realtime adds
the stale-input stop and the zero-torque end of session (docs/design.md §8).
"""

from __future__ import annotations

import math

from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError
from qddhand.scenarios.loader import load_scenario
from qddhand.services.coordinator.controller import Coordinator, StepOutput
from qddhand.services.errors import ConfigError
from qddhand.services.shell.bus import Bus, Queryable
from qddhand.services.shell.config import ServiceConfig
from qddhand.services.shell.context import NodeContext
from qddhand.services.shell.drivers import Driver
from qddhand.services.shell.log import ServiceLog
from qddhand.services.shell.node import Node, Tick
from qddhand.services.shell.params import hand_params, node_graph

#: A reading stamped this many ``stale_s`` ago is stale however recently it arrived.
BACKLOG_STALE = 5


class CoordinatorNode(Node):
    """The control loop under either clock. A finger with no new reading for ``stale_s``
    or whose foc vanished stops the task: zero torque on every finger and an
    event saying why; ``set_task`` restarts it. When the session is over (physics ended or
    vanished, or a stop signal) a last step commands zero torque with a ``stop`` event, so
    the boards are left at rest rather than to their watchdogs."""

    steps = None
    stop_ends_session = True

    def __init__(self, ctx: NodeContext, ctl: Coordinator, stale_s: float) -> None:
        self.log, self.bus, self.ctl, self.stale_s = ctx.log, ctx.bus, ctl, stale_s
        every = self.period_ticks = ctx.scenario.impedance_every
        self.ends_with = ctx.graph.clock
        encoder = ctx.input("encoder", "finger/*/encoder", m.EncoderReading, every=every)
        self.inputs = (encoder,)
        self.focs = tuple(encoder.sources.values())
        self.control: Queryable = ctx.queryable("control")
        self.commands = [ctx.publisher(f"finger/{f}/command", m.TorqueCommand) for f in ctl.fingers]
        self.state = ctx.publisher("coordinator/state", m.CoordinatorState)
        self.events = ctx.publisher(f"event/{ctx.name}", m.Event)

    def _answer_queries(self, tick: Tick) -> None:
        """Reply to pending control queries (applied at this step)."""
        key = self.control.key
        for query in self.control.drain():
            try:
                req = m.ControlRequest.decode(query.payload.to_bytes() if query.payload else b"")
                reply = self.ctl.request(tick.k, req, tick.t_ns)
            except ProtoError as e:
                self.bus.reject(key, e)
                reply = m.ControlReply(tick=tick.k, t_ns=tick.t_ns, accepted=False, reason=str(e))
            query.reply(key, reply.encode())
            query.drop()

    def _publish(self, out: StepOutput) -> None:
        for f, c in enumerate(out.commands):
            self.commands[f].put(c)
        self.state.put(out.state)
        for e in out.events:
            self.events.put(e)
            self.log.info("event", kind=e.kind, detail=f'"{e.detail}"', tick=e.tick)

    def _faults(self, tick: Tick) -> list[str]:
        """Why the task must stop: a finger's foc vanished, no new reading of it came in for
        ``stale_s`` of this loop's own running time (a stall of the machine is not a silent
        board: :class:`~qddhand.services.shell.pacer.ScheduledClock`), its newest reading is
        stamped more than ``BACKLOG_STALE`` x ``stale_s`` ago (a backlogged link), or it
        says its bridge has no board (``LINK_DOWN``: the serial line lost or re-configuring)."""
        why = []
        latest, got = tick.latest["encoder"], tick.received_s["encoder"]
        for foc, e, got_s in zip(self.focs, latest, got, strict=True):
            age_s = (tick.t_ns - e.t_ns) * 1e-9
            if foc in tick.lost:
                why.append(f"{foc} vanished")
            elif tick.now_s - got_s > self.stale_s:
                why.append(f"{foc}: no new reading for {(tick.now_s - got_s) * 1e3:.0f} ms")
            elif age_s > BACKLOG_STALE * self.stale_s:
                why.append(f"{foc} readings {age_s * 1e3:.0f} ms old")
            elif e.status & m.Status.LINK_DOWN:
                why.append(f"{foc}: no board on its serial line")
        return why

    def step(self, tick: Tick) -> str:
        latest = tick.latest["encoder"]
        self._answer_queries(tick)
        if tick.ending:
            self.ctl.halt(tick.k, tick.ending, tick.t_ns, kind=m.EventKind.STOP)
        if None in latest:  # realtime: not every finger has reported yet
            return "running"
        for e in latest:
            tick.used(e.t_ns)
        why = self._faults(tick)
        if why and not self.ctl.stopped:
            self.ctl.halt(tick.k, "; ".join(why), tick.t_ns)
        self._publish(self.ctl.step(tick.k, latest, tick.t_ns))
        return "fault" if why else "running"


def body(cfg: ServiceConfig, bus: Bus, log: ServiceLog) -> None:
    scenario = load_scenario(cfg.scenario, cfg.overrides())
    try:
        ctl = Coordinator(
            hand_params(cfg),
            scenario.task,
            scenario.dt_s,
            source=cfg.name,
            first_step_s=scenario.impedance_period_s,
        )
    except ValueError as e:
        raise ConfigError(f"scenario {scenario.name} [task]: {e}") from None
    # lockstep: every reading is the tick's own, nothing can be stale
    stale_s = cfg.stale_s if cfg.clock == "realtime" else math.inf
    params = hand_params(cfg, scenario)
    ctx = NodeContext(bus, log, node_graph(cfg, params.n_fingers), scenario, params)
    node = CoordinatorNode(ctx, ctl, stale_s)
    ctx.check_outputs()
    driver = Driver(bus, log, node, scenario.dt_s, scenario.n_ticks)
    bus.declare_token()
    log.info("running", task=ctl.task.name, clock=cfg.clock, period_s=driver.period_s)
    driver.run()
