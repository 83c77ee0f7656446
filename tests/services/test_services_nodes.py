"""The service nodes (services/*/service.py) stepped by hand with synthetic ticks: the logic
both drivers run, without Zenoh (a recording stand-in for the bus's publishers)."""

from __future__ import annotations

import pytest
from helpers import RecordingBus, board_reading, node_context, node_tick

from qddhand.hand_model.params import DEFAULT_PARAMS as P
from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.scenarios.loader import load_scenario
from qddhand.services.coordinator.controller import Coordinator
from qddhand.services.coordinator.service import CoordinatorNode
from qddhand.services.foc.board import FocBoard
from qddhand.services.foc.service import BoardNode
from qddhand.services.shell.node import Input
from qddhand.services.shell.pacer import ScheduledClock, spin_s

MS = 1_000_000
SCENARIO = load_scenario("press")


def _rotor(k: int, t_s: float) -> m.RotorState:
    return m.RotorState(
        tick=k, t_ns=round(t_s * 1e9), angle_rad=((0.0, 0.0),) * 2, velocity_rad_s=((0.0, 0.0),) * 2
    )


def _command(t_s: float, arm: bool = False) -> m.TorqueCommand:
    return m.TorqueCommand(tick=0, t_ns=round(t_s * 1e9), finger=0, torque_nm=(0.05, 0.0), arm=arm)


def test_the_scheduled_clock_skips_the_gaps_in_which_the_loop_did_not_run():
    c = ScheduledClock(max_gap_s=0.005)
    assert [c.advance(t) for t in (10.0, 10.001, 10.002)] == pytest.approx([0, 0.001, 0.002])
    assert c.advance(10.102) == pytest.approx(0.007)  # a 100 ms stall counts 5 ms
    assert c.advance(10.103) == pytest.approx(0.008)


def test_inputs_say_which_tick_a_lockstep_step_needs():
    cmd = Input("command", "k", m.TorqueCommand, (0,), lag=1, every=5)
    assert [cmd.tick_needed(k) for k in range(8)] == [None, 0, None, None, None, None, 5, None]
    assert [Input("rotor", "k", m.RotorState, (0,)).tick_needed(k) for k in (0, 3)] == [0, 3]


def test_board_watchdog_latches_zero_torque_until_an_armed_command():
    bus = RecordingBus("foc0", finger=0)
    board = FocBoard(P, 0)
    node = BoardNode(node_context(bus, SCENARIO, P), board, watchdog_s=0.05)
    events = bus.pubs[keys.event("hn", "foc0")].sent
    encoder = bus.pubs[keys.encoder("hn", 0)].sent

    def step(t_s: float, commands=()):
        latest = {"rotor": [_rotor(0, t_s)], "command": [None]}
        node.step(node_tick(node, round(t_s * 1e3), t_s, {"command": list(commands)}, latest))

    step(1.000, [_command(1.000, arm=True)])
    assert board.torque_cmd == (0.05, 0.0)
    step(1.040)  # 40 ms without a command: still within the 50 ms watchdog
    assert not node.tripped and not events
    step(1.060)  # 60 ms: trips, zero torque, one event
    assert node.tripped and board.torque_cmd == (0.0, 0.0)
    assert [e.kind for e in events] == [m.EventKind.WATCHDOG]
    step(1.061, [_command(1.061)])  # not armed: the fault stays latched
    assert board.torque_cmd == (0.0, 0.0)
    assert encoder[-1].status & m.Status.WATCHDOG
    step(1.062, [_command(1.062, arm=True)])  # the coordinator re-arms
    assert not node.tripped and board.torque_cmd == (0.05, 0.0)
    assert [e.kind for e in events] == [m.EventKind.WATCHDOG, m.EventKind.REARMED]


