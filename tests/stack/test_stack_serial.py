"""The loop through a serial line: real processes (physics, an emulated board and a bridge
per finger, coordinator, recorder) on real pseudo-terminals and Zenoh; the line's faults
read back from the recording (docs/serial_protocol.md §4, docs/design.md §8)."""

from __future__ import annotations

import math
import os
import signal
import threading
import time

import pytest
from helpers import (
    client_when_up,
    qddhand,
    run_scenario,
    service_pid,
    standalone_router,
    start_run,
    wait_for,
)

from qddhand.hand_model.params import DEFAULT_PARAMS as P
from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.recorder.reader import open_recording
from qddhand.services.foc import commander, frames
from qddhand.services.foc.emulator import Pty
from qddhand.services.foc.firmware import Firmware

pytestmark = [pytest.mark.stack, pytest.mark.serial]

LOST_NS = 50_000_000  # the bounds: the bridge sees a lost port within 50 ms ...
SAFE_NS = 100_000_000  # ... and the coordinator is in its safe state within 100 ms


@pytest.fixture(autouse=True)
def watchdog_with_margin(monkeypatch):
    """As in test_stack_realtime: a 75 ms watchdog rides out this 2-core VM's stalls."""
    monkeypatch.setenv("QDD_WATCHDOG_S", "0.075")


def events(r, hand_id: str, *sources: str) -> list[m.Event]:
    return [e for _, _, e in r.decoded([keys.event(hand_id, s) for s in sources])]


def first(evs, source: str, kind: str, after_ns: int = 0, text: str = "") -> m.Event | None:
    return next(
        (
            e
            for e in evs
            if e.source == source and e.kind == kind and e.t_ns > after_ns and text in e.detail
        ),
        None,
    )


def serial_run(hand_id: str, port: int, tmp_path, duration_s: float, rec):
    """A realtime `qddhand run press --serial-boards` in the background, recorded to rec."""
    sets = ("--set", f"duration_s={duration_s}", "--record-path", str(rec))
    return start_run(hand_id, port, tmp_path, "--clock", "realtime", "--serial-boards", *sets)


def test_the_press_passes_through_the_serial_line(hand_id, tmp_path):
    res = run_scenario(
        "press", hand_id, tmp_path, "duration_s=2.0", clock="realtime", serial_boards=True
    )
    assert res.code == 0, res.verdict.reason
    assert res.verdict.metrics["force_mean_n"] == pytest.approx(1.0, rel=0.05)
    r = open_recording(res.record_path)
    for f in range(2):  # the bridge's readings (the coordinator's) and the board's own
        bridged = [e for _, _, e in r.decoded([keys.encoder(hand_id, f)])]
        board = [e for _, _, e in r.decoded([keys.board(hand_id, f)])]
        assert len(board) > 4 * len(bridged) > 4 * 200  # 1 kHz to physics, ~200 Hz bridged
        assert not any(e.status & m.Status.LINK_DOWN for e in bridged)
        health = [h for _, _, h in r.decoded([keys.health(hand_id, f"foc{f}")])]
        assert health[-1].sent["serial_rx_bytes"] > 100 * 200 and health[-1].rejected == 0


def test_a_port_that_goes_away_is_a_fault_and_the_coordinator_safe_within_100ms(
    hand_id, port, tmp_path
):
    rec = tmp_path / "lost.mcap"
    p = serial_run(hand_id, port, tmp_path, 5, rec)
    try:
        time.sleep(2.0)  # the press is under way
        pid = service_pid(hand_id, "service board --finger 0")
        t_kill = time.monotonic_ns()
        os.kill(pid, signal.SIGKILL)  # its pseudo-terminal closes: an unplugged cable
        out, _ = p.communicate(timeout=60)
    finally:
        p.kill()
        p.wait()
    assert "board0 exited" in out, out
    r = open_recording(rec)
    evs = events(r, hand_id, "foc0", "coordinator")
    lost = first(evs, "foc0", m.EventKind.FAULT, t_kill, "lost")
    safe = first(evs, "coordinator", m.EventKind.FAULT, t_kill)
    assert lost is not None and safe is not None, evs
    print(
        f"bridge fault {(lost.t_ns - t_kill) / 1e6:.1f} ms, coordinator safe "
        f"{(safe.t_ns - t_kill) / 1e6:.1f} ms after the port went"
    )
    assert 0 < lost.t_ns - t_kill < LOST_NS
    assert 0 < safe.t_ns - t_kill < SAFE_NS and "foc0" in safe.detail
    for f in range(2):  # zero torque commanded to both fingers from then on
        after = [c for _, _, c in r.decoded([keys.command(hand_id, f)]) if c.t_ns > safe.t_ns]
        assert after and all(c.torque_nm == (0.0, 0.0) for c in after)
    down = [e for _, _, e in r.decoded([keys.encoder(hand_id, 0)]) if e.t_ns > lost.t_ns]
    assert down and all(e.status & m.Status.LINK_DOWN for e in down)


