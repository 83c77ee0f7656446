"""foc service (``--finger N``): the stand-in for one finger's motor board, as a node.

Each step (every tick): take the torque commands received (lockstep: command(k-1) after an
impedance tick), sample the encoders at k from rotor(k), run the electrical sub-steps over
[k, k+1), publish encoder(k): the reading and the torque applied over the tick, one
message for physics and (lockstep: at impedance ticks; the others on ``encoder/between``)
the coordinator (docs/design.md §2, §3). Realtime adds the command watchdog (§8).
With ``--serial PORT`` the service is instead the bridge to a board on a serial line
(:mod:`qddhand.services.foc.bridge`); the parts here are shared with it and with the emulated board
(:mod:`qddhand.services.foc.emulator`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

from qddhand.hand_model.params import HandParams
from qddhand.proto import messages as m
from qddhand.scenarios.loader import Scenario, load_scenario
from qddhand.services.errors import ConfigError
from qddhand.services.foc.board import FocBoard
from qddhand.services.shell.bus import Bus, Publisher
from qddhand.services.shell.config import ServiceConfig
from qddhand.services.shell.context import NodeContext
from qddhand.services.shell.drivers import Driver
from qddhand.services.shell.graph import Graph
from qddhand.services.shell.log import ServiceLog
from qddhand.services.shell.node import EventPort, Input, Node, Tick
from qddhand.services.shell.params import hand_params, hand_source


def command_source(graph: Graph, finger: int) -> str:
    """The node the graph declares as the source of finger ``finger``'s torque commands
    (the coordinator, or whatever replaces it)."""
    return graph.publisher(f"finger/{finger}/command")


def command_input(ctx: NodeContext, on_refuse: Callable[[], None], **kw) -> Input:
    """The command source's torque commands to this board's finger, every one of them
    (``kw``: lockstep timing)."""
    return ctx.input(
        "command",
        "finger/{finger}/command",
        m.TorqueCommand,
        sampled=False,
        after_barrier=False,
        capacity=1024,
        on_refuse=on_refuse,
        **kw,
    )


def rotor_input(ctx: NodeContext) -> Input:
    """The rotor state the clock publishes (hand-level: this board reads its finger's row;
    a state of another finger count than its hand's is refused)."""
    return ctx.input("rotor", "rotor", m.RotorState, sampled=False, capacity=1024)


class CommandGate:
    """The command side of a board's safety chain (docs/design.md §8), for a node that
    admitted ``commands`` this step: each goes to ``apply`` unless the gate is latched.
    ``watchdog_s`` (realtime; None: never) without one latches it with zero torque and a
    ``watchdog`` event; only a command with ``arm`` unlatches it (a ``rearmed`` event). A
    bridge latches it itself too (:data:`DISARMED`: its board not armed yet, lost or reset)."""

    WATCHDOG, DISARMED = "watchdog", "disarmed"

    def __init__(
        self, name: str, finger: int, watchdog_s: float | None, events: EventPort, latched=""
    ) -> None:
        self.name, self.finger, self.watchdog_s, self.events = name, finger, watchdog_s, events
        self.latched = latched  # '' (commands apply), WATCHDOG or DISARMED
        self.last_cmd_s: float | None = None
        self.cmd_t_ns = 0

    def take(
        self,
        tick: Tick,
        commands: Iterable[m.TorqueCommand],
        apply: Callable[[tuple[float, float]], None],
    ) -> None:
        """Apply the commands received, then the watchdog."""
        for c in commands:
            if self.latched and not c.arm:
                continue  # latched: only an explicit re-arm clears it
            if self.latched:
                what = "watchdog re-armed" if self.latched == self.WATCHDOG else "motors armed"
                self.latched = ""
                why = f"{self.name}: {what} by the coordinator"
                self.events.warn(tick, m.EventKind.REARMED, self.finger, why)
            apply(c.torque_nm)
            self.last_cmd_s, self.cmd_t_ns = tick.now_s, c.t_ns
        w = self.watchdog_s
        late = self.last_cmd_s is not None and tick.now_s - self.last_cmd_s > (w or math.inf)
        if late and not self.latched:
            self.latched = self.WATCHDOG
            apply((0.0, 0.0))
            why = f"{self.name}: no command for {w * 1e3:.0f} ms, zero torque"
            self.events.warn(tick, m.EventKind.WATCHDOG, self.finger, why)
        if not self.latched and self.last_cmd_s is not None:
            tick.used(self.cmd_t_ns)

    @property
    def status(self) -> int:
        """The reading's status bit of the latch (0 when commands apply)."""
        if not self.latched:
            return 0
        return int(m.Status.WATCHDOG if self.latched == self.WATCHDOG else m.Status.DISARMED)


class RotorSide:
    """A board's physics-facing half: from rotor(k), sample the encoders at k, run the
    electrical sub-steps over [k, k+1) and publish the reading of k with the torque applied
    over the tick on ``report`` (lockstep: the ticks between impedance ticks on
    ``between``)."""

    def __init__(
        self, board: FocBoard, scenario: Scenario, report: Publisher, between: Publisher
    ) -> None:
        self.board, self.dt_s, self.every = board, scenario.dt_s, scenario.impedance_every
        self.report, self.between = report, between
        self.published = 0  # lockstep: the tick; realtime: ticks since physics' first state
        self.sampled: int | None = None  # physics' tick of the last rotor state sampled

    def world_dt_s(self, rotor_tick: int) -> float:
        """World time since the last sampled rotor state, s: one tick in lockstep; in
        realtime 0 when physics has not stepped since (the same state again) and several
        ticks when this board missed states between, so the velocity estimate is in the
        world's time whether or not physics keeps up with the wall clock (docs/design.md
        §4, Encoder)."""
        last, self.sampled = self.sampled, rotor_tick
        return self.dt_s * max(rotor_tick - last, 0) if last is not None else self.dt_s

    def step(self, tick: Tick) -> m.EncoderReading | None:
        """The reading published this step (None before physics' first rotor state)."""
        rotor = tick.one("rotor")
        if rotor is None:  # realtime: none before physics' first state
            return None
        k, f = self.published, self.board.finger
        angle, velocity = rotor.angle_rad[f], rotor.velocity_rad_s[f]
        self.board.read_encoders(angle, self.world_dt_s(rotor.tick))
        measured = self.board.measurement()  # what the board measured at k
        torques = self.board.run_tick(angle, velocity, self.dt_s)
        reading = self.board.reading(k, tick.t_ns, torques, measured)
        (self.report if k % self.every == 0 else self.between).put(reading)
        self.published += 1
        return reading


class BoardNode(Node):
    """One board under either clock. ``watchdog_s`` (realtime): no accepted command for
    that long drops both motors to zero torque and latches a fault until a command with
    ``arm`` set; a trip and a re-arm are events. None (lockstep) disables it."""

    period_ticks = 1
    steps = None
    stop_ends_session = False

    def __init__(self, ctx: NodeContext, board: FocBoard, watchdog_s: float | None) -> None:
        f, scenario = board.finger, ctx.scenario
        self.board = board
        self.ends_with = ctx.graph.clock
        # its last step commands zero torque; then the board goes
        self.linger_for = command_source(ctx.graph, f)
        self.inputs = (
            rotor_input(ctx),
            command_input(ctx, board.refuse, lag=1, every=scenario.impedance_every),
        )
        encoder = ctx.publisher(f"finger/{f}/encoder", m.EncoderReading)
        # lockstep: the coordinator reads impedance ticks only; the others go on their own
        # key, which it does not subscribe (docs/design.md §2)
        between = encoder
        if ctx.clock == "lockstep":
            between = ctx.publisher(f"finger/{f}/encoder/between", m.EncoderReading)
        self.rotor = RotorSide(board, scenario, encoder, between)
        self.gate = CommandGate(ctx.name, f, watchdog_s, ctx.events)

    @property
    def tripped(self) -> bool:
        return bool(self.gate.latched)

    def step(self, tick: Tick) -> str:
        if tick.ending:
            return "done"
        # their clamp and the watchdog show in this reading
        self.gate.take(tick, tick.fresh.get("command", ()), self.board.command)
        self.board.status |= self.gate.status
        self.rotor.step(tick)
        return "fault" if self.tripped else "running"


def board_params(cfg: ServiceConfig, scenario: Scenario) -> HandParams:
    """The hand parameters of the board of finger ``cfg.finger`` (:func:`hand_params`);
    ConfigError when the hand has no such finger."""
    params = hand_params(cfg, scenario)
    n = params.n_fingers
    if cfg.finger >= n:
        hand = hand_source(cfg, scenario) or "the paper's hand"
        raise ConfigError(
            f"{cfg.service} --finger {cfg.finger}: the hand ({hand}) has {n} fingers"
            f" (--finger 0 to {n - 1})"
        )
    return params


def prepare(cfg: ServiceConfig) -> Callable[[ServiceConfig, Bus, ServiceLog], None]:
    """Before the Zenoh session: load the scenario and the board of its finger of the hand
    (ConfigError: one line); the service body that runs it."""
    scenario = load_scenario(cfg.scenario, cfg.overrides())
    board = FocBoard(board_params(cfg, scenario), cfg.finger)

    def body(cfg: ServiceConfig, bus: Bus, log: ServiceLog) -> None:
        realtime = cfg.clock == "realtime"
        ctx = NodeContext.of(bus, log, scenario, board.params)
        node = BoardNode(ctx, board, cfg.watchdog_s if realtime else None)
        driver = Driver(bus, log, node, scenario.dt_s, scenario.n_ticks)
        bus.declare_token()
        log.info("running", finger=cfg.finger, ticks=scenario.n_ticks, clock=cfg.clock)
        driver.run()

    return body
