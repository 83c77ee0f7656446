"""The finger count comes from the hand: the board and coordinator nodes of a three-finger
hand (built here), per-finger task parameters, ``--finger`` checked against the hand, and a
node refusing (and counting) messages of another finger count on a real Zenoh bus."""

from __future__ import annotations

import dataclasses
import time

import pytest
from helpers import (
    RecordingBus,
    board_reading,
    node_context,
    node_tick,
    standalone_router,
    wait_for,
)

from qddhand import cli
from qddhand.hand_model.errors import TableError
from qddhand.hand_model.params import DEFAULT_PARAMS as P
from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError
from qddhand.scenarios.loader import load_scenario
from qddhand.services.coordinator.controller import Coordinator
from qddhand.services.coordinator.service import CoordinatorNode
from qddhand.services.coordinator.tasks import make_task
from qddhand.services.foc.board import FocBoard
from qddhand.services.foc.service import BoardNode, prepare, rotor_input
from qddhand.services.shell.bus import Bus
from qddhand.services.shell.config import resolve
from qddhand.services.shell.context import NodeContext
from qddhand.services.shell.drivers import Driver
from qddhand.services.shell.log import service_log
from qddhand.services.shell.topology import service_graph
from qddhand.status import StackView, hand_services

SCENARIO = load_scenario("press")
#: Three fingers: the paper's two and a copy of finger 0 turned 120 degrees about the palm.
P3 = dataclasses.replace(P, fingers=(*P.fingers, dataclasses.replace(P.fingers[0], yaw_rad=2.0944)))


def _rotor(n: int, t_ns: int = 1_000_000_000) -> m.RotorState:
    rows = tuple((0.1 * f, -0.2 * f) for f in range(n))
    return m.RotorState(tick=0, t_ns=t_ns, angle_rad=rows, velocity_rad_s=((0.0, 0.0),) * n)


def test_the_three_finger_hand_has_three_fingers():
    assert P3.n_fingers == 3 and P.n_fingers == 2


def test_a_board_of_the_third_finger_reads_its_row_of_the_rotor_state():
    bus = RecordingBus("foc2", finger=2)
    board = FocBoard(P3, 2)
    node = BoardNode(node_context(bus, SCENARIO, P3), board, watchdog_s=None)
    (rotor, command) = node.inputs
    assert rotor.n_fingers == 3 and command.fingers == (2,)
    latest = {"rotor": [_rotor(3)], "command": [None]}
    node.step(node_tick(node, 0, 1.0, {"command": []}, latest))
    (reading,) = bus.pubs[keys.encoder("hn", 2)].sent
    assert reading.finger == 2
    # 0.2 rad and -0.4 rad of rotor angle, quantised by the encoders
    expect = FocBoard(P, 0)
    expect.read_encoders((0.2, -0.4), 1e-3)
    assert reading.counts == tuple(expect.counts)


def test_a_rotor_state_of_another_finger_count_is_refused():
    bus = RecordingBus("foc0", finger=0)
    two, three = (rotor_input(node_context(bus, SCENARIO, p)) for p in (P, P3))
    for n in (1, 3, 4):
        with pytest.raises(ProtoError, match=rf"RotorState\.angle_rad: .*\(2\) \(got {n}\)"):
            two.decode(_rotor(n).encode())
    assert two.decode(_rotor(2).encode()) == _rotor(2)
    assert three.decode(_rotor(3).encode()) == _rotor(3)


def _coordinator(task: dict) -> tuple[CoordinatorNode, RecordingBus]:
    bus = RecordingBus("coordinator")
    ctl = Coordinator(P3, task, SCENARIO.dt_s)
    node = CoordinatorNode(node_context(bus, SCENARIO, P3), ctl, 0.1)
    return node, bus


def test_the_coordinator_of_a_three_finger_hand_commands_three_boards():
    node, bus = _coordinator({**SCENARIO.task, "finger": 2})
    (encoder,) = node.inputs
    assert encoder.fingers == (0, 1, 2)
    assert list(encoder.sources.values()) == ["foc0", "foc1", "foc2"]
    readings = [board_reading(f, 1_000_000_000) for f in range(3)]
    for k in (0, 5):
        tick = node_tick(node, k, 1.0 + k * 1e-3, {"encoder": readings}, {"encoder": readings})
        assert node.step(tick) == "running"
    for f in range(3):
        (first, second) = bus.pubs[keys.command("hn", f)].sent
        assert first.finger == f and first.arm and not second.arm
    (state, _) = bus.pubs[keys.state("hn")].sent
    assert m.CoordinatorState.decode(state.encode(), n_fingers=3) == state
    assert state.space == ("cartesian",) * 3
    # finger 2 presses; fingers 0 and 1 hold their start poses with the hold gains
    hold_k = tuple(SCENARIO.task.get("hold_k_n_m", (100.0, 100.0)))
    assert state.k[0] == state.k[1] == hold_k and state.x_d_m[0] == state.x_m[0]
    assert state.k[2] == tuple(SCENARIO.task["k_n_m"])
    # a finger the hand does not have is refused
    reply = node.ctl.request(
        5, m.ControlRequest(tick=0, t_ns=0, op="set_gains", task="", finger=3, params={})
    )
    assert not reply.accepted and "no finger 3 (this hand has 3)" in reply.reason
    assert node.ctl.request(
        5, m.ControlRequest(tick=0, t_ns=0, op="set_gains", task="", finger=2, params={"k_x": 1})
    ).accepted