def test_a_board_reset_is_reported_re_configured_and_safe_until_re_armed(hand_id, port, tmp_path):
    rec = tmp_path / "reset.mcap"
    p = serial_run(hand_id, port, tmp_path, 7, rec)
    try:
        time.sleep(2.0)
        t_reset = time.monotonic_ns()
        os.kill(service_pid(hand_id, "service board --finger 0"), signal.SIGUSR1)
        time.sleep(1.5)  # re-configured by now; the task stays stopped
        t_set = time.monotonic_ns()
        with client_when_up(port) as s:  # the operator restarts the task: boards re-armed
            req = m.ControlRequest(tick=0, t_ns=0, op="set_task", task="", finger=-1, params={})
            replies = list(s.get(keys.control(hand_id), payload=req.encode(), timeout=5))
        assert replies
        out, _ = p.communicate(timeout=60)
    finally:
        p.kill()
        p.wait()
    assert "verdict:" in out, out  # (the restarted press may not settle in time to pass)
    r = open_recording(rec)
    evs = events(r, hand_id, "foc0", "coordinator")
    reset = first(evs, "foc0", m.EventKind.FAULT, t_reset, "boot banner")
    up = first(evs, "foc0", m.EventKind.LINK_UP, t_reset)
    stopped = first(evs, "coordinator", m.EventKind.FAULT, t_reset)
    rearmed = first(evs, "foc0", m.EventKind.REARMED, t_reset)
    assert None not in (reset, up, stopped, rearmed), evs
    assert reset.t_ns < up.t_ns < t_set < rearmed.t_ns
    assert stopped.t_ns - reset.t_ns < SAFE_NS
    readings = [e for _, _, e in r.decoded([keys.encoder(hand_id, 0)])]
    between = [e for e in readings if up.t_ns < e.t_ns < t_set]
    assert between and all(e.status & m.Status.DISARMED for e in between)
    assert all(abs(t) < 0.01 for e in between for t in e.applied_torque_nm)
    late = [e for e in readings if e.t_ns > rearmed.t_ns + 50_000_000]
    assert late and not any(e.status & m.Status.DISARMED for e in late)
    # the task again: the board applies what the coordinator commands
    cmds = [c for _, _, c in r.decoded([keys.command(hand_id, 0)]) if c.t_ns > rearmed.t_ns]
    wanted = max(abs(t) for c in cmds for t in c.torque_nm)
    assert wanted > 1e-3 and max(abs(t) for e in late for t in e.applied_torque_nm) > wanted / 2


class ThreadBoard:
    """The sketch on a pseudo-terminal, looped by a thread about every millisecond (its
    rotors still at ``ANGLE_RAD``), with ``inject()``ed bytes after its output; what it
    received is kept in ``received``."""

    ANGLE_RAD = 1.25

    def __init__(self) -> None:
        self.pty = Pty()
        self.fw = Firmware(P.motor.current_limit_a)
        self.received = bytearray()
        self.pending: list[bytes] = []
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def inject(self, data: bytes) -> None:
        with self.lock:
            self.pending.append(data)

    def _loop(self) -> None:
        still = commander.MotorSample(0.0, 0.0, 0.0, 0.0, self.ANGLE_RAD)
        while not self.stop.is_set():
            now = time.monotonic()
            data = self.pty.read()
            self.received += data
            out = self.fw.receive(data, now) + self.fw.loop(
                commander.BoardSample((still,) * 2), now
            )
            with self.lock:
                out += b"".join(self.pending)
                self.pending.clear()
            self.pty.write(out)
            time.sleep(0.001)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
        self.pty.close()


def _bad_crc_frame() -> bytes:
    wire = frames.encode(3, commander.BoardSample((commander.MotorSample(0, 0, 0, 0, 9.0),) * 2))
    raw = frames.cobs_decode(wire[:-1])
    return frames.cobs_encode(raw[:-1] + bytes([raw[-1] ^ 0xA5])) + b"\0"


JUNK = {  # each item: exactly one token refused
    "ascii": [
        b"\xff\x00",  # a NUL ends a token too
        b"garbage\r\n",
        b"a0.1\t2.0\t3.0\t4.0\t9.0\r\n",  # cut: no end character
        b"b0.1\t2.0\t3.0\tnan\t9.0b\r\n",
        b"a0.1\t2.0\t3.0\t4.0\t9.0\t1.0a\r\n",
    ],
    "binary": [_bad_crc_frame(), b"\x05junk\0", b"\x02\x01\x01\0"],
}


@pytest.mark.parametrize("mode", ["ascii", "binary"])
def test_line_garbage_is_refused_and_counted_in_health_and_makes_no_reading(
    hand_id, tmp_path, mode
):
    env = {"QDD_HAND_ID": hand_id}
    board = ThreadBoard()
    readings: list[m.EncoderReading] = []
    health: list[m.Health] = []
    try:
        with standalone_router(tmp_path / "router.log", env=env) as port:
            p = qddhand(
                "service", "foc", "--finger", "0", "--serial", board.pty.path,
                "--serial-mode", mode, "--clock", "realtime",
                "--connect", f"tcp/127.0.0.1:{port}", env=env,
            )  # fmt: skip
            try:
                with client_when_up(port) as s:
                    s.declare_subscriber(
                        keys.encoder(hand_id, 0),
                        lambda x: readings.append(m.EncoderReading.decode(x.payload.to_bytes())),
                    )
                    s.declare_subscriber(
                        keys.health(hand_id, "foc0"),
                        lambda x: health.append(m.Health.decode(x.payload.to_bytes())),
                    )
                    wait_for(lambda: len(readings) > 20, 20, "readings off the line")
                    for junk in JUNK[mode]:
                        board.inject(junk)
                        time.sleep(0.02)
                    n = len(JUNK[mode])
                    wait_for(lambda: health and health[-1].rejected >= n, 10, "health")
                    time.sleep(0.5)
                    assert health[-1].rejected == n and health[-1].sent["serial_refused"] == n
                    assert p.poll() is None  # no crash
                p.send_signal(signal.SIGTERM)
                out, _ = p.communicate(timeout=10)
            finally:
                p.kill()
                p.wait()
    finally:
        board.close()
    assert p.returncode == 0, out
    counts = round(ThreadBoard.ANGLE_RAD * P.encoder_cpr / (2 * math.pi))
    assert all(r.counts == (counts, counts) for r in readings)  # the junk said 9 rad
    assert bytes(board.received).endswith(commander.stop())  # SIGTERM: motors off
