"""A whole scenario validated before any process starts: what each service would build.

:func:`load_scenario` checks the file's own structure (clock, duration, tables); this builds
what physics and the coordinator build from it at start-up (the world with its wrist
motion, the task, the judge), so a bad key is one error line instead of a service exiting
mid-start with the others waiting for it.
"""

from __future__ import annotations

from collections.abc import Mapping

from qddhand.hand_model.params import HandParams
from qddhand.scenarios.errors import ScenarioError
from qddhand.scenarios.loader import Scenario, load_scenario
from qddhand.scenarios.world_spec import WorldSpec
from qddhand.services.coordinator.tasks import make_task
from qddhand.services.errors import ConfigError
from qddhand.services.physics.judges import make_judge


def check_scenario(name_or_path: str, overrides: Mapping[str, str], params: HandParams) -> Scenario:
    """The scenario with ``overrides``, once its world, task and judge build; else one
    ScenarioError naming the offending dotted key."""
    sc = load_scenario(name_or_path, overrides)
    try:
        WorldSpec.from_dict(sc.world, n_fingers=params.n_fingers).check_joint_limits(params)
        make_task(sc.task, params.n_fingers)
        make_judge(sc.success, sc.dt_s, task=sc.task, params=params)
    except (ValueError, ConfigError) as e:
        raise ScenarioError(f"scenario {sc.name}: {e}") from None
    return sc