def test_board_without_a_watchdog_never_trips_lockstep():
    bus = RecordingBus("foc0", finger=0)
    node = BoardNode(node_context(bus, SCENARIO, P), FocBoard(P, 0), watchdog_s=None)
    for t_s in (0.0, 10.0):  # a 10 s gap between commands (a slow machine in lockstep)
        latest = {"rotor": [_rotor(0, t_s)], "command": [None]}
        node.step(node_tick(node, 0, t_s, {"command": [_command(t_s)] if t_s == 0 else []}, latest))
    assert not node.tripped


def test_board_waits_for_the_first_rotor_state_and_ends_with_the_session():
    bus = RecordingBus("foc0", finger=0)
    node = BoardNode(node_context(bus, SCENARIO, P), FocBoard(P, 0), watchdog_s=0.05)
    latest = {"rotor": [None], "command": [None]}
    assert node.step(node_tick(node, 0, 1.0, {"command": []}, latest)) == "running"
    assert node.step(node_tick(node, 1, 1.001, {}, latest, ending="physics ended")) == "done"
    assert not bus.pubs[keys.encoder("hn", 0)].sent  # nothing without a rotor state


def _encoders(t_s: float) -> list[m.EncoderReading]:
    return [board_reading(f, round(t_s * 1e9)) for f in range(2)]


def _coordinator_node():
    bus = RecordingBus("coordinator")
    ctl = Coordinator(P, SCENARIO.task, SCENARIO.dt_s)
    node = CoordinatorNode(node_context(bus, SCENARIO, P), ctl, stale_s=0.1)
    return node, bus


def test_coordinator_stops_the_task_on_stale_readings_and_a_vanished_board():
    node, bus = _coordinator_node()
    events = bus.pubs[keys.event("hn", "coordinator")].sent
    cmds = bus.pubs[keys.command("hn", 0)].sent
    old = _encoders(1.0)
    assert node.step(node_tick(node, 0, 1.05, {}, {"encoder": old}, received_s=1.0)) == "running"
    assert not node.ctl.stopped
    # 200 ms of the loop's own running time without a new reading
    assert node.step(node_tick(node, 5, 1.2, {}, {"encoder": old}, received_s=1.0)) == "fault"
    assert node.ctl.stopped and cmds[-1].torque_nm == (0.0, 0.0)
    faults = [e.detail for e in events if e.kind == m.EventKind.FAULT]
    assert len(faults) == 1 and "foc0: no new reading for 200 ms" in faults[0]
    node2, bus2 = _coordinator_node()
    gone = node_tick(node2, 0, 1.0, {}, {"encoder": _encoders(1.0)}, lost=frozenset({"foc1"}))
    assert node2.step(gone) == "fault"
    details = [e.detail for e in bus2.pubs[keys.event("hn", "coordinator")].sent]
    assert any("foc1 vanished" in d for d in details)


def test_coordinator_ends_a_session_at_zero_torque_with_a_stop_event():
    node, bus = _coordinator_node()
    node.step(node_tick(node, 0, 1.0, {}, {"encoder": _encoders(1.0)}, ending="SIGTERM received"))
    assert all(bus.pubs[keys.command("hn", f)].sent[-1].torque_nm == (0.0, 0.0) for f in range(2))
    stops = [e for e in bus.pubs[keys.event("hn", "coordinator")].sent if e.kind == "stop"]
    assert len(stops) == 1 and "SIGTERM received" in stops[0].detail
    # before every finger has reported there is nothing to command, even at the end
    node2, bus2 = _coordinator_node()
    assert node2.step(node_tick(node2, 0, 1.0, {}, {"encoder": [None, None]})) == "running"
    assert not bus2.pubs[keys.command("hn", 0)].sent


def test_the_pacer_spins_only_with_a_core_to_spare_for_every_busy_loop():
    assert spin_s("auto", cpus=2) == 0.0  # this 2-core machine: a spin starves a loop
    assert spin_s("auto", cpus=8) == pytest.approx(150e-6)
    assert spin_s("40", cpus=2) == pytest.approx(40e-6)
