"""foc service (``--finger N``): the stand-in for one finger's motor board.

Lockstep at tick k: wait rotor(k); sample encoder(k); if k-1 was an impedance tick, wait
torque command(k-1); run the electrical sub-steps over [k, k+1); publish applied(k), then
encoder(k) (DESIGN.md section 3; the order only shortens physics' critical path).
"""

from __future__ import annotations

import dataclasses
import time

from proto import keys
from proto import messages as m
from scenarios.loader import Scenario, load_scenario
from services.foc.board import FocBoard
from services.shell.bus import Bus, Inbox, Publisher
from services.shell.config import ServiceConfig
from services.shell.health import HealthReporter, InputStats, LoopStats, admit_input
from services.shell.lockstep import TickCollector
from services.shell.log import ServiceLog
from services.shell.pacer import Pacer, apply_realtime_policy
from services.shell.params import hand_params


@dataclasses.dataclass
class BoardIo:
    """The board's streams: what it reads and what it publishes."""

    rotors: Inbox
    commands: Inbox
    encoder: Publisher
    applied: Publisher
    events: Publisher
    stats: LoopStats
    inputs: InputStats
    health: HealthReporter
    dt_s: float


def body(cfg: ServiceConfig, bus: Bus, log: ServiceLog) -> None:
    params = hand_params(cfg)
    scenario = load_scenario(cfg.scenario, cfg.overrides())
    f, h = cfg.finger, cfg.hand_id
    board = FocBoard(params, f)
    stats = LoopStats(deadline_s=scenario.dt_s * 1.5 if cfg.clock == "realtime" else None)
    inputs = InputStats()
    io = BoardIo(
        rotors=bus.inbox(keys.rotor(h, f), m.RotorState, sources=["physics"]),
        commands=bus.inbox(keys.command(h, f), m.TorqueCommand, sources=["coordinator"]),
        encoder=bus.publisher(keys.encoder(h, f)),
        applied=bus.publisher(keys.applied(h, f)),
        events=bus.publisher(keys.event(h, bus.name)),
        stats=stats,
        inputs=inputs,
        health=HealthReporter(bus, stats, inputs=inputs),
        dt_s=scenario.dt_s,
    )
    bus.declare_token()
    log.info("running", finger=f, ticks=scenario.n_ticks, clock=cfg.clock)
    if cfg.clock == "realtime":
        realtime(cfg, bus, log, board, io)
    else:
        # physics sends tick 0 after its start barrier: wait for that as long as it may take
        lockstep(board, io, scenario, cfg.startup_timeout_s + cfg.timeout_s)
    io.health.poll(scenario.n_ticks, scenario.n_ticks * scenario.dt_ns, state="done", force=True)


def lockstep(board: FocBoard, io: BoardIo, scenario: Scenario, first_timeout_s: float) -> None:
    f = board.finger
    rotor = TickCollector(io.rotors, (f,), first_timeout_s=first_timeout_s)
    command = TickCollector(io.commands, (f,))
    dt, every = scenario.dt_s, scenario.impedance_every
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
        io.applied.put(m.AppliedTorque(tick=k, t_ns=r.t_ns, finger=f, torque_nm=torques))
        io.encoder.put(reading)
        io.stats.mark(time.monotonic())
        io.health.poll(k, r.t_ns)


def realtime(cfg: ServiceConfig, bus: Bus, log: ServiceLog, board: FocBoard, io: BoardIo) -> None:
    """Paced at dt on the wall clock with the newest rotor state and command (stale or
    future t_ns refused: :class:`InputStats`). The command watchdog (``watchdog_s``) drops
    both motors to zero torque and latches a fault until a command with ``arm`` set; a trip
    and a re-arm are events. Ends when physics does."""
    f = board.finger
    dt = io.dt_s
    pacer = Pacer(dt, io.stats)
    apply_realtime_policy(log, cfg.rt_priority, cfg.cpus)
    rotor = None
    last_cmd: float | None = None
    cmd_t_ns = 0
    tripped = False
    k = 0

    def event(kind: str, detail: str) -> None:
        t_ns = time.monotonic_ns()
        io.events.put(
            m.Event(tick=k, t_ns=t_ns, source=bus.name, kind=kind, finger=f, detail=detail)
        )
        log.warning(detail, kind=kind)

    while True:
        now = pacer.wait()
        bus.check_stop([])
        if bus.ended_by("physics"):
            log.info("physics ended the session")
            return
        rotors, commands = io.rotors.drain(), io.commands.drain()
        now_ns = time.monotonic_ns()  # after the drains: nothing drained is newer than it
        for r in rotors:
            if admit_input(bus, io.inputs, io.rotors.key, r, now_ns):
                rotor = r
        for c in commands:
            if c.finger != f:
                board.refuse()
                bus.reject(io.commands.key, ValueError(f"command for finger {c.finger}"))
            elif not admit_input(bus, io.inputs, io.commands.key, c, now_ns):
                board.refuse()
            elif tripped and not c.arm:
                continue  # latched: only an explicit re-arm clears the fault
            else:
                if tripped:
                    tripped = False
                    event("rearmed", f"foc{f}: watchdog re-armed by the coordinator")
                board.command(c.torque_nm)
                last_cmd, cmd_t_ns = now, c.t_ns
        if not tripped and last_cmd is not None and now - last_cmd > cfg.watchdog_s:
            tripped = True
            board.command((0.0, 0.0))
            event("watchdog", f"foc{f}: no command for {cfg.watchdog_s * 1e3:.0f} ms, zero torque")
        if rotor is None:
            continue
        if tripped:
            board.status |= m.STATUS_WATCHDOG
        elif last_cmd is not None:
            io.inputs.used(cmd_t_ns, now_ns)
        board.read_encoders(rotor.angle_rad, dt)
        t_ns = time.monotonic_ns()
        reading = board.reading(k, t_ns)
        torques = board.run_tick(rotor.angle_rad, rotor.velocity_rad_s, dt)
        io.applied.put(m.AppliedTorque(tick=k, t_ns=t_ns, finger=f, torque_nm=torques))
        io.encoder.put(reading)
        io.health.poll(k, t_ns, state="fault" if tripped else "running")
        k += 1
