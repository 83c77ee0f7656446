"""The foc bridge's node on a real pseudo-terminal pair, the emulated sketch on the other
end, both stepped by hand one simulated millisecond at a time: the safety chain over the
serial line and every line fault (docs/serial_protocol.md §4, docs/design.md §8)."""

from __future__ import annotations

import math
import os
import time

import msgspec
import pytest
from helpers import RecordingBus, node_context, node_tick, qddhand

from qddhand.hand_model.params import DEFAULT_PARAMS as P
from qddhand.launcher import free_port
from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.scenarios.loader import load_scenario
from qddhand.services.coordinator.controller import Coordinator
from qddhand.services.coordinator.service import CoordinatorNode
from qddhand.services.foc import commander, frames
from qddhand.services.foc.board_link import RUNNING, BoardLink
from qddhand.services.foc.bridge import BridgeNode
from qddhand.services.foc.emulator import Pty
from qddhand.services.foc.firmware import Firmware
from qddhand.services.foc.serial_port import SerialPort

SCENARIO = load_scenario("press")
LIMIT_A = P.motor.current_limit_a
KT = P.motor.kt_nm_per_a
ANGLE_RAD = 2.5


class Line:
    """A bridge on one end of a pseudo-terminal, the sketch (:class:`Firmware`) on the
    other, configured; ``step()`` runs one millisecond of both."""

    def __init__(self, binary: bool = False) -> None:
        self.pty = Pty()
        self.fw = Firmware(LIMIT_A)  # powered up long ago
        self.port = SerialPort(self.pty.path, 921600)
        self.port.open()
        steps = commander.configuration(LIMIT_A, SCENARIO.impedance_every, binary)
        self.link = BoardLink(steps, binary, silent_s=0.1)
        self.port.write(self.link.configure(0.0))
        self.pty.write(self.fw.receive(self.pty.read(), 0.0))
        self.link.step(self.port.read(), 0.0)
        assert self.link.state == RUNNING
        self.bus = RecordingBus("foc0", finger=0, watchdog_s=0.05)
        self.node = BridgeNode(node_context(self.bus, SCENARIO, P), self.port, self.link)
        self.t, self.k = 1.0, 0
        self.drop_next = False  # the next bytes from the bridge never reach the board

    @property
    def readings(self) -> list[m.EncoderReading]:
        return self.bus.pubs[keys.encoder("hn", 0)].sent

    @property
    def events(self) -> list[m.Event]:
        return self.bus.pubs[keys.event("hn", "foc0")].sent

    def step(self, commands=(), extra: bytes = b"", board: bool = True) -> str:
        """One millisecond: the sketch's loop (commands in, monitor out; ``extra``: more
        bytes on the line), then the bridge's step."""
        self.t += 0.001
        if board:
            data = self.pty.read()
            if self.drop_next and data:
                data, self.drop_next = b"", False
            out = self.fw.receive(data, self.t)
            currents = self.fw.currents_a()  # an ideal current loop: i_q follows its target
            s = commander.BoardSample(
                tuple(commander.MotorSample(0.0, i, 0.0, 0.0, ANGLE_RAD) for i in currents)
            )
            self.pty.write(out + self.fw.loop(s, self.t) + extra)
        tick = node_tick(
            self.node, self.k, self.t, {"command": list(commands)}, {"command": [None]}
        )
        self.k += 1
        return self.node.step(tick)

    def run(self, ms: int, **kw) -> None:
        for _ in range(ms):
            self.step(**kw)

    def command(self, torque_nm=(0.05, -0.02), arm: bool = False) -> m.TorqueCommand:
        return m.TorqueCommand(
            tick=self.k, t_ns=round(self.t * 1e9), finger=0, torque_nm=torque_nm, arm=arm
        )

    def close(self) -> None:
        self.port.close()
        self.pty.close()


@pytest.fixture
def line():
    ln = Line()
    yield ln
    ln.close()


def test_readings_come_off_the_line_and_the_motors_stay_off_until_armed(line):
    line.run(10)
    r = line.readings[-1]
    assert r.counts == (round(ANGLE_RAD * P.encoder_cpr / (2 * math.pi)),) * 2
    assert r.status & m.Status.DISARMED
    line.step([line.command()])  # not armed: refused by the latch, nothing sent
    line.run(10)
    assert line.fw.currents_a() == (0.0, 0.0) and not line.events
    line.step([line.command(arm=True)])
    line.run(10)
    assert line.fw.currents_a() == pytest.approx((0.05 / KT, -0.02 / KT), abs=1e-4)
    assert [e.kind for e in line.events] == [m.EventKind.REARMED]
    r = line.readings[-1]
    assert not r.status & m.Status.DISARMED
    assert r.applied_torque_nm == pytest.approx((0.05, -0.02), abs=1e-3)  # kt * i_q


