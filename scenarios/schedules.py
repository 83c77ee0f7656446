"""Schedules implied by a scenario's ``[task]`` table, in task time (s from the task's start).

The coordinator's task commands them and physics' judge measures against them: both read
them here, from the same table, so neither imports the other. Pure; a TableError names the
offending ``task.<key>``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from qddhand.hand_model.tables import array, entry, integer, number, require


def ramp_s(task: Mapping[str, Any]) -> float:
    """The approach ramp of any task table (``ramp_s``, default 0.5 s): the time its first
    target is reached, for the task that commands it and the judge that measures after it."""
    return entry(task, "task", "ramp_s", 0.5, minimum=0.0)


def press_sweep_schedule(task: Mapping[str, Any]) -> list[tuple[float, float, float]]:
    """(t_begin_s, t_end_s, y_d_m) of every stage of a ``press_sweep`` task table.

    Stage 0 is reached by the approach ramp (``ramp_s``) and held ``stage_s``; each further
    stage starts with a ``step_s`` smooth step from the previous y_d (``y_d_m``, m).
    """
    ramp = ramp_s(task)
    stage = entry(task, "task", "stage_s", 0.3, positive=True)
    require(task, ("y_d_m",), "task")
    ys = entry(task, "task", "y_d_m", check=array, of="numbers", non_empty=True)
    out = []
    for i, y in enumerate(ys):
        t0 = ramp + i * stage
        out.append((t0, t0 + stage, number(y, f"task.y_d_m[{i}]")))
    return out


def palm_regrasp_schedule(task: Mapping[str, Any]) -> list[tuple[float, float, float, float]]:
    """(push_start_s, return_start_s, rest_start_s, rest_end_s) of every repeat of a
    ``palm_regrasp`` task table: ``repeats`` times ``push_s``, ``return_s`` and ``rest_s``
    from ``first_push_s`` on."""
    require(task, ("first_push_s", "push_s", "return_s", "rest_s"), "task")
    push, ret, rest = (
        entry(task, "task", k, positive=True) for k in ("push_s", "return_s", "rest_s")
    )
    t = entry(task, "task", "first_push_s", minimum=0.0)
    repeats = entry(task, "task", "repeats", 5, integer, minimum=1, whole_floats=True)
    out = []
    for _ in range(repeats):
        out.append((t, t + push, t + push + ret, t + push + ret + rest))
        t += push + ret + rest
    return out
