"""foc service (``--finger N``): the stand-in for one finger's motor board.

Lockstep at tick k: wait rotor(k); sample encoder(k); if k-1 was an impedance tick, wait
torque command(k-1); run the electrical sub-steps over [k, k+1); publish applied(k), then
encoder(k) (DESIGN.md section 3; the order only shortens physics' critical path).
"""

from __future__ import annotations

import time

from proto import keys
from proto import messages as m
from services.foc.board import FocBoard
from services.scenario import load_scenario
from services.shell.bus import Bus
from services.shell.config import ServiceConfig
from services.shell.health import HealthReporter, LoopStats
from services.shell.lockstep import TickCollector
from services.shell.log import ServiceLog
from services.shell.params import hand_params


def body(cfg: ServiceConfig, bus: Bus, log: ServiceLog) -> None:
    params = hand_params(cfg)
    scenario = load_scenario(cfg.scenario, cfg.overrides())
    f, h = cfg.finger, cfg.hand_id
    board = FocBoard(params, f)
    rotor = TickCollector(bus.inbox(keys.rotor(h, f), m.RotorState, sources=["physics"]), (f,))
    command = TickCollector(
        bus.inbox(keys.command(h, f), m.TorqueCommand, sources=["coordinator"]), (f,)
    )
    enc_pub = bus.publisher(keys.encoder(h, f))
    app_pub = bus.publisher(keys.applied(h, f))
    stats = LoopStats()
    health = HealthReporter(bus, stats)
    bus.declare_token()
    dt, every = scenario.dt_s, scenario.impedance_every
    log.info("running", finger=f, ticks=scenario.n_ticks)
    for k in range(scenario.n_ticks):
        (r,) = rotor.collect(k)
        board.read_encoders(r.angle_rad, dt)
        reading = board.reading(k, r.t_ns)  # what the board measured at k
        if k >= 1 and (k - 1) % every == 0:
            (c,) = command.collect(k - 1)
            board.command(c.torque_nm)
        torques = board.run_tick(r.angle_rad, r.velocity_rad_s, dt)
        # physics waits for applied(k) every tick, the coordinator for encoder(k) only every
        # `every` ticks and with a whole physics round trip to answer: applied goes first
        app_pub.put(m.AppliedTorque(tick=k, t_ns=r.t_ns, finger=f, torque_nm=torques))
        enc_pub.put(reading)
        stats.mark(time.monotonic())
        health.poll(k, r.t_ns)
    health.poll(scenario.n_ticks, scenario.n_ticks * scenario.dt_ns, state="done", force=True)
