"""Task state machines: each turns time and encoder estimates into one goal per finger.

Tasks share the one impedance core (:mod:`services.coordinator.impedance`); they only decide
targets, gains and phases (:mod:`.base`). A scenario's ``[task]`` table names its ``kind``,
one of :data:`TASKS`; every other key is a parameter of that kind (see its module).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from hand_model.tables import choice
from services.coordinator.tasks.base import Task
from services.coordinator.tasks.coin_pick import CoinPickTask
from services.coordinator.tasks.hold import HoldTask
from services.coordinator.tasks.palm_regrasp import PalmRegraspTask
from services.coordinator.tasks.press import PressTask
from services.coordinator.tasks.press_sweep import PressSweepTask
from services.coordinator.tasks.smack_snatch import SmackSnatchTask
from services.coordinator.tasks.trajectory import TrajectoryTask

__all__ = ["TASKS", "Task", "make_task"]

TASKS: dict[str, type[Task]] = {
    cls.name: cls
    for cls in (
        HoldTask,
        PressTask,
        PressSweepTask,
        TrajectoryTask,
        SmackSnatchTask,
        CoinPickTask,
        PalmRegraspTask,
    )
}


def make_task(spec: Mapping[str, Any], n_fingers: int) -> Task:
    """The task of a ``[task]`` table for a hand of ``n_fingers``; a TableError (a
    ValueError) names the bad key."""
    return TASKS[choice(spec.get("kind"), "task.kind", TASKS)](dict(spec), n_fingers)