def test_per_finger_task_parameters_follow_the_finger_count():
    three = [[-0.01, -0.1], [0.01, -0.1], [0.0, -0.09]]
    task = make_task({"kind": "hold", "x_d_m": three, "k_n_m": [50, 60]}, 3)
    assert task.fixed_targets == [tuple(p) for p in three] and task.k == [(50.0, 60.0)] * 3
    with pytest.raises(TableError, match=r"task\.x_d_m must be .* 2 for this hand \(got 3\)"):
        make_task({"kind": "hold", "x_d_m": three}, 2)
    with pytest.raises(TableError, match=r"task\.finger must be <= 1"):
        make_task({"kind": "press", "x_d_m": [0, 0], "finger": 2}, 2)
    assert make_task({"kind": "press", "x_d_m": [0, 0], "finger": 2}, 3).finger == 2
    steps = [{"t_s": 1.0, "finger": 2, "x_d_m": [0.0, -0.1]}]
    with pytest.raises(TableError, match=r"task\.steps\[0\]\.finger must be <= 1"):
        make_task({"kind": "hold", "steps": steps}, 2)
    assert make_task({"kind": "smack_snatch"}, 3).grasp_x == (0.0, 0.0, 0.0)
    with pytest.raises(TableError, match="coin_pick needs a hand of 2 fingers"):
        make_task(load_scenario("coin_pick").task, 3)
    one = make_task({"kind": "press", "x_d_m": [0, 0]}, 1)
    assert one.k == [(100.0, 100.0)] and one.fingers == range(1)


def test_foc_finger_beyond_the_hand_is_one_error_line(capsys):
    assert cli.main(["service", "foc", "--finger", "2"]) == 2
    _, err = capsys.readouterr()
    assert err.splitlines() == [
        "error: foc --finger 2: the hand (the paper's hand) has 2 fingers (--finger 0 to 1)"
    ]
    cfg = resolve("foc", env={"QDD_PARAMS": "three_finger"}, finger=2)
    assert callable(prepare(cfg))  # the three-finger hand has a finger 2


def test_a_node_counts_a_rotor_state_of_another_hand_rejected_on_a_real_bus(hand_id, tmp_path):
    """Through Zenoh: the board's inbox refuses a three-row rotor state (counted like any
    malformed message) and takes the two-row one."""
    with standalone_router(tmp_path / "router.log") as port:
        env = {"QDD_CONNECT": f"tcp/127.0.0.1:{port}", "QDD_HAND_ID": hand_id}
        cfg = resolve("foc", env=env, finger=0)
        log = service_log(cfg.name, "error")
        with Bus(cfg, log) as bus:
            ctx = NodeContext.of(bus, log, SCENARIO, P)
            node = BoardNode(ctx, FocBoard(P, 0), watchdog_s=None)
            box = Driver(bus, log, node, SCENARIO.dt_s, SCENARIO.n_ticks).boxes["rotor"]
            with bus.session.declare_publisher(keys.rotor(hand_id)) as pub:
                wait_for(lambda p=pub: p.matching_status.matching, 10, "the board's inbox")
                got = []
                pub.put(_rotor(3).encode())
                pub.put(_rotor(2).encode())
                deadline = time.monotonic() + 10
                while not got and time.monotonic() < deadline:
                    got = box.drain()
                    time.sleep(0.01)
            assert got == [_rotor(2)]
            assert bus.rejected == 1


def test_status_has_a_row_per_service_of_the_hand_before_they_answer():
    view = StackView(hand_services(service_graph("", (), 3)))
    view.alive.add("foc0")
    rows = {r.split()[0]: r.split()[1:3] for r in view.table().splitlines()[1:]}
    assert list(rows) == ["coordinator", "foc0", "foc1", "foc2", "physics"]
    assert rows["foc0"] == ["?", "yes"] and rows["foc2"] == ["?", "no"]
    assert hand_services(service_graph("", (), 2)) == ("physics", "foc0", "foc1", "coordinator")
