"""Every task kind, built from its packaged scenario's [task] table and driven with synthetic
encoder estimates through its phases: targets, gains and phase changes as documented."""

from __future__ import annotations

import numpy as np
import pytest
from pytest import approx

from qddhand.hand_model.errors import TableError
from qddhand.scenarios.loader import list_scenarios, load_scenario
from qddhand.scenarios.schedules import palm_regrasp_schedule, press_sweep_schedule
from qddhand.services.coordinator.impedance import FingerEstimate
from qddhand.services.coordinator.tasks import TASKS, make_task

START = ((-0.03, -0.1), (0.03, -0.1))  # fingertips (hand frame, m) when a task begins
THETA = ((0.2, 0.6), (0.2, 0.6))  # joint angles (rad) when a task begins


def est(x=START, theta=THETA) -> list[FingerEstimate]:
    zero = np.zeros(2)
    return [
        FingerEstimate(np.array(th), zero, np.array(xf), zero, np.eye(2))
        for xf, th in zip(x, theta, strict=True)
    ]


def mid(a, b) -> tuple[float, float]:
    return ((a[0] + b[0]) / 2, (a[1] + b[1]) / 2)


def task_of(scenario: str):
    """The task of a packaged scenario, begun at t = 0 s at START / THETA."""
    task = make_task(load_scenario(scenario).task, 2)
    task.begin(0.0, est())
    return task


def test_every_kind_has_a_scenario_and_a_test_here() -> None:
    kinds = {load_scenario(n).task["kind"] for n, _ in list_scenarios()}
    assert kinds == set(TASKS)
    assert {f"test_{k}" for k in TASKS} <= set(globals())


def test_hold() -> None:
    """hold.toml: ramp_s 0.2 to x_d_m; at t_s 1.0 finger 0 steps to (-0.0204, -0.0989)."""
    task = task_of("hold")
    x_d = ((-0.0104, -0.0989), (0.0104, -0.0989))
    g = task.goals(0.1, est())  # half-way in time is half-way along a smoothstep
    assert task.phase == "ramp"
    assert [x.target for x in g] == [approx(mid(START[f], x_d[f])) for f in (0, 1)]
    assert [(x.space, x.k, x.b) for x in g] == [("cartesian", (300.0, 300.0), (4.0, 4.0))] * 2
    g = task.goals(0.2, est())
    assert task.phase == "hold" and [x.target for x in g] == [approx(t) for t in x_d]
    g = task.goals(1.0, est())
    assert task.phase == "step"
    assert g[0].target == (-0.0204, -0.0989) and g[1].target == approx(x_d[1])


def test_press() -> None:
    """press.toml: finger 0 to x_d_m over ramp_s 1.0 with k (100, 100), b (3, 2); finger 1
    holds its start with the default hold gains."""
    task = task_of("press")
    g = task.goals(0.5, est())
    assert task.phase == "approach"
    assert g[0].target == approx(mid(START[0], (-0.0039, -0.105)))
    assert (g[0].k, g[0].b) == ((100.0, 100.0), (3.0, 2.0))
    assert (g[1].target, g[1].k, g[1].b) == (START[1], (100.0, 100.0), (3.0, 3.0))
    g = task.goals(1.0, est())
    assert task.phase == "press" and g[0].target == approx((-0.0039, -0.105))


def test_press_sweep() -> None:
    """press_sweep.toml: approach ramp_s 0.5 to (x_d, y_d[0]); stage i from 0.5 + 0.3 i s,
    entered by a 0.05 s smooth step."""
    spec = load_scenario("press_sweep").task
    ys = spec["y_d_m"]
    task = task_of("press_sweep")
    assert task.schedule == press_sweep_schedule(spec)
    assert task.schedule[:2] == [(0.5, 0.8, ys[0]), (0.8, approx(1.1), ys[1])]
    g = task.goals(0.25, est())
    assert task.phase == "approach" and g[0].target == approx(mid(START[0], (-0.0039, ys[0])))
    assert task.goals(0.5, est())[0].target == (-0.0039, ys[0]) and task.phase == "stage0"
    assert task.goals(0.825, est())[0].target == approx((-0.0039, (ys[0] + ys[1]) / 2))
    assert task.phase == "stage1"
    assert task.goals(0.85, est())[0].target == approx((-0.0039, ys[1]))
    assert task.goals(3.3, est())[1].target == START[1]  # the last stage starts at 3.2 s
    assert task.phase == f"stage{len(ys) - 1}"


