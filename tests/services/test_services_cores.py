"""The services' pure cores, driven directly: foc board, coordinator step, lockstep waits."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from service_cores import DT, encoder_readings, hold_coordinator

from qddhand.hand_model.params import DEFAULT_PARAMS as P
from qddhand.proto import messages as m
from qddhand.services.coordinator.controller import Coordinator
from qddhand.services.coordinator.impedance import MAX_HORIZON_S, loop_delay_s
from qddhand.services.foc.board import FocBoard
from qddhand.services.foc.service import RotorSide
from qddhand.services.shell.lockstep import TickCollector

LIMIT = P.motor.torque_limit_nm


@settings(max_examples=50, deadline=None)
@given(start=st.floats(-50.0, 50.0), velocity=st.floats(-300.0, 300.0))
def test_encoder_counts_follow_the_rotor_across_wraps(start, velocity):
    board = FocBoard(P, 0)
    for k in range(200):  # up to ~10 turns at 300 rad/s
        angle = start + velocity * k * DT
        counts = board.read_encoders((angle, -angle), DT)
        for c, a in zip(counts, (angle, -angle), strict=True):
            assert abs(c * 2 * math.pi / P.encoder_cpr - a) < 2 * 2 * math.pi / P.encoder_cpr
    assert board.velocity[0] == pytest.approx(velocity, abs=0.5)


def test_the_velocity_estimate_is_in_world_time_when_physics_lags_the_boards():
    """Realtime physics at 0.75 of the boards' rate: the board sees some rotor states twice
    and skips none, or (after physics skipped ahead) several ticks at once. Dividing by the
    world time between the samples (physics' ticks) keeps the estimate at the true speed;
    the board's own period would read 0.75 of it (docs/design.md §4, Encoder)."""
    board = FocBoard(P, 0)
    sent = []
    side = RotorSide(
        board,
        SimpleNamespace(dt_s=DT, impedance_every=5),
        SimpleNamespace(put=sent.append),
        SimpleNamespace(put=sent.append),
    )
    speed = 20.0  # rad/s
    physics = [int(k * 0.75) for k in range(400)] + [300 + 3 * k for k in range(50)]
    for k in physics:
        state = m.RotorState(
            tick=k, t_ns=0, angle_rad=((speed * k * DT,) * 2,), velocity_rad_s=((speed,) * 2,)
        )
        side.step(SimpleNamespace(one={"rotor": state}.get, t_ns=0))
        if k == 299:
            assert board.velocity[0] == pytest.approx(speed, rel=0.02)
    assert board.velocity[0] == pytest.approx(speed, rel=0.02)
    assert len(sent) == len(physics)


def test_commands_are_clamped_and_flagged_and_never_exceed_the_limit():
    board = FocBoard(P, 1)
    board.read_encoders((0.0, 0.0), DT)
    board.command((10.0, -1e6))
    kt = P.motor.kt_nm_per_a
    assert [d.i_q_ref_a * kt for d in board.drives] == pytest.approx([LIMIT, -LIMIT])
    torques = [board.run_tick((0.0, 0.0), (0.0, 0.0), DT) for _ in range(20)]
    assert all(abs(t) <= LIMIT * (1 + 1e-9) for pair in torques for t in pair)
    assert torques[-1] == pytest.approx((LIMIT, -LIMIT), rel=0.01)  # at stall K_t i_q = cmd
    reading = board.reading(0, 0)
    assert reading.status & m.Status.CMD_CLAMPED
    assert board.reading(1, 0).status == m.Status.OK  # status bits are per reading


def test_a_refused_command_keeps_the_last_valid_one():
    board = FocBoard(P, 0)
    board.read_encoders((0.0, 0.0), DT)
    board.command((0.01, 0.02))
    board.refuse()
    assert board.torque_cmd == (0.01, 0.02)
    assert board.reading(0, 0).status & m.Status.CMD_REJECTED


def test_coordinator_step_is_deterministic_and_tick_stamped():
    boards = [FocBoard(P, f) for f in range(2)]
    for b, q in zip(boards, ((0.5, 0.6), (0.7, 0.4)), strict=True):
        b.read_encoders(q, DT)
    a, b = hold_coordinator(), hold_coordinator()
    for k in (0, 5, 10):
        out_a = a.step(k, encoder_readings(boards, k))
        out_b = b.step(k, encoder_readings(boards, k))
        assert out_a.commands == out_b.commands
        assert [c.tick for c in out_a.commands] == [k, k]
        assert all(abs(t) <= LIMIT for c in out_a.commands for t in c.torque_nm)
    assert [e.kind for e in a.step(15, encoder_readings(boards, 15)).events] == []


def test_a_readings_age_predicts_the_state_twice_as_far_ahead():
    """Realtime across a network: a reading 3 ms old at the step is predicted 6 ms ahead
    (the way back as long as the way in) at its velocity, capped at MAX_HORIZON_S; a
    lockstep reading (the tick's own, age 0) is used as it is, bit for bit."""
    assert [loop_delay_s(a) for a in (-1.0, 0.0, 0.003, 1.0)] == [0.0, 0.0, 0.006, MAX_HORIZON_S]
    boards = [FocBoard(P, f) for f in range(2)]
    for b in boards:
        b.read_encoders((0.5, 0.6), DT)
        b.read_encoders((0.5 + 0.02, 0.6 - 0.01), DT)  # 20 and -10 rad/s, filtered
    readings = encoder_readings(boards, 10)  # stamped 10 ms
    now = hold_coordinator().step(10, readings)
    aged = hold_coordinator().step(10, readings, 13_000_000)  # 3 ms later
    core = hold_coordinator().core
    for f, r in enumerate(readings):
        est = core.estimate(f, r)
        assert now.state.theta_rad[f] == tuple(est.theta_rad)
        ahead = est.theta_rad + est.thetadot_rad_s * 0.006
        assert aged.state.theta_rad[f] == pytest.approx(tuple(ahead), abs=1e-12)
        assert aged.state.theta_rad[f] != now.state.theta_rad[f]
        assert aged.state.x_m[f] == pytest.approx(tuple(core.kin[f].fk(ahead)), abs=1e-12)


def test_live_gains_are_validated_and_stop_means_zero_torque():
    boards = [FocBoard(P, f) for f in range(2)]
    for b in boards:
        b.read_encoders((0.5, 0.6), DT)
    c = hold_coordinator()
    c.step(0, encoder_readings(boards, 0))
    req = m.ControlRequest(tick=0, t_ns=0, op="set_gains", task="", finger=0, params={"k_x": 50.0})
    assert c.request(5, req).accepted
    assert c.task.k[0] == (50.0, c.task.k[1][1])
    bad = m.ControlRequest(tick=0, t_ns=0, op="set_gains", task="", finger=0, params={"k1": 1.0})
    reply = c.request(5, bad)
    assert not reply.accepted and "k1" in reply.reason
    stop = m.ControlRequest(tick=0, t_ns=0, op="stop", task="", finger=-1, params={})
    assert c.request(5, stop).accepted
    out = c.step(5, encoder_readings(boards, 5))
    assert all(cmd.torque_nm == (0.0, 0.0) for cmd in out.commands)
    assert out.state.phase == "stopped"
    assert [e.kind for e in out.events] == [m.EventKind.CONTROL] * 2  # the two accepted requests


class FakeInbox:
    """A scripted inbox (the lockstep collector's only dependency)."""

    def __init__(self, msgs):
        self.msgs = list(msgs)
        self.key = "hand/h0/finger/*/command"
        self.rejected = []
        self.waiting_for = None
        self.timeouts = []
        self.bus = SimpleNamespace(
            reject=lambda key, err: self.rejected.append(str(err)),
            cfg=SimpleNamespace(timeout_s=10.0),
        )

    def get(self, timeout_s=None):
        self.timeouts.append(timeout_s)
        return self.msgs.pop(0)


def _msg(tick, finger):
    return m.TorqueCommand(tick=tick, t_ns=tick, finger=finger, torque_nm=(0, 0), arm=False)


def test_collector_orders_buffers_and_rejects():
    inbox = FakeInbox(
        [
            _msg(1, 1),  # early: kept for tick 1
            _msg(0, 0),
            _msg(0, 0),  # duplicate: rejected
            _msg(0, 7),  # no such finger: rejected
            _msg(999, 0),  # beyond the horizon: rejected
            _msg(0, 1),
            _msg(1, 0),
        ]
    )
    c = TickCollector(inbox, range(2))
    assert [a.finger for a in c.collect(0)] == [0, 1]
    assert [(a.tick, a.finger) for a in c.collect(1)] == [(1, 0), (1, 1)]
    assert len(inbox.rejected) == 3


def test_collector_needs_only_the_senders_of_missing_messages():
    """A finished participant that left after sending its message does not fail the wait."""
    inbox = FakeInbox([_msg(0, 0), _msg(0, 1)])
    seen = []
    get = inbox.get
    inbox.get = lambda: (seen.append(inbox.waiting_for), get())[1]
    c = TickCollector(inbox, range(2), source_of={0: "foc0", 1: "foc1"})
    c.collect(0)
    assert seen == [frozenset({"foc0", "foc1"}), frozenset({"foc1"})]
    assert inbox.waiting_for is None


def test_a_hot_winding_derates_the_current_limit():
    """Sustained limit current heats the windings; past derate_start_c the limit falls."""
    from dataclasses import replace

    # a motor that cannot shed the limit current's heat (20 K/W), 0.4 s time constant
    motor = replace(P.motor, thermal_resistance_k_per_w=20.0, thermal_capacitance_j_per_k=0.02)
    board = FocBoard(replace(P, motor=motor), 0)
    board.read_encoders((0.0, 0.0), DT)
    board.command((LIMIT, 0.0))
    temps, derated = [], False
    for k in range(3000):
        board.run_tick((0.0, 0.0), (0.0, 0.0), DT)
        r = board.reading(k, k)
        temps.append(r.winding_temp_c[0])
        derated |= bool(r.status & m.Status.DERATED)
    assert temps[0] < temps[-1] and r.winding_temp_c[1] == pytest.approx(motor.ambient_c, abs=0.1)
    assert derated
    # equilibrium between derate_start_c and max_winding_c, current well below the limit
    assert motor.derate_start_c < temps[-1] < motor.max_winding_c
    assert abs(board.drives[0].i_q_a) < 0.9 * P.motor.current_limit_a


def test_collector_waits_longer_only_for_the_first_message():
    inbox = FakeInbox([_msg(0, 0), _msg(1, 0), _msg(2, 0)])
    c = TickCollector(inbox, (0,), first_timeout_s=40.0)
    for k in range(3):
        c.collect(k)
    assert inbox.timeouts == [40.0, None, None]
    assert inbox.timeout_s == 10.0  # back to the per-message timeout


def test_a_late_first_step_keeps_the_task_on_the_sessions_timeline():
    """A coordinator first stepping 315 ms late (realtime on a loaded machine, measured)
    begins the scenario's task at its first step's session time: its phases change on the
    ticks the judge measures on (palm_regrasp's push0 at 0.4 s), not 315 ms later; a task
    set afterwards begins where it is set."""
    from qddhand.scenarios.loader import load_scenario

    sc = load_scenario("palm_regrasp")
    boards = [FocBoard(P, f) for f in range(2)]
    for b in boards:
        b.read_encoders((-0.3763, 2.0098), DT)

    def phases(first_step_s, ticks):
        c = Coordinator(P, sc.task, DT, first_step_s=first_step_s)
        return [c.step(k, encoder_readings(boards, k)).state.phase for k in ticks][1:]

    first = sc.impedance_period_s
    assert phases(first, (320, 405)) == phases(first, (5, 405)) == ["push0"]
    assert phases(None, (320, 405)) == ["approach"]  # without: 315 ms behind the judge
