"""Success criteria evaluated on ground truth (physics owns the truth; pure code).

A judge observes every GroundTruth of the run and returns a Verdict at the end
(:mod:`.base`). The scenario's ``[success]`` table names its ``kind``, one of
:data:`JUDGES` or a kind an installed plug-in adds (entry point group ``qddhand.judges``,
:mod:`qddhand.scenarios.plugins`); every other key is a parameter of that kind (see its module).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from qddhand.hand_model.errors import TableError
from qddhand.hand_model.params import DEFAULT_PARAMS, HandParams
from qddhand.scenarios import plugins
from qddhand.services.errors import ConfigError
from qddhand.services.physics.judges.base import Judge
from qddhand.services.physics.judges.coin_pick import CoinPickJudge
from qddhand.services.physics.judges.contact_force import ContactForceJudge
from qddhand.services.physics.judges.force_displacement import ForceDisplacementJudge
from qddhand.services.physics.judges.grasp import GraspJudge
from qddhand.services.physics.judges.palm_regrasp import PalmRegraspJudge
from qddhand.services.physics.judges.track import TrackJudge

__all__ = ["JUDGES", "Judge", "make_judge"]

JUDGES: dict[str, type[Judge]] = {
    cls.name: cls
    for cls in (
        ContactForceJudge,
        TrackJudge,
        ForceDisplacementJudge,
        GraspJudge,
        CoinPickJudge,
        PalmRegraspJudge,
    )
}


def judge_class(kind: object) -> Any:
    """What builds a judge of ``kind``: a built-in Judge class or a plug-in's (loaded); a
    TableError names a kind neither provides (and the entry point group to install it in), a
    PluginError (a ScenarioError and a ValueError) a clash, a failed import or an unfit
    object."""
    return plugins.resolve(plugins.JUDGES_GROUP, kind, "success.kind", JUDGES, Judge)


def make_judge(
    spec: Mapping[str, Any],
    dt_s: float,
    task: Mapping[str, Any] | None = None,
    params: HandParams | None = None,
) -> Judge:
    """The judge of a ``[success]`` table; ``task`` (the scenario's [task] table: the
    commanded schedule) and ``params`` (hand parameters, the paper's hand by default: the
    finger count sizes per-finger arrays) are given to judges that compare truth with what
    was commanded. ConfigError names the bad key (a kind no installed package provides
    too); a PluginError (a ScenarioError) a clash or a plug-in that fails to import."""
    try:
        cls = judge_class(spec.get("kind"))
        return cls(spec, dt_s, task=task, params=params or DEFAULT_PARAMS)
    except TableError as e:
        raise ConfigError(str(e)) from None
