"""foc service with ``--serial PORT``: the bridge to one finger's SimpleFOC board.

It serves the foc service's keys (encoder readings, events, health) from a board on a
serial line (docs/serial_protocol.md) and forwards the coordinator's torque commands to it
as q-axis current targets, with the same safety chain (docs/design.md §8): commands
clamped to the (derated) current limit, malformed or NaN ones refused, the command
watchdog. Its motors stay off until a command with ``arm`` (the first of a task); a lost
port, a silent board or a board reset turns them off again (a ``fault`` event; readings
flagged ``LINK_DOWN`` so the coordinator stops the task at once) until the board is
configured again (``link_up``) and the coordinator re-arms. Stopping (the session's end,
SIGTERM) sends zero targets and disables both motors. Realtime only.

Start-up happens before the Zenoh session opens (:func:`connect`): a missing or busy port,
or a board that does not confirm its configuration within :data:`START_TIMEOUT_S`, is one
``error:`` line and exit 2.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from qddhand.hand_model.params import HandParams
from qddhand.hand_model.thermal import WindingThermalModel
from qddhand.proto import messages as m
from qddhand.scenarios.loader import Scenario, load_scenario
from qddhand.services.errors import ConfigError, ServiceError
from qddhand.services.foc import commander
from qddhand.services.foc.board import limited
from qddhand.services.foc.board_link import RUNNING, BoardLink
from qddhand.services.foc.commander import BoardSample, Refused
from qddhand.services.foc.link_budget import budget, capacity_bps
from qddhand.services.foc.serial_port import LinkLost, SerialPort
from qddhand.services.foc.service import CommandGate, board_params, command_input, command_source
from qddhand.services.shell.bus import Bus
from qddhand.services.shell.config import ServiceConfig
from qddhand.services.shell.context import NodeContext
from qddhand.services.shell.drivers import Driver
from qddhand.services.shell.log import ServiceLog
from qddhand.services.shell.node import Node, Tick

START_TIMEOUT_S = 1.0
REOPEN_S = 0.25  # a lost port is tried again this often (a re-plugged adapter)


class BridgeNode(Node):
    """The bridge's loop (realtime, every tick): read the line, act on what it says,
    forward commands through the :class:`CommandGate`, publish the newest reading."""

    period_ticks = 1
    steps = None
    stop_ends_session = False

    def __init__(self, ctx: NodeContext, port: SerialPort, link: BoardLink) -> None:
        bus, f, params = ctx.bus, ctx.finger, ctx.params
        self.bus, self.port, self.link, self.finger = bus, port, link, f
        motor = params.motor
        self.kt, self.torque_limit_nm = motor.kt_nm_per_a, motor.torque_limit_nm
        self.cpr = params.encoder_cpr
        self.every = ctx.scenario.impedance_every
        self.ends_with = ctx.graph.clock  # the simulated hand only: a real hand has no clock
        self.linger_for = command_source(ctx.graph, f)
        self.inputs = (command_input(ctx, self._refused_command),)
        self.encoder = ctx.publisher(f"finger/{f}/encoder", m.EncoderReading)
        self.events = ctx.events
        self.gate = CommandGate(
            ctx.name, f, bus.cfg.watchdog_s, self.events, latched=CommandGate.DISARMED
        )
        self.thermal = (WindingThermalModel(motor), WindingThermalModel(motor))
        self.status = 0  # bits since the last reading
        self.sent_a = (0.0, 0.0)  # the targets last sent, A
        self.mismatch = 0  # samples since then whose target is not it
        self.fault = ""  # why the link is down or was ('' once re-armed)
        self.last: BoardSample | None = None
        self.last_s: float | None = None
        self.reopen_s = 0.0
        self.out = bytearray()
        self.counts = {"serial_refused": 0, "serial_targets_resent": 0}

    # -- the line -----------------------------------------------------------------------
    def health_counts(self) -> dict[str, int]:
        """Totals added to health's ``sent``: the line's traffic and refusals."""
        return {
            **self.counts,
            "serial_rx_bytes": self.port.rx_bytes,
            "serial_tx_bytes": self.port.tx_bytes,
            "serial_frames_lost": self.link.frames_lost,
        }

    def _fault(self, tick: Tick, why: str) -> None:
        """The link failed: motors off until re-armed, one ``fault`` event."""
        self.fault = why
        self.gate.latched = CommandGate.DISARMED
        self.sent_a = (0.0, 0.0)  # what configuring sets
        detail = f"{self.bus.name}: {why}; motors off until re-armed"
        self.events.warn(tick, m.EventKind.FAULT, self.finger, detail)

    def _lost(self, tick: Tick, why: str) -> None:
        self.port.close()
        self.reopen_s = tick.now_s + REOPEN_S
        self.out.clear()
        self._fault(tick, f"serial port {self.port.path} lost ({why})")

    def _read_line(self, tick: Tick) -> list[BoardSample]:
        """Read the port (reopening a lost one when due); the samples that came in."""
        if not self.port.is_open:
            if tick.now_s < self.reopen_s:
                return []
            self.reopen_s = tick.now_s + REOPEN_S
            try:
                self.port.open()
            except ServiceError:
                return []
            self.out += self.link.configure(tick.now_s)
        try:
            res = self.link.step(self.port.read(), tick.now_s)
        except LinkLost as e:
            self._lost(tick, str(e))
            return []
        self.out += res.out
        for why in res.refusals:
            self.counts["serial_refused"] += 1
            self.bus.reject(f"serial {self.port.path}", Refused(why))
        for kind, why in res.changes:
            if kind == "configured":
                if self.fault:
                    detail = f"{self.bus.name}: board configured again after: {self.fault}"
                    self.events.warn(tick, m.EventKind.LINK_UP, self.finger, detail)
            else:
                self._fault(tick, f"{why}, re-configuring it")
        return res.samples

    # -- commands -----------------------------------------------------------------------
    def _refused_command(self) -> None:
        self.status |= m.Status.CMD_REJECTED

    def _apply(self, torque_nm: tuple[float, float]) -> None:
        """One admitted command (or the watchdog's zero): within the derated limit, as
        q-axis current targets, sent while the board is configured."""
        currents = []
        for t, th in zip(torque_nm, self.thermal, strict=True):
            tau, bits = limited(t, self.torque_limit_nm, th.derate())
            self.status |= bits
            currents.append(tau / self.kt)
        self._send_targets((currents[0], currents[1]))

    def _send_targets(self, currents_a: tuple[float, float]) -> None:
        if self.link.state == RUNNING:
            self.out += commander.target(currents_a)
            self.sent_a = tuple(round(i, commander.MONITOR_DECIMALS) for i in currents_a)
            self.mismatch = 0

    def _check_targets(self, s: BoardSample) -> None:
        """A target line lost on the way shows in the monitor's target: still not the one
        sent two samples after it went (one may have been on the way), it is sent again
        (while commands flow, the next one corrects it anyway)."""
        off = any(abs(x.target_a - a) > 2e-4 for x, a in zip(s.motors, self.sent_a, strict=True))
        self.mismatch = self.mismatch + 1 if off else 0
        if self.mismatch >= 2 and self.link.state == RUNNING:
            self.mismatch = 0
            self.counts["serial_targets_resent"] += 1
            self.out += commander.target(self.sent_a)

    # -- readings -----------------------------------------------------------------------
    def _reading(self, tick: Tick, s: BoardSample, down: bool) -> m.EncoderReading:
        """The reading of sample ``s``: counts from the shaft angles, the winding
        temperatures of the bridge's own thermal estimate from the measured currents, the
        applied torque kt * i_q (the bus current is not on the line: 0)."""
        if not down:
            dt_s = tick.now_s - self.last_s if self.last_s is not None else 0.0
            for th, x in zip(self.thermal, s.motors, strict=True):
                th.step(x.i_d_a, x.i_q_a, dt_s)
            self.last_s = tick.now_s
        status, self.status = self.status | self.gate.status, 0
        if down:
            status |= m.Status.LINK_DOWN
        a, b = s.motors
        return m.EncoderReading(
            tick=tick.k,
            t_ns=tick.t_ns,
            finger=self.finger,
            counts=tuple(round(x.angle_rad * self.cpr / (2.0 * math.pi)) for x in s.motors),
            velocity_rad_s=(a.velocity_rad_s, b.velocity_rad_s),
            i_q_a=(a.i_q_a, b.i_q_a),
            i_d_a=(a.i_d_a, b.i_d_a),
            bus_current_a=0.0,
            winding_temp_c=(self.thermal[0].temperature_c, self.thermal[1].temperature_c),
            status=int(status),
            applied_torque_nm=(self.kt * a.i_q_a, self.kt * b.i_q_a),
        )

    def step(self, tick: Tick) -> str:
        if tick.ending:
            return "done"
        samples = self._read_line(tick)
        up = self.port.is_open and self.link.state == RUNNING
        armed_before = not self.gate.latched
        if up:  # while down the gate stays latched: an arm cannot reach a board not there
            self.gate.take(tick, tick.fresh.get("command", ()), self._apply)
        armed = not self.gate.latched
        if armed and not armed_before:
            self.fault = ""
            self.out += commander.enable(True)
        elif armed_before and not armed and up:  # the watchdog tripped
            self.out += commander.stop()
        for s in samples:
            self._check_targets(s)
        if self.out and self.port.is_open:
            try:
                self.port.write(bytes(self.out))
            except LinkLost as e:
                self._lost(tick, str(e))
            self.out.clear()
        if samples:
            self.last = samples[-1]
            self.encoder.put(self._reading(tick, self.last, down=False))
        elif not up and self.last is not None and tick.k % self.every == 0:
            self.encoder.put(self._reading(tick, self.last, down=True))
        latched_fault = self.fault or self.gate.latched == CommandGate.WATCHDOG
        return "fault" if latched_fault else "running"


def shutdown(port: SerialPort) -> None:
    """Zero targets and both drivers off, written before the port closes (best effort)."""
    if port.is_open:
        try:
            port.write(commander.stop())
            deadline = time.monotonic() + 0.05
            while port.backlog and time.monotonic() < deadline:
                time.sleep(0.001)
                port.write()
        except LinkLost:
            pass
    port.close()


def _check_budget(cfg: ServiceConfig, params: HandParams, scenario: Scenario) -> None:
    """Refuse a baud rate the readings cannot fit in (docs/serial_protocol.md §5)."""
    hz = 1.0 / (scenario.dt_s * scenario.impedance_every)
    b = budget(cfg.serial_mode, params.motor.current_limit_a, hz, hz)
    if b.load(cfg.baud) > 1.0:
        raise ConfigError(
            f"{cfg.serial_mode} readings at {hz:.0f} Hz need {max(b.up_bps, b.down_bps):.0f} "
            f"bytes/s; {cfg.baud} baud carries {capacity_bps(cfg.baud):.0f}: use a faster "
            "--baud (921600) or --serial-mode binary"
        )


def bring_up(port: SerialPort, link: BoardLink, timeout_s: float = START_TIMEOUT_S) -> None:
    """Configure the board: the batch, resent until every reply is in; ServiceError when
    the board stays silent or does not confirm it within ``timeout_s``."""
    now = time.monotonic()
    deadline, heard = now + timeout_s, False
    try:
        port.write(link.configure(now))
        while link.state != RUNNING:
            if time.monotonic() > deadline:
                break
            time.sleep(0.002)
            data = port.read()
            heard = heard or bool(data)
            port.write(link.step(data, time.monotonic()).out)
    except LinkLost as e:
        port.close()
        raise ServiceError(f"serial port {port.path} failed at start-up ({e})") from None
    if link.state == RUNNING:
        return
    port.close()
    where = f"the board on {port.path} ({port.baud} baud)"
    if not heard:
        raise ServiceError(
            f"{where} did not answer within {timeout_s:g} s: is it powered, running the "
            "SimpleFOC sketch of docs/serial_protocol.md, at that baud?"
        )
    errs = f"; it answered err {link.board_errors} times" if link.board_errors else ""
    raise ServiceError(
        f"{where} did not confirm its configuration within {timeout_s:g} s (no reply to "
        f"{', '.join(link.missing)}){errs}: does its sketch expose motors A and B on a "
        "Commander, with machine-readable replies?"
    )


def connect(cfg: ServiceConfig) -> Callable[[ServiceConfig, Bus, ServiceLog], None]:
    """Before the Zenoh session: check the clock and the budget, open the port, configure
    the board; the service body that then serves it (ServiceError: one line, exit 2)."""
    if cfg.clock != "realtime":
        raise ConfigError(
            "foc --serial runs on the realtime clock only: a board on a serial line runs "
            "its own FOC loop and cannot be stepped in lockstep (--clock realtime)"
        )
    scenario = load_scenario(cfg.scenario, cfg.overrides())
    params = board_params(cfg, scenario)
    _check_budget(cfg, params, scenario)
    binary = cfg.serial_mode == "binary"
    steps = commander.configuration(params.motor.current_limit_a, scenario.impedance_every, binary)
    link = BoardLink(steps, binary, silent_s=cfg.stale_s)
    port = SerialPort(cfg.serial, cfg.baud)
    port.open()
    bring_up(port, link)

    def body(cfg: ServiceConfig, bus: Bus, log: ServiceLog) -> None:
        node = BridgeNode(NodeContext.of(bus, log, scenario, params), port, link)
        driver = Driver(bus, log, node, scenario.dt_s, scenario.n_ticks)
        driver.health.extra_counts = node.health_counts
        bus.declare_token()
        log.info("running", finger=cfg.finger, serial=cfg.serial, baud=cfg.baud)
        try:
            driver.run()
        finally:
            shutdown(port)

    return body
