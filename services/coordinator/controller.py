"""The coordinator's pure step: encoder readings of every finger -> torque commands.

``Coordinator.step(tick, encoders)`` is the whole control law (estimation, task, impedance,
limits) with time as an input; the service shell only moves messages. ``qddhand resim``
runs this same step on recorded encoders.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

from qddhand.hand_model.params import HandParams
from qddhand.proto import messages as m
from qddhand.services.coordinator.impedance import ImpedanceCore, loop_delay_s
from qddhand.services.coordinator.tasks import Task, make_task


@dataclasses.dataclass(frozen=True)
class StepOutput:
    commands: list[m.TorqueCommand]
    state: m.CoordinatorState
    events: list[m.Event]


class Coordinator:
    def __init__(
        self,
        params: HandParams,
        task_spec: Mapping[str, Any],
        dt_s: float,
        source: str = "coordinator",
        first_step_s: float | None = None,
    ) -> None:
        """``source``: the node name its events carry; ``first_step_s``: the session time of
        the first step (``impedance_every`` ticks), where the scenario's own task begins
        even when this coordinator first steps later (realtime on a loaded machine: 70 and
        315 ms late, measured), so that its schedule runs on the session's timeline, which
        the judge measures on; None: where it first steps. A task set later begins where
        it is set."""
        self.source = source
        self._first_s = first_step_s
        self.core = ImpedanceCore(params)
        self.n_fingers = params.n_fingers
        self.fingers = range(self.n_fingers)
        self.dt_s = dt_s
        self.task_spec = dict(task_spec)
        self.task: Task = make_task(task_spec, self.n_fingers)
        self.started = False
        self.stopped = False  # after a `stop` request: zero torque until a new task is set
        self.pending: list[m.Event] = []

    def _event(
        self, tick: int, t_ns: int, kind: m.EventKind, detail: str, finger: int = -1
    ) -> m.Event:
        return m.Event(
            tick=tick, t_ns=t_ns, source=self.source, kind=kind, finger=finger, detail=detail
        )

    def step(
        self, tick: int, encoders: Sequence[m.EncoderReading], t_ns: int | None = None
    ) -> StepOutput:
        """One impedance step at ``tick`` from every finger's encoder reading of that tick
        (in finger order, one per finger of the hand).

        ``t_ns`` stamps the outputs (default: the tick's control time; realtime passes the
        sender's stamp clock, services.shell.stamps). The control law runs on ``tick``; the
        readings' ages at ``t_ns`` set how far ahead each finger's state is predicted
        (:func:`~qddhand.services.coordinator.impedance.loop_delay_s`: 0 in lockstep)."""
        t_s = tick * self.dt_s
        t_ns = round(t_s * 1e9) if t_ns is None else t_ns
        est = [
            self.core.estimate(f, encoders[f], loop_delay_s((t_ns - encoders[f].t_ns) * 1e-9))
            for f in self.fingers
        ]
        events, self.pending = self.pending, []
        arm = not self.started  # a (re)started task re-arms the boards' watchdogs
        if not self.started:
            begin_s = t_s if self._first_s is None else min(t_s, self._first_s)
            self._first_s = None
            self.task.begin(begin_s, est)
            self.started = True
            events.append(self._event(tick, t_ns, m.EventKind.TASK_START, f"task {self.task.name}"))
        phase = self.task.phase
        goals = self.task.goals(t_s, est)
        if self.task.phase != phase:
            events.append(
                self._event(tick, t_ns, m.EventKind.PHASE, f"{phase} -> {self.task.phase}")
            )
        grav, down = self.task.gravity_comp, self.task.down_hand
        taus = [
            (0.0, 0.0) if self.stopped else self.core.torques(f, est[f], goals[f], grav, down)
            for f in self.fingers
        ]
        commands = [
            m.TorqueCommand(tick=tick, t_ns=t_ns, finger=f, torque_nm=taus[f], arm=arm)
            for f in self.fingers
        ]
        state = m.CoordinatorState(
            tick=tick,
            t_ns=t_ns,
            task=self.task.name,
            phase="stopped" if self.stopped else self.task.phase,
            space=tuple(g.space for g in goals),
            x_m=tuple(tuple(map(float, e.x_m)) for e in est),
            x_d_m=tuple(
                tuple(map(float, self.core.target_point(f, goals[f]))) for f in self.fingers
            ),
            k=tuple(g.k for g in goals),
            b=tuple(g.b for g in goals),
            theta_rad=tuple(tuple(map(float, e.theta_rad)) for e in est),
            tau_nm=tuple(taus),
        )
        return StepOutput(commands, state, events)

    def _target(self, req: m.ControlRequest) -> tuple[float, float]:
        """A set_target request's point (x_m, y_m); ValueError: no such finger, other
        parameters, a point beyond the finger's reach."""
        if not 0 <= req.finger < self.n_fingers:
            raise ValueError(f"set_target needs a finger 0 to {self.n_fingers - 1}")
        if set(req.params) != {"x_m", "y_m"}:
            raise ValueError(f"set_target takes x_m and y_m (got {sorted(req.params)})")
        xy = (req.params["x_m"], req.params["y_m"])
        finger = self.core.params.fingers[req.finger]
        reach = finger.link1_m + finger.link2_m
        if math.dist(xy, finger.base_xy_m) > reach:
            raise ValueError(
                f"target {xy} is beyond finger {req.finger}'s reach ({reach * 1000:.1f} mm "
                f"from its joint at {tuple(finger.base_xy_m)})"
            )
        return xy

    def halt(
        self,
        tick: int,
        reason: str,
        t_ns: int | None = None,
        kind: m.EventKind = m.EventKind.FAULT,
    ) -> None:
        """Safety stop: zero torque on every finger from the next step; an event (``kind``:
        ``FAULT``, or ``STOP`` at the end of a session) says why."""
        self.stopped = True
        t_ns = round(tick * self.dt_s * 1e9) if t_ns is None else t_ns
        self.pending.append(self._event(tick, t_ns, kind, f"task stopped: {reason}"))

    def request(self, tick: int, req: m.ControlRequest, t_ns: int | None = None) -> m.ControlReply:
        """Apply a live control request at the next step; reply accepted or why not."""
        t_ns = round(tick * self.dt_s * 1e9) if t_ns is None else t_ns
        try:
            if req.op == "set_gains":
                self.task.set_gains(req.finger, req.params)
                detail = f"gains {dict(req.params)} finger {req.finger}"
            elif req.op == "set_task":  # no task name: the scenario's own task, restarted
                base = {"kind": req.task} if req.task else self.task_spec
                new = make_task({**base, **req.params}, self.n_fingers)
                self.task = new
                self.started = False
                self.stopped = False
                detail = f"task {new.name}"
            elif req.op == "set_target":  # a Cartesian hold task's fingertip target
                xy = self._target(req)
                self.task.set_target(req.finger, xy, tick * self.dt_s)
                detail = f"target finger {req.finger} x_m={xy[0]:.4f} y_m={xy[1]:.4f}"
            else:  # stop: zero torque on every finger (the backdrivable hand's safe state)
                self.stopped = True
                detail = "stop: zero torque until a new task is set"
        except ValueError as e:
            return m.ControlReply(tick=tick, t_ns=t_ns, accepted=False, reason=str(e))
        self.pending.append(self._event(tick, t_ns, m.EventKind.CONTROL, detail))
        return m.ControlReply(tick=tick, t_ns=t_ns, accepted=True, reason=detail)