def test_commands_beyond_the_limit_are_clamped_and_the_watchdog_turns_the_motors_off(line):
    line.step([line.command(arm=True)])
    line.step([line.command(torque_nm=(10.0, -10.0))])
    line.run(5)
    assert line.fw.currents_a() == pytest.approx((LIMIT_A, -LIMIT_A), abs=1e-3)
    assert any(r.status & m.Status.CMD_CLAMPED for r in line.readings[-2:])
    line.run(60)  # no command for 60 ms > the 50 ms watchdog
    assert [e.kind for e in line.events][-1] == m.EventKind.WATCHDOG
    assert line.fw.currents_a() == (0.0, 0.0) and not line.fw.motors[0].enabled
    assert line.readings[-1].status & m.Status.WATCHDOG
    line.step([line.command()])  # not armed: stays off
    line.run(2)
    assert line.fw.currents_a() == (0.0, 0.0)
    line.step([line.command(arm=True)])
    line.run(5)
    assert line.fw.motors[0].enabled and line.fw.currents_a()[0] > 0


def test_a_lost_port_is_a_fault_at_once_and_the_coordinator_stops_on_its_readings(line):
    line.step([line.command(arm=True)])
    line.run(20)
    t_lost = line.t
    line.pty.close()  # the emulator's end goes, as an unplugged cable
    states = [line.step(board=False) for _ in range(10)]
    fault = next(e for e in line.events if e.kind == m.EventKind.FAULT)
    assert "lost" in fault.detail and fault.t_ns * 1e-9 - t_lost <= 0.002  # the next step
    assert states[-1] == "fault"
    down = [r for r in line.readings if r.t_ns >= fault.t_ns]
    assert down and all(r.status & m.Status.LINK_DOWN for r in down)
    # the coordinator's next step on such a reading: the task stops, zero torque
    cbus = RecordingBus("coordinator")
    ctl = Coordinator(P, SCENARIO.task, 0.001)
    coord = CoordinatorNode(node_context(cbus, SCENARIO, P), ctl, 0.1)
    readings = [down[-1], msgspec.structs.replace(down[-1], finger=1, status=0)]
    tick = node_tick(coord, 0, line.t, {"encoder": readings}, {"encoder": readings})
    assert coord.step(tick) == "fault"
    stops = [e for e in cbus.pubs[keys.event("hn", "coordinator")].sent if e.kind == "fault"]
    assert stops and "foc0: no board on its serial line" in stops[0].detail
    assert cbus.pubs[keys.command("hn", 0)].sent[-1].torque_nm == (0.0, 0.0)


def test_a_board_reset_is_reported_reconfigured_and_safe_until_re_armed(line):
    line.step([line.command(arm=True)])
    line.run(20)
    assert line.fw.motors[0].enabled
    line.pty.write(line.fw.reset(line.t))  # the reset button: banner, defaults, deaf a while
    line.step()
    kinds = [e.kind for e in line.events]
    assert kinds[-1] == m.EventKind.FAULT and "boot banner" in line.events[-1].detail
    line.run(300)  # deaf for 50 ms; the configuration is resent every 250 ms
    assert [e.kind for e in line.events][-1] == m.EventKind.LINK_UP
    assert line.link.state == RUNNING and line.fw.motors[0].monitor_downsample == 5
    line.run(10, commands=[])
    assert not line.fw.motors[0].enabled and line.fw.currents_a() == (0.0, 0.0)
    r = line.readings[-1]
    assert r.status & m.Status.DISARMED and not r.status & m.Status.LINK_DOWN
    line.step([line.command()])  # the coordinator has not re-armed: still off
    line.run(5)
    assert line.fw.currents_a() == (0.0, 0.0)
    line.step([line.command(arm=True)])
    line.run(5)
    assert line.fw.motors[0].enabled and line.fw.currents_a()[0] > 0
    assert [e.kind for e in line.events][-1] == m.EventKind.REARMED


def test_garbage_partial_lines_and_bad_numbers_are_counted_and_make_no_reading(line):
    line.run(10)
    before = len(line.readings)
    junk = [
        b"\xff\xfe garbage\r\n",
        b"a0.0\t1.0\t2.0\t3.0\t4.0",
        b"\r\n",
        b"b0\t1.0\t2.0\tnan\t4.0b\r\n",
    ]
    for j in junk:
        line.step(extra=j)
    line.run(10)
    assert line.bus.rejected == 3, line.bus.reasons  # the cut line ends at the next CR LF
    new = line.readings[before:]
    counts = (round(ANGLE_RAD * P.encoder_cpr / (2 * math.pi)),) * 2
    assert new and all(r.counts == counts for r in new)  # the junk said 4 rad
    assert line.node.health_counts()["serial_refused"] == 3


