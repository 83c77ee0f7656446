"""physics service: the PyBullet stand-in for the hand, as a node; the clock in lockstep.

Start: after the start barrier publish rotor(0). Each step k, from every finger's
encoder(k) (the board's report, with the torque it applies over the tick): step the world,
publish rotor(k+1) and truth(k+1) (docs/design.md §3).
With ``serial_boards`` the reports are the emulated boards' (``finger/N/board``: their
bridges serve ``encoder`` from the serial line).
Realtime: the newest torque per finger, held for at most ``watchdog_s`` (not at all once
its foc has vanished) and then zero, with an event (docs/design.md §8). At the end the
scenario's success criterion is judged on the ground truth and published as a Verdict.
"""

from __future__ import annotations

import math
import time

from qddhand.proto import messages as m
from qddhand.scenarios.loader import load_scenario
from qddhand.scenarios.world_spec import WorldSpec, WorldSpecError
from qddhand.services.errors import ConfigError
from qddhand.services.physics.judges import Judge, make_judge
from qddhand.services.physics.world import HandWorld, WorldTruth
from qddhand.services.shell.bus import Bus
from qddhand.services.shell.config import ServiceConfig
from qddhand.services.shell.context import NodeContext
from qddhand.services.shell.drivers import Driver
from qddhand.services.shell.log import ServiceLog
from qddhand.services.shell.node import Node, Tick
from qddhand.services.shell.params import hand_params, node_graph


def truth_message(tick: int, t_ns: int, w: WorldTruth) -> m.GroundTruth:
    return m.GroundTruth(
        tick=tick,
        t_ns=t_ns,
        wrist_position_m=w.wrist_position_m,
        fingertip_m=w.fingertip_m,
        joint_angle_rad=w.joint_angle_rad,
        scale_force_n=w.scale_force_n,
        finger_contact_force_n=w.finger_contact_force_n,
        objects=tuple(
            m.ObjectState(
                name=o.name,
                position_m=o.position_m,
                orientation_xyzw=o.orientation_xyzw,
                contact_force_n=o.contact_force_n,
            )
            for o in w.objects
        ),
    )


def report_key(cfg: ServiceConfig) -> str:
    """The key (under hand/{id}/) of the boards' reports, which carry the applied torques:
    the foc services' (every tick's, either key), or (``serial_boards``) the emulated
    boards' behind their bridges' serial lines."""
    return "finger/*/board" if cfg.serial_boards else "finger/*/encoder/**"


def participants(cfg: ServiceConfig, n_fingers: int) -> list[str]:
    """Who physics waits for before tick 0 (a hand of ``n_fingers``): the graph's lockstep
    participants and, when recording, its recorders."""
    g = node_graph(cfg, n_fingers)
    who = [n for n in g.barrier if n != cfg.name]
    return who + (g.recorders if cfg.record else [])


