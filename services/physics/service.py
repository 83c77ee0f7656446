"""physics service: the PyBullet stand-in for the hand; owns the clock in lockstep mode.

Lockstep (DESIGN.md section 3): publish rotor(0); for each tick k wait applied torque(k) of
every finger, step the world, publish rotor(k+1) and truth(k+1). Realtime: paced by the
wall clock, newest torques (held for at most ``watchdog_s``, then zero, with an event). At
the end the scenario's success criterion is judged on the ground truth and published as a
Verdict.
"""

from __future__ import annotations

import dataclasses
import time

from hand_model.params import N_FINGERS
from proto import keys
from proto import messages as m
from scenarios.loader import Scenario, load_scenario
from services.errors import ConfigError
from services.physics.judge import Judge, make_judge
from services.physics.world import HandWorld, WorldTruth
from services.physics.world_spec import WorldSpec, WorldSpecError
from services.shell.bus import Bus, Inbox
from services.shell.config import ServiceConfig
from services.shell.health import HealthReporter, InputStats, LoopStats, admit_input
from services.shell.lockstep import TickCollector
from services.shell.log import ServiceLog
from services.shell.pacer import Pacer, apply_realtime_policy
from services.shell.params import hand_params

FOCS = [f"foc{f}" for f in range(N_FINGERS)]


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


class PhaseTimes:
    """Where a lockstep tick's wall time goes in physics (waiting for foc, stepping, publishing)."""

    def __init__(self) -> None:
        self.wait_s = self.step_s = self.publish_s = 0.0

    def add(self, wait_s: float, step_s: float, publish_s: float) -> None:
        self.wait_s += wait_s
        self.step_s += step_s
        self.publish_s += publish_s

    def summary(self, n: int) -> dict[str, str]:
        n = max(n, 1)
        return {
            "wait_us_per_tick": f"{self.wait_s / n * 1e6:.0f}",
            "step_us_per_tick": f"{self.step_s / n * 1e6:.0f}",
            "publish_us_per_tick": f"{self.publish_s / n * 1e6:.0f}",
        }


def participants(cfg: ServiceConfig) -> list[str]:
    """Who physics waits for before tick 0."""
    return (
        [f"foc{f}" for f in range(N_FINGERS)]
        + ["coordinator"]
        + (["recorder"] if cfg.record else [])
    )


@dataclasses.dataclass
class Run:
    """Everything one physics run holds; the clock loops below drive it."""

    cfg: ServiceConfig
    bus: Bus
    log: ServiceLog
    scenario: Scenario
    world: HandWorld
    judge: Judge
    rotor_pubs: list
    truth_pub: object
    applied: Inbox
    encoders: Inbox | None
    events: object
    stats: LoopStats
    inputs: InputStats
    health: HealthReporter

    def publish(self, k: int, t_ns: int) -> None:
        """rotor(k) of every finger (first: foc waits for it), then truth(k)."""
        for f, (angle, vel) in enumerate(self.world.rotor_state()):
            self.rotor_pubs[f].put(
                m.RotorState(tick=k, t_ns=t_ns, finger=f, angle_rad=angle, velocity_rad_s=vel)
            )
        truth = truth_message(k, t_ns, self.world.truth())
        self.truth_pub.put(truth)
        self.judge.observe(truth)

    def observe_encoders(self) -> None:
        if self.encoders is not None:
            for enc in self.encoders.drain():
                self.judge.observe_encoder(enc)


def body(cfg: ServiceConfig, bus: Bus, log: ServiceLog) -> None:
    params = hand_params(cfg)
    scenario = load_scenario(cfg.scenario, cfg.overrides())
    try:
        spec = WorldSpec.from_dict(scenario.world)
    except WorldSpecError as e:
        raise ConfigError(f"scenario {scenario.name}: {e}") from None
    judge = make_judge(scenario.success, scenario.dt_s, task=scenario.task, params=params)
    h = cfg.hand_id
    # only a judge that needs motor currents (efficiency) listens to the encoders
    enc_box = (
        bus.inbox(keys.encoder_all(h), m.EncoderReading, capacity=8192)
        if judge.needs_encoders
        else None
    )
    rotor_pubs = [bus.publisher(keys.rotor(h, f)) for f in range(N_FINGERS)]
    truth_pub = bus.publisher(keys.truth(h))
    verdict_pub = bus.publisher(keys.verdict(h))
    applied = bus.inbox(keys.applied_all(h), m.AppliedTorque, sources=FOCS)
    events_pub = bus.publisher(keys.event(h, bus.name))
    stats = LoopStats(deadline_s=scenario.dt_s * 1.5 if cfg.clock == "realtime" else None)
    inputs = InputStats()
    health = HealthReporter(bus, stats, inputs=inputs)
    bus.declare_token()
    with HandWorld(params, spec, scenario.dt_s) as world:
        log.info("waiting for participants", participants=",".join(participants(cfg)))
        bus.wait_alive(participants(cfg), cfg.startup_timeout_s, publishers=rotor_pubs)
        run = Run(
            cfg,
            bus,
            log,
            scenario,
            world,
            judge,
            rotor_pubs,
            truth_pub,
            applied,
            enc_box,
            events_pub,
            stats,
            inputs,
            health,
        )
        log.info("running", scenario=scenario.name, ticks=scenario.n_ticks, clock=cfg.clock)
        t_start = time.monotonic()
        extra = run_realtime(run) if cfg.clock == "realtime" else run_lockstep(run)
        wall = time.monotonic() - t_start
        n = scenario.n_ticks
        run.observe_encoders()
        verdict = judge.verdict(scenario.name, n, n * scenario.dt_ns)
        verdict_pub.put(verdict)
        health.poll(n, n * scenario.dt_ns, state="done", force=True)
        log.info(
            "done",
            passed=verdict.passed,
            reason=f'"{verdict.reason}"',
            real_time_factor=f"{scenario.duration_s / wall:.2f}",
            **extra,
        )


