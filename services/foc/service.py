"""foc service (``--finger N``): the stand-in for one finger's motor board, as a node.

Each step (every tick): take the torque commands received (lockstep: command(k-1) after an
impedance tick), sample the encoders at k from rotor(k), run the electrical sub-steps over
[k, k+1), publish encoder(k): the reading and the torque applied over the tick, one
message for physics and (lockstep: at impedance ticks; the others on ``encoder/between``)
the coordinator (docs/design.md §2, §3). Realtime adds the command watchdog (§8).
"""

from __future__ import annotations

import math

from proto import keys
from proto import messages as m
from scenarios.loader import Scenario, load_scenario
from services.foc.board import FocBoard
from services.shell.bus import Bus, Publisher
from services.shell.config import ServiceConfig
from services.shell.drivers import Driver
from services.shell.log import ServiceLog
from services.shell.node import EventPort, Input, Node, Tick
from services.shell.params import hand_params


class BoardNode(Node):
    """One board under either clock. ``watchdog_s`` (realtime): no accepted command for
    that long drops both motors to zero torque and latches a fault until a command with
    ``arm`` set; a trip and a re-arm are events. None (lockstep) disables it."""

    period_ticks = 1
    steps = None
    ends_with = "physics"
    linger_for = "coordinator"  # its last step commands zero torque; then the board goes
    stop_ends_session = False

    def __init__(
        self,
        bus: Bus,
        log: ServiceLog,
        board: FocBoard,
        scenario: Scenario,
        watchdog_s: float | None,
    ) -> None:
        f, h = board.finger, bus.cfg.hand_id
        self.name, self.board, self.dt_s = bus.name, board, scenario.dt_s
        self.watchdog_s = watchdog_s
        self.inputs = (
            Input(
                "rotor",
                keys.rotor(h),
                m.RotorState,
                (f,),
                {f: "physics"},
                after_barrier=True,
                hand_level=True,
            ),
            Input(
                "command",
                keys.command(h, f),
                m.TorqueCommand,
                (f,),
                {f: "coordinator"},
                lag=1,
                every=scenario.impedance_every,
                on_refuse=board.refuse,
            ),
        )
        self.encoder: Publisher = bus.publisher(keys.encoder(h, f))
        # lockstep: the coordinator reads impedance ticks only; the others go on their own
        # key, which it does not subscribe (docs/design.md §2)
        lockstep = bus.cfg.clock == "lockstep"
        self.between = bus.publisher(keys.encoder_between(h, f)) if lockstep else self.encoder
        self.every = scenario.impedance_every
        self.events = EventPort(bus, log, bus.name)
        self.last_cmd_s: float | None = None
        self.cmd_t_ns = 0
        self.tripped = False
        self.published = 0

    def _take_commands(self, tick: Tick) -> None:
        """Apply the commands received, then the watchdog."""
        foc, f = self.name, self.board.finger
        for c in tick.fresh.get("command", ()):
            if self.tripped and not c.arm:
                continue  # latched: only an explicit re-arm clears the fault
            if self.tripped:
                self.tripped = False
                why = f"{foc}: watchdog re-armed by the coordinator"
                self.events.warn(tick, m.EventKind.REARMED, f, why)
            self.board.command(c.torque_nm)
            self.last_cmd_s, self.cmd_t_ns = tick.now_s, c.t_ns
        w = self.watchdog_s
        late = self.last_cmd_s is not None and tick.now_s - self.last_cmd_s > (w or math.inf)
        if late and not self.tripped:
            self.tripped = True
            self.board.command((0.0, 0.0))
            why = f"{foc}: no command for {w * 1e3:.0f} ms, zero torque"
            self.events.warn(tick, m.EventKind.WATCHDOG, f, why)
        if self.tripped:
            self.board.status |= m.Status.WATCHDOG
        elif self.last_cmd_s is not None:
            tick.used(self.cmd_t_ns)

    def step(self, tick: Tick) -> str:
        if tick.ending:
            return "done"
        self._take_commands(tick)  # their clamp and the watchdog show in this reading
        rotor = tick.one("rotor")
        if rotor is None:  # realtime: none before physics' first state
            return "fault" if self.tripped else "running"
        k = self.published
        f = self.board.finger
        angle, velocity = rotor.angle_rad[f], rotor.velocity_rad_s[f]
        self.board.read_encoders(angle, self.dt_s)
        measured = self.board.measurement()  # what the board measured at k
        torques = self.board.run_tick(angle, velocity, self.dt_s)
        pub = self.encoder if k % self.every == 0 else self.between
        pub.put(self.board.reading(k, tick.t_ns, torques, measured))
        self.published += 1  # lockstep: the tick; realtime: ticks since physics' first state
        return "fault" if self.tripped else "running"


def body(cfg: ServiceConfig, bus: Bus, log: ServiceLog) -> None:
    scenario = load_scenario(cfg.scenario, cfg.overrides())
    board = FocBoard(hand_params(cfg), cfg.finger)
    realtime = cfg.clock == "realtime"
    node = BoardNode(bus, log, board, scenario, cfg.watchdog_s if realtime else None)
    driver = Driver(bus, log, node, scenario.dt_s, scenario.n_ticks)
    bus.declare_token()
    log.info("running", finger=cfg.finger, ticks=scenario.n_ticks, clock=cfg.clock)
    driver.run()