def test_a_lost_target_line_shows_in_the_monitor_and_is_sent_again(line):
    line.step([line.command(arm=True)])
    line.run(10)
    line.drop_next = True
    line.step([line.command(torque_nm=(0.08, 0.06))])
    line.run(20)
    assert line.node.health_counts()["serial_targets_resent"] >= 1
    assert line.fw.currents_a() == pytest.approx((0.08 / KT, 0.06 / KT), abs=1e-4)


def test_binary_frames_with_a_wrong_crc_are_refused_and_counted():
    ln = Line(binary=True)
    try:
        ln.run(10)
        good = len(ln.readings)
        wire = frames.encode(
            9, commander.BoardSample((commander.MotorSample(0, 0, 0, 0, 9.0),) * 2)
        )
        raw = frames.cobs_decode(wire[:-1])
        bad = frames.cobs_encode(raw[:-1] + bytes([raw[-1] ^ 0x5A])) + b"\0"
        ln.step(extra=bad + b"\x01\x02\x03\0")
        ln.run(10)
        assert ln.bus.rejected == 2 and "frame CRC mismatch" in ln.bus.reasons
        assert len(ln.readings) > good
        assert all(r.counts[0] != round(9.0 * P.encoder_cpr / (2 * math.pi)) for r in ln.readings)
    finally:
        ln.close()


# -- a bad start: one error line, exit 2, before any Zenoh session ---------------------------


def _start_bridge(hand_id: str, port_path: str, *extra: str) -> tuple[int, str, float]:
    """``qddhand service foc --finger 0 --serial PORT`` with no router anywhere (on its
    default clock with a serial port: realtime); its exit code, output and how long it took."""
    t0 = time.monotonic()
    p = qddhand(
        "service",
        "foc",
        "--finger",
        "0",
        "--serial",
        port_path,
        "--connect",
        f"tcp/127.0.0.1:{free_port()}",
        *extra,
        env={"QDD_HAND_ID": hand_id},
    )
    out, _ = p.communicate(timeout=30)
    return p.returncode, out, time.monotonic() - t0


def _one_error(code: int, out: str) -> str:
    lines = out.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("error: "), out
    assert "Traceback" not in out
    return lines[0]


def test_a_port_that_does_not_exist_is_one_error_line(hand_id, tmp_path):
    line = _one_error(*_start_bridge(hand_id, str(tmp_path / "ttyUSB9"))[:2])
    assert "does not exist" in line


def test_a_busy_port_is_one_error_line(hand_id):
    pty = Pty()
    holder = SerialPort(pty.path, 921600)
    holder.open()  # another bridge holds it (flock)
    try:
        line = _one_error(*_start_bridge(hand_id, pty.path)[:2])
    finally:
        holder.close()
        pty.close()
    assert "busy" in line


def test_a_silent_board_is_one_error_line_after_a_second(hand_id):
    pty = Pty()  # nobody answers on the other end
    try:
        code, out, took_s = _start_bridge(hand_id, pty.path)
    finally:
        pty.close()
    line = _one_error(code, out)
    assert "did not answer within 1 s" in line
    assert 1.0 <= took_s < 10.0


@pytest.mark.parametrize(
    ("extra", "mentions"),
    [
        (("--clock", "lockstep"), "realtime clock only"),
        (("--baud", "115200"), "--serial-mode binary"),
        (("--baud", "fast"), "invalid baud"),
    ],
)
def test_a_lockstep_clock_or_a_baud_too_slow_is_refused_before_the_port(
    hand_id, tmp_path, extra, mentions
):
    code, out, _ = _start_bridge(hand_id, str(tmp_path / "never-opened"), *extra)
    assert mentions in _one_error(code, out)


def test_the_commands_say_what_they_do_and_refuse_what_cannot_work(capsys, monkeypatch):
    from qddhand import cli

    for k in [k for k in os.environ if k.startswith("QDD_")]:
        monkeypatch.delenv(k)

    for argv, mentions in (
        (["board-emulator"], ["--pty", "device path", "SIGUSR1", "finger/N/board"]),
        (["run"], ["--serial-boards", "board-emulator"]),
        (["service"], ["--serial PORT", "--baud", "--serial-mode", "silent for 1 s"]),
    ):
        with pytest.raises(SystemExit):
            cli.main([*argv, "--help"])
        out = " ".join(capsys.readouterr().out.split())
        for text in mentions:
            assert text in out, (argv, text)
    for argv, mentions in (
        (["board-emulator", "--finger", "0"], "needs --pty"),
        (
            ["board-emulator", "--finger", "0", "--pty", "--clock", "lockstep"],
            "realtime clock only",
        ),
        (["board-emulator", "--finger", "5", "--pty", "--clock", "realtime"], "--finger N"),
        (["run", "press", "--serial-boards"], "needs --clock realtime"),
        (["run", "press", "--serial-boards", "--clock", "realtime", "--profile", "secure"], "open"),
    ):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and mentions in err[0], err