def test_trajectory() -> None:
    """form_closure_box.toml (joint space): linear from the start posture to the waypoints
    at 0.2 (close), 0.5 (lock) and 0.7 s (hold), with k (0.45, 0.15), b (0.01, 0.01)."""
    task = task_of("form_closure_box")
    g = task.goals(0.1, est())
    assert task.phase == "approach"
    assert [x.target for x in g] == [approx(mid(THETA[f], (-0.5, 0.3))) for f in (0, 1)]
    assert [(x.space, x.k, x.b) for x in g] == [("joint", (0.45, 0.15), (0.01, 0.01))] * 2
    g = task.goals(0.35, est())
    assert task.phase == "close" and g[0].target == approx((0.25, 0.15))
    g = task.goals(1.0, est())
    assert task.phase == "hold" and g[1].target == approx((1.0, 0.4))


def test_smack_snatch() -> None:
    """smack_snatch.toml: free (k 0, b 1) at the start pose until a tip rises 5 mm, then a
    0.15 s close to (grasp_x_m, y at the trigger + 12 mm) with k 200, b 3."""
    task = task_of("smack_snatch")
    g = task.goals(0.1, est(((-0.03, -0.096), START[1])))  # 4 mm up: not yet
    assert task.phase == "free"
    assert [(x.target, x.k, x.b) for x in g] == [(START[f], (0.0, 0.0), (1.0, 1.0)) for f in (0, 1)]
    hit = ((-0.03, -0.095), START[1])
    g = task.goals(0.2, est(hit))
    assert task.phase == "close" and g[0].target == approx(hit[0])
    assert (g[0].k, g[0].b) == ((200.0, 200.0), (3.0, 3.0))
    g = task.goals(0.35, est())
    assert task.phase == "hold"
    assert [x.target for x in g] == [approx((0.0, -0.095 + 0.012)), approx((0.0, -0.1 + 0.012))]


def test_coin_pick() -> None:
    """coin_pick.toml: close until both tips lag 3 mm (then x_d holds the normal force), slide
    toward the palm until finger 0 rises 1.5 mm past its contact (the edge), hold 0.1 s,
    pinch until finger 0 lags again, lift (0.010, 0.015) m over 0.3 s, done."""
    task = task_of("coin_pick")
    x = [list(p) for p in START]
    dt = 0.005
    phases = {}
    for i in range(1, 400):
        t = i * dt
        if task.phase == "slide" and t - phases["slide"] > 0.1:
            x[0][0] = START[0][0] + 0.002  # finger 0 passed the edge: it rises
        g = task.goals(t, est(x))
        phases.setdefault(task.phase, t)
        if task.phase == "slide" and phases["slide"] == t:
            # contact at x; x_d is normal_force_n / k_x past it, toward the other finger
            assert g[0].target[0] == approx(START[0][0] + 0.8 / 300)
            assert g[1].target[0] == approx(START[1][0] - 1.0 / 300)
    assert list(phases) == ["approach", "slide", "hold", "pinch", "lift", "done"]
    assert phases["slide"] == approx(0.065)  # the 3 mm lag at 0.05 m/s (and one step)
    assert phases["pinch"] - phases["hold"] == approx(0.1, abs=dt)
    assert phases["done"] - phases["lift"] == approx(0.3, abs=dt)
    g = task.goals(10.0, est(x))
    lifted = task.lift_from
    assert [x.target for x in g] == [
        approx((lifted[f][0] + 0.010, lifted[f][1] + 0.015)) for f in (0, 1)
    ]
    assert lifted[0][0] == approx(x[0][0] + 1.5 / 300)  # the pinch force, both fingers
    assert lifted[1][0] == approx(x[1][0] - 1.5 / 300)


