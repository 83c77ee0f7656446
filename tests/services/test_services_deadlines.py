"""A run's deadline report from health messages (services.shell.deadlines) — pure code."""

from __future__ import annotations

from helpers import health_msg

from qddhand.services.shell import deadlines as d


def test_each_loop_takes_its_most_steps_misses_and_worst_period_in_any_order():
    loops = [  # service, sent, misses, worst period (µs)
        ("foc0", {"finger/0/encoder": 900, "event/foc0": 1}, 9, 3000.0),
        ("foc0", {"finger/0/encoder": 400}, 2, 7000.0),  # an earlier message, arriving late
        ("physics", {"rotor": 1000, "truth": 1000}, 0, 1400.0),
        ("coordinator", {"finger/0/command": 200}, 1, 9000.0),
    ]
    msgs = [
        *(
            health_msg(service=s, sent=sent, deadline_misses=n, period_max_us=worst)
            for s, sent, n, worst in loops
        ),
        health_msg(service="recorder", sent={"recorded": 50000}),  # no deadline
        health_msg(service="router", sent={}),
    ]
    out = d.tally(msgs)
    assert [o.service for o in out] == ["physics", "foc0", "coordinator"]
    phys, foc, coord = out
    assert (foc.steps, foc.misses, foc.worst_period_us) == (900, 9, 7000.0)
    assert foc.missed == 0.01
    assert (phys.steps, phys.missed) == (1000, 0.0)
    assert coord.missed == 0.005
    lines = d.describe(out)
    assert lines[1].split()[:2] == ["foc0", "1.00"] and "of 900" in lines[1]
    assert "(9)" in lines[1] and "worst period 7.0 ms" in lines[1]


def test_the_hint_names_the_loops_over_half_a_percent_only():
    ok = d.LoopOutcome("physics", 1000, 5, 2000.0)  # 0.5 %: at the line, not over it
    late = d.LoopOutcome("foc1", 1000, 6, 9000.0)
    assert d.hint([ok]) == ""
    tip = d.hint([ok, late])
    assert tip.startswith("foc1 missed more than 0.5 %") and "at normal scheduling" in tip
    assert "CAP_SYS_NICE" in tip  # what to grant for the default FIFO
    tip = d.hint([ok, late], rt_priority=50)
    assert tip.startswith("foc1 missed more than 0.5 %") and "under SCHED_FIFO 50" in tip


def test_boards_sort_by_finger_and_a_loop_before_its_first_step_misses_nothing():
    msgs = [health_msg(service=f"foc{f}", sent={}) for f in (3, 2, 0)]
    msgs.append(health_msg(service="foc7", sent={}))  # no loop of the graph (4 fingers at most)
    out = d.tally(msgs)
    assert [o.service for o in out] == ["foc0", "foc2", "foc3"]
    assert all(o.steps == 0 and o.missed == 0.0 for o in out)
