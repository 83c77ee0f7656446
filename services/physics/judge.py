"""Success criteria evaluated on ground truth (physics owns the truth; pure code).

A judge observes every GroundTruth of the run and returns a Verdict at the end. Kinds
(the scenario's ``[success]`` table):

- ``contact_force``: mean ``scale_force_n`` over the last ``window_s`` within ``tol_frac``
  of ``target_n``.
- ``track``: every finger's fingertip within ``tol_m`` of ``targets_m`` (hand frame) over the
  last ``window_s`` (max error).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from typing import Any

from proto import messages as m
from services.errors import ConfigError


class Judge:
    name = "judge"
    #: a judge that also needs the encoder readings (motor currents) sets this; physics then
    #: subscribes to them and calls ``observe_encoder`` (the coordinator never sees truth)
    needs_encoders = False

    def __init__(self, spec: Mapping[str, Any], dt_s: float) -> None:
        self.window = max(1, round(float(spec.get("window_s", 0.5)) / dt_s))
        self.samples: deque = deque(maxlen=self.window)

    def observe(self, truth: m.GroundTruth) -> None:
        self.samples.append(truth)

    def observe_encoder(self, enc: m.EncoderReading) -> None:
        pass

    def verdict(self, scenario: str, tick: int, t_ns: int) -> m.Verdict:
        passed, reason, metrics = self.evaluate()
        return m.Verdict(
            tick=tick, t_ns=t_ns, scenario=scenario, passed=passed, reason=reason, metrics=metrics
        )

    def evaluate(self) -> tuple[bool, str, dict[str, float]]:
        raise NotImplementedError


def outcome(
    fails: list[str], why: str, metrics: dict[str, float]
) -> tuple[bool, str, dict[str, float]]:
    """``evaluate()``'s result: passed when nothing failed; the reason lists the failures
    first, then what was measured."""
    return not fails, ("failed: " + "; ".join(fails) + "; " if fails else "") + why, metrics


class ContactForceJudge(Judge):
    def __init__(self, spec: Mapping[str, Any], dt_s: float, **_: Any) -> None:
        super().__init__(spec, dt_s)
        self.target_n = float(spec["target_n"])
        self.tol_frac = float(spec.get("tol_frac", 0.05))

    def evaluate(self) -> tuple[bool, str, dict[str, float]]:
        forces = [t.scale_force_n for t in self.samples]
        mean = sum(forces) / len(forces)
        std = math.sqrt(sum((f - mean) ** 2 for f in forces) / len(forces))
        err = abs(mean - self.target_n) / self.target_n
        passed = err <= self.tol_frac
        reason = (
            f"scale force {mean:.3f} N vs target {self.target_n:.3f} N "
            f"({100 * err:.1f}% off, tolerance {100 * self.tol_frac:.0f}%)"
        )
        return passed, reason, {"force_mean_n": mean, "force_std_n": std, "error_frac": err}


class TrackJudge(Judge):
    def __init__(self, spec: Mapping[str, Any], dt_s: float, **_: Any) -> None:
        super().__init__(spec, dt_s)
        self.targets = [tuple(map(float, t)) for t in spec["targets_m"]]
        self.tol_m = float(spec.get("tol_m", 0.001))

    def evaluate(self) -> tuple[bool, str, dict[str, float]]:
        metrics = {}
        worst = 0.0
        for f, target in enumerate(self.targets):
            err = max(math.dist(t.fingertip_m[f], target) for t in self.samples)
            metrics[f"finger{f}_error_mm"] = err * 1e3
            worst = max(worst, err)
        passed = worst <= self.tol_m
        reason = f"worst fingertip error {worst * 1e3:.2f} mm (tolerance {self.tol_m * 1e3:.2f} mm)"
        return passed, reason, metrics


JUDGES: dict[str, type[Judge]] = {"contact_force": ContactForceJudge, "track": TrackJudge}


def _register_experiments() -> None:
    from services.physics import judge_coin, judge_regrasp
    from services.physics import judge_experiments as jx

    JUDGES["force_displacement"] = jx.ForceDisplacementJudge
    JUDGES["grasp"] = jx.GraspJudge
    JUDGES["coin_pick"] = judge_coin.CoinPickJudge
    JUDGES["palm_regrasp"] = judge_regrasp.PalmRegraspJudge


def make_judge(
    spec: Mapping[str, Any], dt_s: float, task: Mapping[str, Any] | None = None, params=None
) -> Judge:
    """``task`` (the scenario's [task] table: the commanded schedule) and ``params`` (hand
    parameters) are given to judges that compare truth with what was commanded."""
    if len(JUDGES) == 2:
        _register_experiments()
    kind = spec.get("kind")
    if kind not in JUDGES:
        raise ConfigError(f"unknown success kind {kind!r} (known: {', '.join(JUDGES)})")
    try:
        return JUDGES[kind](spec, dt_s, task=task, params=params)
    except (KeyError, TypeError, ValueError) as e:
        raise ConfigError(f"[success] {kind}: missing or invalid {e}") from None