def test_palm_regrasp() -> None:
    """palm_regrasp.toml: to rest_x_d_m by 0.2 s; from 0.4 s, 5 times: push 0.3 s (y_d up
    22 mm, k_x halved), return 0.15 s (full k_x), rest 0.3 s."""
    spec = load_scenario("palm_regrasp").task
    rest = ((-0.010, -0.048), (0.010, -0.048))
    task = task_of("palm_regrasp")
    schedule = palm_regrasp_schedule(spec)
    assert len(schedule) == 5 and schedule[0] == approx((0.4, 0.7, 0.85, 1.15))
    assert schedule[1][0] == approx(1.15)
    g = task.goals(0.3, est())
    assert task.phase == "settle" and [x.target for x in g] == [approx(r) for r in rest]
    g = task.goals(0.55, est())
    assert task.phase == "push0" and g[0].k == (200.0, 300.0)
    assert g[0].target == approx((-0.010, -0.048 + 0.011))
    g = task.goals(0.7, est())
    assert task.phase == "return0" and g[0].k == (400.0, 300.0)
    assert g[1].target == approx((0.010, -0.048 + 0.022))
    g = task.goals(1.0, est())
    assert task.phase == "rest0" and g[0].target == approx(rest[0])
    assert (task.goals(1.2, est()), task.phase)[1] == "push1"
    task.goals(4.0, est())
    assert task.phase == "rest4"


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ({"kind": "squeeze"}, "task.kind must be one of hold, press, press_sweep"),
        ({"kind": "press", "x_d_m": [0, 0], "ramp_s": [1]}, r"task\.ramp_s must be a number"),
        ({"kind": "press", "x_d_m": [0, 0], "ramp_s": -1}, r"task\.ramp_s must be >= 0"),
        ({"kind": "press"}, r"task\.x_d_m is required"),
        ({"kind": "press", "x_d_m": [0, 0], "finger": 2}, r"task\.finger must be <= 1"),
        ({"kind": "press", "x_d_m": [0, 0], "space": "joint"}, r"task\.space must be one of"),
        ({"kind": "hold", "k_n_m": ["a", 1]}, r"task\.k_n_m\[0\] must be a number"),
        ({"kind": "hold", "k_n_m": [1e400, 1]}, r"task\.k_n_m\[0\] must be finite"),
        ({"kind": "hold", "b_ns_m": [[1, 1], [1, -1]]}, r"task\.b_ns_m\[1\]\[1\] must be >= 0"),
        ({"kind": "hold", "gravity_comp": 0}, r"task\.gravity_comp must be true or false"),
        ({"kind": "hold", "steps": [{"t_s": 1}]}, r"task\.steps\[0\]\.finger is required"),
        ({"kind": "hold", "kk": 1}, r"task\.kk is not a known key"),
        (
            {"kind": "trajectory", "waypoints": [{"t_s": 1, "x_d_m": [0, 0]}] * 2},
            r"task\.waypoints\[1\]\.t_s must increase",
        ),
        ({"kind": "trajectory", "waypoints": []}, r"task\.waypoints must be a non-empty"),
        ({"kind": "smack_snatch", "trigger_m": 0}, r"task\.trigger_m must be > 0"),
        ({"kind": "coin_pick", "lift_m": [0.01]}, r"task\.lift_m must be an array of 2"),
    ],
)
def test_invalid_parameters_are_named(spec: dict, message: str) -> None:
    with pytest.raises(TableError, match=message):
        make_task(spec, 2)


def test_palm_regrasp_parameters_are_named() -> None:
    spec = dict(load_scenario("palm_regrasp").task)
    for key, value, message in [
        ("first_push_s", 0.1, r"task\.first_push_s must be after task\.ramp_s"),
        ("repeats", 0, r"task\.repeats must be >= 1"),
        ("push_k_x_scale", 1.5, r"task\.push_k_x_scale must be <= 1"),
        ("push_s", "long", r"task\.push_s must be a number"),
        ("waypoints", [], r"task\.waypoints are generated"),
    ]:
        with pytest.raises(TableError, match=message):
            make_task({**spec, key: value}, 2)


def test_integer_parameters_take_whole_numbers_from_a_control_request() -> None:
    """A control request's parameters are all numbers: finger 1.0 is finger 1."""
    assert make_task({"kind": "press", "x_d_m": [0, 0], "finger": 1.0}, 2).finger == 1
    with pytest.raises(TableError, match=r"task\.finger must be an integer \(got 0\.5\)"):
        make_task({"kind": "press", "x_d_m": [0, 0], "finger": 0.5}, 2)
