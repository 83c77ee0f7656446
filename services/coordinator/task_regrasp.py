"""Regrasp by palm push (DESIGN.md section 5, experiment 6; the paper's Fig. push).

Task kind ``palm_regrasp``, Cartesian impedance, time-scheduled (no decision needs
feedback): the approach ramp (``ramp_s``) takes the fingertips to ``rest_x_d_m``, where the
object rests between them; from ``first_push_s`` (task time) on, ``repeats`` times:

- ``push<i>`` (``push_s``): y_d of both tips rises by ``push_dy_m`` toward the palm with k_X
  scaled by ``push_k_x_scale`` (0.5 in the paper: less grip, so less friction to slide);
  the tips carry the object to the palm, which stops it, and slide on along it;
- ``return<i>`` (``return_s``): full k_X, y_d back down to the rest pose;
- ``rest<i>`` (``rest_s``): the targets stay; gravity settles the object back.

A :class:`TrajectoryTask` whose waypoints are generated from these parameters;
:func:`palm_regrasp_schedule` gives the judge the same timing.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from services.coordinator.task_experiments import TrajectoryTask
from services.coordinator.tasks import DEFAULT_GAINS, per_finger

PARAMS = frozenset(
    {"rest_x_d_m", "first_push_s", "repeats", "push_dy_m", "push_s", "return_s", "rest_s"}
    | {"push_k_x_scale"}
)


def palm_regrasp_schedule(spec: Mapping[str, Any]) -> list[tuple[float, float, float, float]]:
    """(push_start_s, return_start_s, rest_start_s, rest_end_s) of every repeat, task time."""
    push, ret, rest = (float(spec[k]) for k in ("push_s", "return_s", "rest_s"))
    t = float(spec["first_push_s"])
    out = []
    for _ in range(int(spec.get("repeats", 5))):
        out.append((t, t + push, t + push + ret, t + push + ret + rest))
        t += push + ret + rest
    return out


def palm_regrasp_waypoints(spec: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The trajectory waypoints of a palm_regrasp task table."""
    rest = per_finger(spec["rest_x_d_m"], "rest_x_d_m")
    k = per_finger(spec.get("k_n_m", DEFAULT_GAINS["cartesian"][0]), "k_n_m")
    scale = float(spec.get("push_k_x_scale", 0.5))
    soft = [(kx * scale, ky) for kx, ky in k]
    dy = float(spec["push_dy_m"])
    pushed = [(x, y + dy) for x, y in rest]
    wps: list[dict[str, Any]] = [
        {"t_s": float(spec.get("ramp_s", 0.5)), "x_d_m": rest, "phase": "settle"}
    ]
    for i, (a, b, c, _) in enumerate(palm_regrasp_schedule(spec)):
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

    def __init__(self, spec: Mapping[str, Any]) -> None:
        if "waypoints" in spec:
            raise ValueError("task palm_regrasp: waypoints are generated, not given")
        try:
            waypoints = palm_regrasp_waypoints(spec)
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"task palm_regrasp: missing or invalid {e}") from None
        if len(waypoints) < 2 or waypoints[1]["t_s"] <= waypoints[0]["t_s"]:
            raise ValueError("task palm_regrasp: repeats >= 1 and first_push_s after ramp_s")
        if not 0.0 <= float(spec.get("push_k_x_scale", 0.5)) <= 1.0:
            raise ValueError("task palm_regrasp: push_k_x_scale must be in [0, 1]")
        super().__init__(
            {k: v for k, v in spec.items() if k not in PARAMS} | {"waypoints": waypoints}
        )
