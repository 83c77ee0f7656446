"""Realtime input statistics and freshness (services.shell.health), the status table's input
columns, and the coordinator restarting the scenario's own task — pure code, no Zenoh."""

from __future__ import annotations

import time
from types import SimpleNamespace

import pytest
from helpers import health_msg
from service_cores import DT, encoder_readings, hold_coordinator

from qddhand.hand_model.params import DEFAULT_PARAMS as P
from qddhand.proto import messages as m
from qddhand.scenarios.loader import load_scenario
from qddhand.services.coordinator.controller import Coordinator
from qddhand.services.foc.board import FocBoard
from qddhand.services.shell.health import InputStats, admit_input, percentiles_us
from qddhand.status import StackView

MS = 1_000_000


def test_percentiles_of_none_and_of_a_window():
    assert percentiles_us([]) == (0.0, 0.0, 0.0)
    p50, p99, pmax = percentiles_us([i * 1e-3 for i in range(1, 101)])  # 1..100 ms
    assert (p50, p99, pmax) == pytest.approx((51e3, 100e3, 100e3))


def test_input_ages_are_use_time_minus_stamp_over_a_sliding_window():
    s = InputStats(window=3)
    assert s.percentiles_us() == (0.0, 0.0, 0.0)
    for age_ms in (50, 1, 2, 3):  # the 50 ms one slides out of the window
        s.used(t_ns=1000 * MS, now_ns=(1000 + age_ms) * MS)
    assert s.percentiles_us() == pytest.approx((2e3, 3e3, 3e3))


def test_freshness_refuses_stale_duplicate_and_far_future_stamps_per_stream():
    s = InputStats(future_s=0.01)
    now = 5000 * MS
    assert s.admit("a", now - 2 * MS, now) == ""
    assert "stale" in s.admit("a", now - 3 * MS, now)  # older than the newest accepted
    assert "stale" in s.admit("a", now - 2 * MS, now)  # a duplicate (or a replay)
    assert s.admit("b", now - 3 * MS, now) == ""  # each stream has its own newest
    assert "future" in s.admit("a", now + 11 * MS, now)
    assert s.admit("a", now + 9 * MS, now) == ""  # within the slack
    assert s.refused == 3
    # a refused future stamp did not become the newest: the real stream goes on
    assert s.newest["a"] == now + 9 * MS


def test_admit_input_counts_a_refusal_as_rejected_on_the_bus():
    rejected = []
    bus = SimpleNamespace(reject=lambda key, err: rejected.append((key, str(err))))
    s = InputStats()
    now = time.monotonic_ns()
    cmd = m.TorqueCommand(tick=1, t_ns=now, finger=1, torque_nm=(0.0, 0.0), arm=False)
    assert admit_input(bus, s, "k", cmd, now, finger=1)
    assert not admit_input(bus, s, "k", cmd, now, finger=1)
    other = m.TorqueCommand(tick=1, t_ns=now, finger=0, torque_nm=(0.0, 0.0), arm=False)
    assert admit_input(bus, s, "k", other, now, finger=0)  # another finger: another stream
    assert [k for k, _ in rejected] == ["k"] and s.refused == 1


def test_status_table_shows_input_age_and_stale_refusals():
    view = StackView()
    view.health["foc0"] = (health_msg(), time.monotonic())
    view.alive.add("foc0")
    header, row = view.table().splitlines()
    assert all(n in header for n in ("IN P99 ms", "IN MAX ms", "STALE", "CPU %"))
    fields = row.split()
    assert fields[:3] == ["foc0", "running", "yes"]
    assert fields[10:14] == ["4.2", "12.3", "3", "29"]


def test_set_task_without_a_name_restarts_the_scenarios_own_task():
    boards = [FocBoard(P, f) for f in range(2)]
    for b in boards:
        b.read_encoders((0.5, 0.6), DT)
    c = hold_coordinator(k_n_m=[200.0, 300.0])
    c.step(0, encoder_readings(boards, 0))
    c.halt(5, "foc0 vanished")
    assert c.step(5, encoder_readings(boards, 5)).state.phase == "stopped"
    req = m.ControlRequest(tick=0, t_ns=0, op="set_task", task="", finger=-1, params={})
    assert c.request(10, req).accepted
    out = c.step(10, encoder_readings(boards, 10))
    assert out.state.task == "hold" and out.state.phase != "stopped"
    assert all(cmd.arm for cmd in out.commands)  # the boards' watchdogs are re-armed
    assert out.state.k[0] == (200.0, 300.0)  # the scenario's gains, not the defaults
    assert [e.kind for e in out.events] == [m.EventKind.CONTROL, m.EventKind.TASK_START]


def test_set_target_moves_one_fingertip_target_by_the_ramp_and_refuses_bad_ones():
    """The ROS 2 bridge's path (recorder.ros2_bridge): a Cartesian hold task's fingertip
    target, live; the other finger keeps its own; the wrong finger, parameters, a point out
    of reach and a task that is not a hold are refused with the reason."""
    boards = [FocBoard(P, f) for f in range(2)]
    for b in boards:
        b.read_encoders((0.5, 0.6), DT)
    c = hold_coordinator(ramp_s=0.1)
    for k in range(0, 200, 5):
        out = c.step(k, encoder_readings(boards, k))
    assert out.state.x_d_m == ((-0.0104, -0.0989), (0.0104, -0.0989))

    def target(finger=0, **params):
        req = m.ControlRequest(
            tick=0, t_ns=0, op="set_target", task="", finger=finger, params=params
        )
        return c.request(200, req)

    assert target(x_m=-0.02, y_m=-0.09).accepted
    mid = c.step(250, encoder_readings(boards, 250)).state.x_d_m[0]
    assert -0.02 < mid[0] < -0.0104 and -0.0989 < mid[1] < -0.09
    for k in range(255, 400, 5):
        out = c.step(k, encoder_readings(boards, k))
    assert out.state.x_d_m == ((-0.02, -0.09), (0.0104, -0.0989))
    assert "finger" in target(finger=-1, x_m=0.0, y_m=-0.09).reason
    assert "x_m and y_m" in target(x_m=0.0).reason
    assert "reach" in target(x_m=0.0, y_m=-0.5).reason
    press = Coordinator(P, load_scenario("press").task, DT)
    req = m.ControlRequest(
        tick=0, t_ns=0, op="set_target", finger=0, task="", params={"x_m": 0.0, "y_m": -0.09}
    )
    assert "set_task hold" in press.request(0, req).reason
