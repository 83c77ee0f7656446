"""Task kind ``palm_regrasp``: regrasp by palm push (docs/design.md §5, experiment 6; the
paper's Fig. push).

Cartesian impedance, time-scheduled (no decision needs feedback): the approach ramp
(``ramp_s``) takes the fingertips to ``rest_x_d_m``, where the object rests between them;
from ``first_push_s`` (task time) on, ``repeats`` times:

- ``push<i>`` (``push_s``): y_d of both tips rises by ``push_dy_m`` toward the palm with k_X
  scaled by ``push_k_x_scale`` (0.5 in the paper: less grip, so less friction to slide);
  the tips carry the object to the palm, which stops it, and slide on along it;
- ``return<i>`` (``return_s``): full k_X, y_d back down to the rest pose;
- ``rest<i>`` (``rest_s``): the targets stay; gravity settles the object back.

A :class:`TrajectoryTask` whose waypoints are generated from these parameters; the judge
reads the same timing from :func:`qddhand.scenarios.schedules.palm_regrasp_schedule`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from qddhand.hand_model.errors import TableError
from qddhand.hand_model.tables import entry, require
from qddhand.scenarios.schedules import palm_regrasp_schedule, ramp_s
from qddhand.services.coordinator.tasks.base import DEFAULT_GAINS, per_finger
from qddhand.services.coordinator.tasks.trajectory import TrajectoryTask

PARAMS = frozenset(
    {"rest_x_d_m", "first_push_s", "repeats", "push_dy_m", "push_s", "return_s", "rest_s"}
    | {"push_k_x_scale"}
)


def palm_regrasp_waypoints(spec: Mapping[str, Any], n_fingers: int) -> list[dict[str, Any]]:
    """The trajectory waypoints of a palm_regrasp task table for an ``n_fingers`` hand."""
    require(spec, ("rest_x_d_m", "push_dy_m"), "task")
    rest = entry(spec, "task", "rest_x_d_m", check=per_finger, n_fingers=n_fingers)
    k0 = DEFAULT_GAINS["cartesian"][0]
    k = entry(spec, "task", "k_n_m", k0, per_finger, n_fingers=n_fingers, minimum=0.0)
    scale = entry(spec, "task", "push_k_x_scale", 0.5, minimum=0.0, maximum=1.0)
    soft = [(kx * scale, ky) for kx, ky in k]
    dy = entry(spec, "task", "push_dy_m")
    pushed = [(x, y + dy) for x, y in rest]
    ramp = ramp_s(spec)
    schedule = palm_regrasp_schedule(spec)
    if schedule[0][0] <= ramp:
        raise TableError(
            f"task.first_push_s must be after task.ramp_s (got {schedule[0][0]} <= {ramp})"
        )
    wps: list[dict[str, Any]] = [{"t_s": ramp, "x_d_m": rest, "phase": "settle"}]
    for i, (a, b, c, _) in enumerate(schedule):
        wps += [
            {"t_s": a, "x_d_m": rest, "k_n_m": soft, "phase": f"push{i}"},
            {"t_s": b, "x_d_m": pushed, "k_n_m": k, "phase": f"return{i}"},
            {"t_s": c, "x_d_m": rest, "phase": f"rest{i}"},
        ]
    return wps


class PalmRegraspTask(TrajectoryTask):
    name = "palm_regrasp"
    SPACES = ("cartesian",)
    KNOWN = TrajectoryTask.KNOWN | PARAMS

    def __init__(self, spec: Mapping[str, Any], n_fingers: int) -> None:
        if "waypoints" in spec:
            raise TableError("task.waypoints are generated from the push parameters, not given")
        super().__init__(
            {k: v for k, v in spec.items() if k not in PARAMS}
            | {"waypoints": palm_regrasp_waypoints(spec, n_fingers)},
            n_fingers,
        )