def run_lockstep(r: Run) -> dict[str, str]:
    """Physics is the clock: wait applied(k) of every finger, step, publish k+1."""
    dt_ns, n = r.scenario.dt_ns, r.scenario.n_ticks
    applied = TickCollector(r.applied, range(N_FINGERS), source_of=dict(enumerate(FOCS)))
    r.publish(0, 0)
    phase = PhaseTimes()
    for k in range(n):
        t0 = time.perf_counter()
        torques = [a.torque_nm for a in applied.collect(k)]
        t1 = time.perf_counter()
        r.observe_encoders()
        r.world.step(torques, k * r.scenario.dt_s)
        t2 = time.perf_counter()
        r.publish(k + 1, (k + 1) * dt_ns)
        r.stats.mark(time.monotonic())
        r.health.poll(k + 1, (k + 1) * dt_ns)
        phase.add(t1 - t0, t2 - t1, time.perf_counter() - t2)
    return phase.summary(n)


def run_realtime(r: Run) -> dict[str, str]:
    """Paced by the wall clock at dt: newest applied torque per finger (zero-order hold; stale
    or future t_ns refused), held for at most ``watchdog_s`` (not at all once its foc has
    vanished) and then zero, with a ``watchdog`` event when a finger's torque expires; t_ns
    is this host's monotonic clock."""
    dt, n = r.scenario.dt_s, r.scenario.n_ticks
    hold_s = r.cfg.watchdog_s
    held: list = [((0.0, 0.0), -1e9, 0)] * N_FINGERS  # (torque, received at, its t_ns)
    expired = [True] * N_FINGERS
    pacer = Pacer(dt, r.stats)
    apply_realtime_policy(r.log, r.cfg.rt_priority, r.cfg.cpus)
    r.publish(0, time.monotonic_ns())
    zeroed = 0
    for k in range(n):
        now = pacer.wait()
        r.bus.check_stop([])
        applied = r.applied.drain()
        now_ns = time.monotonic_ns()  # after the drain: nothing drained is newer than it
        for a in applied:
            if a.finger < N_FINGERS and admit_input(r.bus, r.inputs, r.applied.key, a, now_ns):
                held[a.finger] = (a.torque_nm, now, a.t_ns)
        torques = []
        for f, (torque, since, t_ns) in enumerate(held):
            # a vanished board drives nothing (its driver is off): no hold for it
            fresh = now - since <= hold_s and FOCS[f] not in r.bus.lost
            if fresh:
                r.inputs.used(t_ns, now_ns)
            elif not expired[f]:
                why = "vanished" if FOCS[f] in r.bus.lost else f"older than {hold_s * 1e3:.0f} ms"
                detail = f"physics: finger {f} torque {why}, zero"
                r.events.put(
                    m.Event(
                        tick=k,
                        t_ns=now_ns,
                        source="physics",
                        kind="watchdog",
                        finger=f,
                        detail=detail,
                    )
                )
                r.log.warning(detail, kind="watchdog")
            expired[f] = not fresh
            zeroed += not fresh
            torques.append(torque if fresh else (0.0, 0.0))
        r.observe_encoders()
        r.world.step(torques, k * dt)
        r.publish(k + 1, time.monotonic_ns())
        r.health.poll(k + 1, time.monotonic_ns())
    p50, p99, pmax = r.stats.percentiles_us()
    return {
        "period_p50_us": f"{p50:.0f}",
        "period_p99_us": f"{p99:.0f}",
        "period_max_us": f"{pmax:.0f}",
        "deadline_misses": str(r.stats.misses),
        "zero_torque_finger_ticks": str(zeroed),
    }
