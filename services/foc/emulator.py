"""``qddhand board-emulator --finger N --pty``: one finger's board behind a pseudo-terminal
(in compose.yaml: ``qddhand service board --finger N --serial LINK``, the same process).

The firmware stand-in for the bridge (:mod:`qddhand.services.foc.bridge`): the sketch of
:mod:`qddhand.services.foc.firmware` answers the serial protocol on the pseudo-terminal's master
end, and drives the board model (:class:`~qddhand.services.foc.board.FocBoard`) on the foc
service's own physics-facing half (:class:`~qddhand.services.foc.service.RotorSide`): the rotor
state from physics in, the board's report with the torque it applies out, on
``finger/N/board`` (physics reads it with ``serial_boards``). Its loop is the sketch's
``loop()``, one per tick: read the line, step the board, print the monitor. SIGUSR1 is the
board's reset button (banner, defaults, motors off); the pseudo-terminal closes when the
emulator exits, as an unplugged cable would. Realtime only.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import tty

from qddhand.hand_model.encoder import angle_from_counts
from qddhand.proto import messages as m
from qddhand.scenarios.loader import Scenario, load_scenario
from qddhand.services.errors import ConfigError
from qddhand.services.foc.board import FocBoard
from qddhand.services.foc.commander import BoardSample, MotorSample
from qddhand.services.foc.firmware import BANNER, Firmware
from qddhand.services.foc.service import RotorSide, board_params, rotor_input
from qddhand.services.shell.bus import Bus
from qddhand.services.shell.config import ServiceConfig
from qddhand.services.shell.context import NodeContext
from qddhand.services.shell.drivers import Driver
from qddhand.services.shell.log import ServiceLog
from qddhand.services.shell.node import Node, Tick
from qddhand.services.shell.runner import run_service


class Pty:
    """A pseudo-terminal pair in raw mode: the emulator holds the master and keeps the slave
    open (a bridge may come and go), ``path`` is the slave's device; ``link``: a symlink to
    it (replaced if it exists, removed at close). Bytes the line cannot take are dropped,
    as a UART with nobody listening drops them."""

    def __init__(self, link: str = "") -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        self.link = link
        if link:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(link)
            os.symlink(self.path, link)
        self.rx_bytes = self.tx_bytes = self.dropped_bytes = 0

    def read(self) -> bytes:
        try:
            data = os.read(self.master, 4096)
        except (BlockingIOError, OSError):  # EIO: no reader has the slave open
            return b""
        self.rx_bytes += len(data)
        return data

    def write(self, data: bytes) -> None:
        if not data:
            return
        try:
            n = os.write(self.master, data)
        except (BlockingIOError, OSError):
            n = 0
        self.tx_bytes += n
        self.dropped_bytes += len(data) - n

    def counts(self) -> dict[str, int]:
        return {
            "serial_rx_bytes": self.rx_bytes,
            "serial_tx_bytes": self.tx_bytes,
            "serial_dropped_bytes": self.dropped_bytes,
        }

    def close(self) -> None:
        if self.link:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.link)
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)


class EmulatedBoardNode(Node):
    """The sketch's ``loop()`` every tick (realtime): the line in, the board stepped from
    physics' rotor state, the monitor out."""

    period_ticks = 1
    steps = None
    linger_factor = 2  # its bridge lingers for the coordinator: the board goes after it
    stop_ends_session = False

    def __init__(self, ctx: NodeContext, board: FocBoard, firmware: Firmware, pty: Pty) -> None:
        f = board.finger
        self.board, self.firmware, self.pty = board, firmware, pty
        self.kt = board.params.motor.kt_nm_per_a
        self.ends_with = ctx.graph.clock
        # its bridge (the publisher of its finger's readings): it disables the motors last
        self.linger_for = ctx.graph.publisher(f"finger/{f}/encoder")
        self.inputs = (rotor_input(ctx),)
        report = ctx.publisher(f"finger/{f}/board", m.EncoderReading)
        self.rotor = RotorSide(board, ctx.scenario, report, report)
        self.reset = threading.Event()  # set by SIGUSR1

    def _sample(self) -> BoardSample:
        """What the motors measure now (the end of the tick)."""
        b = self.board
        return BoardSample(
            tuple(
                MotorSample(
                    0.0, d.i_q_a, d.i_d_a, b.velocity[i], angle_from_counts(b.counts[i], b.cpr)
                )
                for i, d in enumerate(b.drives)
            )
        )

    def step(self, tick: Tick) -> str:
        if tick.ending:
            return "done"
        fw, now = self.firmware, tick.now_s
        out = b""
        if self.reset.is_set():
            self.reset.clear()
            out += fw.reset(now)
            self.board.reset()
        out += fw.receive(self.pty.read(), now)
        self.board.command(tuple(i * self.kt for i in fw.currents_a()))
        if self.rotor.step(tick) is not None:
            out += fw.loop(self._sample(), now)
        self.pty.write(out)
        return "running"


def run_board(cfg: ServiceConfig, link: str = "") -> int:
    """The emulator's process: a new pseudo-terminal (``link``: a symlink to it), its path
    printed, the service run on it; the pseudo-terminal closed on every way out."""
    if cfg.clock != "realtime":
        raise ConfigError("the board emulator runs on the realtime clock only (--clock realtime)")
    scenario = load_scenario(cfg.scenario, cfg.overrides())
    board = FocBoard(board_params(cfg, scenario), cfg.finger)
    pty = Pty(link)
    print(pty.path, flush=True)
    try:
        return run_service(
            cfg, lambda c, bus, log: body(c, bus, log, pty, board=board, scenario=scenario)
        )
    finally:
        pty.close()


def body(
    cfg: ServiceConfig, bus: Bus, log: ServiceLog, pty: Pty, *, board: FocBoard, scenario: Scenario
) -> None:
    """The service of ``board`` on an open ``pty``."""
    firmware = Firmware(board.params.motor.current_limit_a)
    ctx = NodeContext.of(bus, log, scenario, board.params)
    node = EmulatedBoardNode(ctx, board, firmware, pty)
    driver = Driver(bus, log, node, scenario.dt_s, scenario.n_ticks)
    driver.health.extra_counts = pty.counts
    old = signal.signal(signal.SIGUSR1, lambda n, f: node.reset.set())
    pty.write(BANNER)  # power-up (a bridge that opens the port later flushes it)
    bus.declare_token()
    log.info("running", finger=cfg.finger, pty=pty.path, link=pty.link or "-")
    try:
        driver.run()
    finally:
        signal.signal(signal.SIGUSR1, old)
        pty.close()
