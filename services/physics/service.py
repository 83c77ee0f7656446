"""physics service: the PyBullet stand-in for the hand; owns the clock in lockstep mode.

Lockstep (DESIGN.md section 3): publish rotor(0); for each tick k wait applied torque(k) of
every finger, step the world, publish rotor(k+1) and truth(k+1). At the end the scenario's
success criterion is judged on the ground truth and published as a Verdict.
"""

from __future__ import annotations

import time

from proto import keys
from proto import messages as m
from services.errors import ConfigError
from services.physics.judge import make_judge
from services.physics.world import HandWorld, WorldTruth
from services.physics.world_spec import WorldSpec, WorldSpecError
from services.scenario import load_scenario
from services.shell.bus import Bus
from services.shell.config import ServiceConfig
from services.shell.health import HealthReporter, LoopStats
from services.shell.lockstep import TickCollector
from services.shell.log import ServiceLog
from services.shell.params import hand_params

N_FINGERS = 2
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
    applied = TickCollector(
        bus.inbox(keys.applied_all(h), m.AppliedTorque, sources=FOCS), range(N_FINGERS)
    )
    stats = LoopStats()
    health = HealthReporter(bus, stats)
    bus.declare_token()
    dt_ns = scenario.dt_ns
    with HandWorld(params, spec, scenario.dt_s) as world:
        log.info("waiting for participants", participants=",".join(participants(cfg)))
        bus.wait_alive(participants(cfg), cfg.startup_timeout_s, publishers=rotor_pubs)
        n = scenario.n_ticks
        log.info("running", scenario=scenario.name, ticks=n, dt_s=scenario.dt_s)

        def publish(k: int) -> None:
            t_ns = k * dt_ns
            for f, (angle, vel) in enumerate(world.rotor_state()):
                rotor_pubs[f].put(
                    m.RotorState(tick=k, t_ns=t_ns, finger=f, angle_rad=angle, velocity_rad_s=vel)
                )
            truth = truth_message(k, t_ns, world.truth())
            truth_pub.put(truth)
            judge.observe(truth)

        publish(0)
        t_start = time.monotonic()
        phase = PhaseTimes()
        torques: list = [None] * N_FINGERS
        for k in range(n):
            t0 = time.perf_counter()
            torques[:] = [a.torque_nm for a in applied.collect(k)]
            t1 = time.perf_counter()
            if enc_box is not None:
                for enc in enc_box.drain():
                    judge.observe_encoder(enc)
            world.step(torques, k * scenario.dt_s)
            t2 = time.perf_counter()
            publish(k + 1)
            stats.mark(time.monotonic())
            health.poll(k + 1, (k + 1) * dt_ns)
            phase.add(t1 - t0, t2 - t1, time.perf_counter() - t2)
        wall = time.monotonic() - t_start
        if enc_box is not None:
            for enc in enc_box.drain():
                judge.observe_encoder(enc)
        verdict = judge.verdict(scenario.name, n, n * dt_ns)
        verdict_pub.put(verdict)
        health.poll(n, n * dt_ns, state="done", force=True)
        log.info(
            "done",
            passed=verdict.passed,
            reason=f'"{verdict.reason}"',
            real_time_factor=f"{scenario.duration_s / wall:.2f}",
            **phase.summary(n),
        )
