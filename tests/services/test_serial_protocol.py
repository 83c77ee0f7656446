"""The serial protocol, pure (services/foc/commander.py, frames.py, board_link.py,
firmware.py, link_budget.py): what the bridge sends, what the emulated sketch answers, and
every malformed thing on the line refused and counted, never taken for a reading."""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qddhand.services.foc import commander as c
from qddhand.services.foc import frames
from qddhand.services.foc.board_link import CONFIGURING, RUNNING, BoardLink
from qddhand.services.foc.firmware import BANNER, BOOT_S, Firmware
from qddhand.services.foc.link_budget import BAUDS, budget

FUZZ = settings(
    max_examples=300,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
LIMIT_A = 5.01
VALUES = st.floats(-999.0, 999.0, allow_nan=False)
SAMPLES = st.builds(c.MotorSample, VALUES, VALUES, VALUES, VALUES, VALUES)


def configured(binary: bool = False) -> tuple[Firmware, BoardLink]:
    """A sketch and the bridge's link to it, through the configuration."""
    fw = Firmware(LIMIT_A)
    fw.reset(0.0)
    link = BoardLink(c.configuration(LIMIT_A, 5, binary), binary, silent_s=0.1)
    res = link.step(fw.receive(link.configure(1.0), 1.0), 1.0)
    assert link.state == RUNNING, link.missing
    assert [k for k, _ in res.changes] == ["configured"]
    return fw, link


def sample(angle: float = 1.0) -> c.BoardSample:
    return c.BoardSample((c.MotorSample(0.0, 0.1234, -0.002, 3.5, angle),) * 2)


def monitor_once(fw: Firmware, now_s: float) -> bytes:
    """The sketch's loop until its monitor prints (downsample 5): both motors' lines."""
    return b"".join(fw.loop(sample(), now_s) for _ in range(5))


# -- commands ------------------------------------------------------------------------------


def test_the_configuration_is_answered_reply_by_reply_by_a_stock_sketch():
    for binary in (False, True):
        steps = c.configuration(LIMIT_A, 5, binary)
        fw = Firmware(LIMIT_A)
        fw.reset(0.0)
        replies = fw.receive(c.batch(steps), 1.0).decode().split("\r\n")
        assert [r for r in replies if r] == [s.reply for s in steps if s.reply]
        assert fw.verbose == 0 and all(m.monitor_downsample == 5 for m in fw.motors)
        assert fw.telemetry == float(binary)
        assert fw.currents_a() == (0.0, 0.0)  # configured disabled, target 0
        # every command fits the Commander's 20-byte buffer: the batch is one write
        assert all(len(c.line(s.command)) < 20 for s in steps)


def test_targets_and_enable_drive_the_sketch_within_its_current_limit():
    fw, _ = configured()
    assert fw.receive(c.target((0.5, -9.0)) + c.enable(True), 2.0) == b""  # verbose off
    assert fw.currents_a() == (0.5, -LIMIT_A)  # SimpleFOC constrains current_sp
    fw.receive(c.stop(), 2.0)
    assert fw.currents_a() == (0.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        c.target((math.nan, 0.0))  # `A-nan` would be taken by the Commander's atof


def test_the_commander_ends_commands_at_lf_or_cr_and_drops_an_overflowing_buffer():
    fw, _ = configured()
    fw.receive(c.enable(True), 2.0)
    fw.receive(b"A0.25\rB0.5\n", 2.0)
    assert fw.currents_a() == (0.25, 0.5)
    fw.receive(b"A" + b"9" * 25 + b"\nB0.1\n", 2.0)  # 20 bytes without an end: dropped
    assert fw.currents_a() == (0.25, 0.1)
    fw.verbose = 3
    assert fw.receive(b"Z1\n", 2.0) == b""  # no callback under Z: silence
    assert fw.receive(b"AX\n", 2.0) == b"AXerr\r\n"


def test_a_reset_sketch_is_deaf_while_booting_then_back_to_its_defaults():
    fw, _ = configured()
    assert fw.reset(5.0) == BANNER and c.BOOT.search(BANNER)
    assert fw.receive(b"@3\n", 5.0 + BOOT_S / 2) == b""
    assert fw.receive(b"@3\n", 5.0 + BOOT_S) == b"@machine\r\n"
    assert fw.motors[0].monitor_downsample == 100 and not fw.motors[0].enabled


# -- the board's output, ASCII -------------------------------------------------------------


@FUZZ
@given(SAMPLES, st.integers(0, 1))
def test_monitor_lines_parse_back_to_their_values(s, motor):
    line = c.monitor_line(motor, s)
    assert line.endswith(b"\r\n") and len(line) <= c.MAX_TOKEN
    got_motor, got = c.parse_monitor(line[:-2])
    assert got_motor == motor
    for want, have in zip(
        (s.target_a, s.i_q_a, s.i_d_a, s.velocity_rad_s, s.angle_rad),
        (got.target_a, got.i_q_a, got.i_d_a, got.velocity_rad_s, got.angle_rad),
        strict=True,
    ):
        assert have == pytest.approx(want, abs=6e-5)  # 4 decimals (currents in mA: finer)


@pytest.mark.parametrize(
    ("token", "why"),
    [
        (b"hello", "not a monitor line"),
        (b"a0.0\t1.0\t2.0\t3.0\t4.0", "end character"),  # cut short: a partial line
        (b"a0.0\t1.0\t2.0\t3.0a", "4 fields"),  # a reset board's default map
        (b"a0.0\t1.0\t2.0\t3.0\t4.0\t5.0a", "6 fields"),
        (b"a0.0\tnan\t2.0\t3.0\t4.0a", "bad number"),  # Arduino prints nan, inf, ovf
        (b"a0.0\tovf\t2.0\t3.0\t4.0a", "bad number"),
        (b"a0.0\t1e5\t2.0\t3.0\t4.0a", "bad number"),
        (b"a0.0\t1.2.3\t2.0\t3.0\t4.0a", "bad number"),
        (b"a0.0\t--1.0\t2.0\t3.0\t4.0a", "bad number"),
        (b"a0.0\t\t2.0\t3.0\t4.0a", "bad number"),
        (b"a0.0\t1.0\t2.\xff0\t3.0\t4.0a", "bad number"),
        (b"aa", "1 fields"),
    ],
)
def test_malformed_monitor_lines_are_refused_with_a_reason(token, why):
    with pytest.raises(c.Refused, match=why):
        c.parse_monitor(token)


def test_tokens_join_partial_lines_and_refuse_an_overlong_one_once():
    t = c.Tokens()
    t.feed(b"a1.0\t2.")
    assert t.next(b"\n\0") is None  # partial: wait for the rest
    t.feed(b"0\r\n\n\nrest")
    assert t.next(b"\n\0") == b"a1.0\t2.0"  # CR LF stripped, empty lines skipped
    assert t.next(b"\n\0") is None
    t.feed(b"x" * (c.MAX_TOKEN + 1))
    with pytest.raises(c.Refused, match="longer than"):
        t.next(b"\n\0")
    t.feed(b"y" * 500)
    assert t.next(b"\n\0") is None  # still the same overlong token: refused once
    t.feed(b"tail\nnext\n")
    assert t.next(b"\n\0") == b"next"


@FUZZ
@given(st.lists(st.binary(max_size=80), max_size=20))
def test_whatever_arrives_the_link_refuses_or_reads_it_and_never_fails(chunks):
    _, link = configured()
    for i, chunk in enumerate(chunks):
        res = link.step(chunk, 1.0 + i * 1e-3)
        for s in res.samples:  # only a whole, valid pair of lines makes a reading
            assert all(math.isfinite(x.angle_rad) for x in s.motors)


def test_garbage_between_monitor_lines_is_refused_and_counted_and_no_reading_made_of_it():
    fw, link = configured()
    good = monitor_once(fw, 2.0)
    assert good.count(b"\r\n") == 2
    stream = (
        b"\x00\xffnoise\r\n"  # garbage
        + good
        + good[: len(good) // 3]  # a partial line (the cable hiccups) ...
        + b"\r\n"  # ... that ends: refused
        + b"a0.0\t1.0\t2.0\tnan\t4.0a\r\n"  # a bad number
        + good
    )
    res = link.step(stream, 2.0)
    assert len(res.samples) == 2
    assert len(res.refusals) == 3, res.refusals
    assert all(s.motors[0].angle_rad == pytest.approx(1.0) for s in res.samples)


def test_a_lost_line_of_motor_b_loses_that_reading_not_the_pairing():
    p = c.Pairing()
    a, b = c.MotorSample(1, 0, 0, 0, 1), c.MotorSample(2, 0, 0, 0, 2)
    assert p.add(0, a) is None and p.add(0, a) is None  # B's line lost
    assert p.add(1, b) == c.BoardSample((a, b))
    assert p.add(1, b) is None  # B without A


def test_a_boot_banner_while_running_is_a_reset_and_silence_is_noticed():
    fw, link = configured()
    cut = BANNER.index(b"MOT:Init") + 4
    res = link.step(BANNER[:cut], 2.0)
    res2 = link.step(BANNER[cut:], 2.001)  # the marker may span two reads
    kinds = [k for k, _ in res.changes + res2.changes]
    assert kinds == ["reset"] and link.state == CONFIGURING
    assert (res.out + res2.out).startswith(b"\n@3\n")  # the configuration again
    # the reset board is deaf while it boots: resent every RESEND_S until it answers
    fw.reset(2.0)
    assert not link.step(fw.receive(link.batch, 2.01), 2.01).changes
    out = link.step(b"", 2.3).out
    assert out == link.batch
    assert [k for k, _ in link.step(fw.receive(out, 2.3), 2.3).changes] == ["configured"]
    # silent: a sample, then nothing for longer than silent_s
    assert link.step(monitor_once(fw, 3.0), 3.0).samples
    assert not link.step(b"", 3.09).changes
    assert [k for k, _ in link.step(b"", 3.11).changes] == ["silent"]


# -- binary frames -------------------------------------------------------------------------


def test_crc16_is_ccitt_false():
    assert frames.crc16(b"123456789") == 0x29B1


@FUZZ
@given(st.binary(max_size=600))
def test_cobs_round_trips_without_zero_bytes(data):
    enc = frames.cobs_encode(data)
    assert 0 not in enc
    assert frames.cobs_decode(enc) == data


@FUZZ
@given(st.integers(0, 255), SAMPLES, SAMPLES)
def test_frames_round_trip(seq, a, b):
    wire = frames.encode(seq, c.BoardSample((a, b)))
    assert len(wire) == frames.WIRE_BYTES and wire.endswith(b"\0") and 0 not in wire[:-1]
    got_seq, got = frames.decode(wire[:-1])
    assert got_seq == seq
    for want, have in zip((a, b), got.motors, strict=True):
        assert have.angle_rad == pytest.approx(want.angle_rad, rel=1e-6, abs=1e-4)
        assert have.i_q_a == pytest.approx(max(-32.767, min(32.767, want.i_q_a)), abs=6e-4)


@FUZZ
@given(st.data())
def test_a_damaged_frame_is_refused(data):
    wire = frames.encode(7, sample())[:-1]
    i = data.draw(st.integers(0, len(wire) - 1))
    flip = data.draw(st.integers(1, 255))
    damaged = wire[:i] + bytes([wire[i] ^ flip]) + wire[i + 1 :]
    with pytest.raises(c.Refused):
        frames.decode(damaged)
    cut = data.draw(st.integers(0, len(wire) - 1))
    with pytest.raises(c.Refused):
        frames.decode(wire[:cut])


def test_binary_telemetry_wrong_crc_refused_and_lost_frames_counted():
    fw, link = configured(binary=True)
    assert link.state == RUNNING and link.binary
    out = [fw.loop(sample(), 2.0) for _ in range(25)]
    wire = [f for f in out if f]
    assert len(wire) == 5 and all(len(f) == frames.WIRE_BYTES for f in wire)
    raw = frames.cobs_decode(wire[1][:-1])
    bad = frames.cobs_encode(raw[:-2] + bytes([raw[-2] ^ 1, raw[-1]])) + b"\0"  # wrong CRC
    res = link.step(wire[0] + bad + wire[3] + b"junk\0" + wire[4], 2.0)
    assert len(res.samples) == 3
    assert len(res.refusals) == 2 and "frame CRC mismatch" in res.refusals, res.refusals
    assert link.frames_lost == 2  # wire[1] refused, wire[2] never sent


# -- the budget ----------------------------------------------------------------------------


def test_the_link_budget_of_docs_serial_protocol():
    ascii_200 = budget("ascii", LIMIT_A, 200, 200)
    binary_200 = budget("binary", LIMIT_A, 200, 200)
    assert (ascii_200.up_bytes, binary_200.up_bytes, ascii_200.down_bytes) == (106, 34, 18)
    loads = {b: (ascii_200.load(b), binary_200.load(b)) for b in BAUDS}
    assert loads[115200][0] > 1.0 > loads[115200][1]  # ASCII needs more than 115200
    assert loads[921600][0] < 0.25 and loads[2000000][0] < 0.15
    assert budget("ascii", LIMIT_A, 1000, 1000).load(921600) > 1.0  # 1 kHz: 2 Mbaud only
