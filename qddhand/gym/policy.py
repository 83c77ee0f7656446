"""The env's node in the graph: the policy, in place of the coordinator.

A lockstep node like any other (docs/graph.md), declared in ``qddhand/gym/compose.yaml`` and
hosted in the env's own process: the env runs it in a thread with the same driver and node
context as ``qddhand node`` gives a user's node, so a policy meets the encoder counts, the
currents and the boards' safety chain exactly as the coordinator does. Each control step it
hands the env one :class:`StepOut` (the observation and the tick's ground truth for the
reward) and publishes the torques of the action it is handed back.
"""

from __future__ import annotations

import dataclasses
import queue
from typing import Any

import numpy as np

from qddhand.gym.spaces import ActionMap, Observer, goals_of
from qddhand.hand_model.params import HandParams
from qddhand.proto import messages as m
from qddhand.scenarios.loader import Scenario
from qddhand.scenarios.world_spec import WorldSpec
from qddhand.services.coordinator.tasks import make_task
from qddhand.services.errors import ConfigError, Stopping
from qddhand.services.shell.context import NodeContext
from qddhand.services.shell.node import Node, Tick

#: Handed to the node instead of an action: end the episode now.
ABORT = "abort"


@dataclasses.dataclass(frozen=True)
class StepOut:
    """One control step's observation (``last``: the episode's last), at tick ``k``."""

    k: int
    obs: dict[str, Any]
    truth: m.GroundTruth
    phase: str
    last: bool


@dataclasses.dataclass(frozen=True)
class PolicySpec:
    """What the env asks of its node: the action kind and whether to observe the truth."""

    action: str
    privileged: bool


class Handoff:
    """Between the env (its caller's thread) and its node (the driver's thread): one
    :class:`StepOut` out and one action in per control step; ``None`` out: the episode's
    session has ended."""

    def __init__(self, spec: PolicySpec) -> None:
        self.spec = spec
        self.out: queue.Queue[StepOut | None] = queue.Queue()
        self.actions: queue.Queue[Any] = queue.Queue()


def spaces_of(
    scenario: Scenario, params: HandParams, spec: PolicySpec
) -> tuple[ActionMap, Observer]:
    """The action map and observer of a scenario's hand (the env's spaces)."""
    task = make_task(scenario.task, params.n_fingers)
    world = WorldSpec.from_dict(scenario.world, n_fingers=params.n_fingers)
    n_objects = sum(o.reported for o in world.objects)
    observer = Observer(params, n_objects, scenario.duration_s, spec.privileged)
    return ActionMap(params, task, spec.action), observer


class PolicyNode(Node):
    """See the module docstring. ``handoff`` is set by the env on its own subclass."""

    handoff: Handoff | None = None

    def __init__(self, ctx: NodeContext) -> None:
        if self.handoff is None:
            raise ConfigError(
                f"node {ctx.name}: the policy is hosted by qddhand.gym.HandEnv, not run by"
                " itself (docs/how-to/train-a-policy.md)"
            )
        every = self.period_ticks = ctx.scenario.impedance_every
        self.inputs = (
            ctx.input("encoder", "finger/*/encoder", m.EncoderReading, every=every),
            ctx.input("truth", "truth", m.GroundTruth, every=every),
        )
        self.commands = [ctx.publisher(f"finger/{f}/command", m.TorqueCommand) for f in ctx.fingers]
        self.actions, self.observer = spaces_of(ctx.scenario, ctx.params, self.handoff.spec)
        self.task, self.core = self.actions.task, self.actions.core
        self.dt_s, self.n_ticks = ctx.scenario.dt_s, ctx.scenario.n_ticks
        self.action: np.ndarray | None = None

    def _next_action(self, last: bool) -> np.ndarray:
        """The env's action for this step (the last step repeats the one before)."""
        if last and self.action is not None:
            return self.action
        got = self.handoff.actions.get()
        if isinstance(got, str) and got == ABORT:
            raise Stopping("episode aborted")
        return got

    def step(self, tick: Tick) -> str:
        encoders, truth = tick.latest["encoder"], tick.one("truth")
        t_s = tick.k * self.dt_s
        est = [self.core.estimate(f, e) for f, e in enumerate(encoders)]
        goals = goals_of(self.task, t_s, est)
        targets = [self.core.target_point(f, g) for f, g in enumerate(goals)]
        obs = self.observer.observe(
            t_s, encoders=encoders, est=est, targets=targets, phase=self.task.phase, truth=truth
        )
        last = tick.k + self.period_ticks >= self.n_ticks
        self.handoff.out.put(StepOut(tick.k, obs, truth, self.task.phase, last))
        first, self.action = self.action is None, self._next_action(last)
        for f, e in enumerate(est):
            tau = self.actions.torques(f, e, self.action[f])
            self.commands[f].put(
                m.TorqueCommand(tick=tick.k, t_ns=tick.t_ns, finger=f, torque_nm=tau, arm=first)
            )
        return "running"