class PhysicsNode(Node):
    """The world under either clock; ``hold_s``: how long a finger's newest torque stays
    in force (realtime; lockstep gets a fresh one every tick)."""

    period_ticks = 1
    ends_with = ""
    stop_ends_session = False

    def __init__(self, ctx: NodeContext, world: HandWorld, judge: Judge, hold_s: float) -> None:
        cfg, scenario = ctx.bus.cfg, ctx.scenario
        self.truth_every = cfg.truth_every
        self.world, self.judge, self.scenario = world, judge, scenario
        self.steps = scenario.n_ticks
        self.hold_s = hold_s
        n = world.n_fingers
        reports = ctx.input(
            "encoder",
            report_key(cfg),
            m.EncoderReading,
            sampled=False,
            after_barrier=False,
            capacity=1024,
        )
        self.inputs = (reports,)
        self.focs = tuple(reports.sources.values())
        self.rotor = ctx.publisher("rotor", m.RotorState)
        self.truth = ctx.publisher("truth", m.GroundTruth)
        self.verdict_pub = ctx.publisher("verdict", m.Verdict)
        self.events = ctx.events
        self.expired = [True] * n
        self.zeroed = 0  # finger-ticks at zero torque for lack of a fresh one
        self.verdict: m.Verdict | None = None

    def _publish(self, k: int, t_ns: int) -> None:
        """rotor(k) of every finger (first: every foc waits for it), then truth(k) every
        ``truth_every`` ticks (the judge observes every tick's)."""
        angles, velocities = zip(*self.world.rotor_state(), strict=True)
        self.rotor.put(m.RotorState(tick=k, t_ns=t_ns, angle_rad=angles, velocity_rad_s=velocities))
        truth = truth_message(k, t_ns, self.world.truth())
        if k % self.truth_every == 0:
            self.truth.put(truth)
        self.judge.observe(truth)

    def _observe(self, tick: Tick) -> None:
        if self.judge.needs_encoders:  # motor currents (efficiency)
            for enc in tick.fresh.get("encoder", ()):
                self.judge.observe_encoder(enc)

    def _torques(self, tick: Tick) -> list[tuple[float, float]]:
        """Each finger's newest torque while it is fresh, else zero (an event when it lapses)."""
        out = []
        held, since = tick.latest["encoder"], tick.received_s["encoder"]
        for f, (a, received_s) in enumerate(zip(held, since, strict=True)):
            # a vanished board drives nothing (its driver is off): no hold for it
            gone = self.focs[f] in tick.lost
            fresh = a is not None and tick.now_s - received_s <= self.hold_s and not gone
            if fresh:
                tick.used(a.t_ns)
            elif not self.expired[f]:
                why = "vanished" if gone else f"older than {self.hold_s * 1e3:.0f} ms"
                detail = f"physics: finger {f} torque {why}, zero"
                self.events.warn(tick, m.EventKind.WATCHDOG, f, detail)
            self.expired[f] = not fresh
            self.zeroed += not fresh
            out.append(a.applied_torque_nm if fresh else (0.0, 0.0))
        return out

    def start(self, tick: Tick) -> None:
        self._publish(0, tick.t_ns)

    def step(self, tick: Tick) -> str:
        torques = self._torques(tick)
        self._observe(tick)
        self.world.step(torques, tick.k * self.scenario.dt_s)
        self._publish(tick.k + 1, tick.t_next_ns)
        return "running"

    def finish(self, tick: Tick) -> None:
        n = self.scenario.n_ticks  # t_ns: the session's end on its clock (lockstep: n * dt)
        self.verdict = self.judge.verdict(self.scenario.name, n, tick.t_ns)
        self.verdict_pub.put(self.verdict)


def body(cfg: ServiceConfig, bus: Bus, log: ServiceLog) -> None:
    scenario = load_scenario(cfg.scenario, cfg.overrides())
    params = hand_params(cfg, scenario)
    try:
        spec = WorldSpec.from_dict(scenario.world, n_fingers=params.n_fingers)
        spec.check_joint_limits(params)
    except WorldSpecError as e:
        raise ConfigError(f"scenario {scenario.name}: {e}") from None
    judge = make_judge(scenario.success, scenario.dt_s, task=scenario.task, params=params)
    # lockstep: a fresh torque every tick, nothing to hold
    hold_s = cfg.watchdog_s if cfg.clock == "realtime" else math.inf
    with HandWorld(params, spec, scenario.dt_s) as world:
        node = PhysicsNode(NodeContext.of(bus, log, scenario, params), world, judge, hold_s)
        driver = Driver(bus, log, node, scenario.dt_s, scenario.n_ticks)
        bus.declare_token()
        who = participants(cfg, params.n_fingers)
        log.info("waiting for participants", participants=",".join(who))
        bus.wait_alive(who, cfg.startup_timeout_s, publishers=[node.rotor])
        log.info("running", scenario=scenario.name, ticks=scenario.n_ticks, clock=cfg.clock)
        t_start = time.monotonic()
        timing = driver.run()
        wall = time.monotonic() - t_start
        v = node.verdict
        log.info(
            "done",
            passed=v.passed,
            reason=f'"{v.reason}"',
            real_time_factor=f"{scenario.duration_s / wall:.2f}",
            zero_torque_finger_ticks=str(node.zeroed),
            **timing,
        )
