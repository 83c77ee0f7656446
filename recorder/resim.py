"""Re-simulation: run the *current* coordinator on a recording's encoder inputs and diff its
torque commands against the recorded ones (docs/design.md §6).

The coordinator is rebuilt from what the recording says about its session: the scenario
TOML attached to the file (so a later edit of ``scenarios/NAME.toml`` does not change the
reference; the packaged file is used only when nothing is attached), the session's
``--set`` overrides, and the ``hand_params`` metadata record. Extra ``--set`` overrides
given to :func:`resim` apply to the re-simulated coordinator only: this is how a new
controller version or new gains are tested against an old recording.

At every impedance tick k (``k % impedance_every == 0``) the recorded encoder reading of
tick k of every finger goes into ``Coordinator.step(k, encoders, t_ns)``; its commands are
compared with the recorded command(k) of each finger and motor. The first tick where
``|resim - recorded| > tolerance`` is the first divergence. In a realtime session each loop
counts its own ticks and the coordinator used the newest reading it had received: each
command(k) is re-run on the newest reading of each finger stamped before it, at the
command's stamp (so with the session's prediction horizon, docs/design.md §4), so arrival
times (not recorded) make small differences expected; compare with ``--tolerance``.
Control requests made live during the session (queries) are not recorded, so a session
that was steered live diverges from the tick of the first change on.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
import re
import tempfile
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.reader import Recording
from qddhand.recorder.split_set import RecordingPath, open_recordings

_FINGER_KEY = re.compile(r"^finger/(\d)/(encoder|command)$")


@dataclasses.dataclass(frozen=True)
class Divergence:
    """The first command that differs by more than the tolerance."""

    tick: int
    finger: int
    motor: int
    recorded_nm: float
    resim_nm: float

    @property
    def error_nm(self) -> float:
        return abs(self.resim_nm - self.recorded_nm)


@dataclasses.dataclass
class ResimResult:
    """What :func:`resim` found; ``diverged`` decides the exit code (0 / 1)."""

    path: Path
    scenario: str
    scenario_source: str  # "attachment NAME" or the packaged file used
    overrides: dict[str, str]  # the session's own overrides
    extra: dict[str, str]  # the overrides given to resim only
    tolerance_nm: float
    impedance_every: int
    dt_s: float
    ticks: int = 0  # impedance ticks compared
    first: Divergence | None = None
    #: (finger, motor) -> max |resim - recorded| over every compared tick, Nm
    max_error_nm: dict[tuple[int, int], float] = dataclasses.field(default_factory=dict)
    #: (finger, motor) -> tick of that maximum
    max_error_tick: dict[tuple[int, int], int] = dataclasses.field(default_factory=dict)
    #: (finger, motor) -> number of ticks over the tolerance
    over: dict[tuple[int, int], int] = dataclasses.field(default_factory=dict)
    missing_encoders: list[int] = dataclasses.field(default_factory=list)
    missing_commands: list[int] = dataclasses.field(default_factory=list)
    notes: list[str] = dataclasses.field(default_factory=list)

    @property
    def diverged(self) -> bool:
        return self.first is not None

    @property
    def exit_code(self) -> int:
        return 1 if self.diverged else 0

    def summary(self) -> str:
        lines = [
            f"resim      {self.path}",
            f"scenario   {self.scenario} (from {self.scenario_source})"
            + (f", session overrides {_fmt_sets(self.overrides)}" if self.overrides else ""),
        ]
        if self.extra:
            lines.append(f"resim-only overrides {_fmt_sets(self.extra)}")
        lines.append(
            f"compared   {self.ticks} impedance ticks (every {self.impedance_every} x "
            f"{self.dt_s * 1e3:g} ms), tolerance {self.tolerance_nm:g} Nm"
        )
        for note in self.notes:
            lines.append(f"note       {note}")
        if self.missing_encoders:
            lines.append(
                f"skipped    {len(self.missing_encoders)} ticks without every finger's encoder "
                f"reading (first {self.missing_encoders[0]})"
            )
        if self.missing_commands:
            lines.append(
                f"unchecked  {len(self.missing_commands)} ticks without a recorded command "
                f"(first {self.missing_commands[0]})"
            )
        for (f, j), err in sorted(self.max_error_nm.items()):
            n = self.over.get((f, j), 0)
            where = f" at tick {self.max_error_tick[(f, j)]}" if err > 0 else " (exact)"
            lines.append(
                f"  finger {f} motor {j}: max |error| {err:.3e} Nm{where}, {n} ticks over tolerance"
            )
        if self.first is None:
            word = "identical" if self.tolerance_nm == 0 else "within tolerance"
            lines.append(f"result     {word}: no divergence")
        else:
            d = self.first
            lines.append(
                f"result     DIVERGED at tick {d.tick} (t = {d.tick * self.dt_s:.3f} s): finger "
                f"{d.finger} motor {d.motor} recorded {d.recorded_nm:.9g} Nm, resim "
                f"{d.resim_nm:.9g} Nm (|error| {d.error_nm:.3e} > {self.tolerance_nm:g})"
            )
        return "\n".join(lines)


def _fmt_sets(d: Mapping[str, str]) -> str:
    return " ".join(f"{k}={v}" for k, v in d.items())


def parse_sets(sets: Sequence[str] | None) -> dict[str, str]:
    """``["task.k_n_m=[150,150]", ...]`` -> ``{"task.k_n_m": "[150,150]"}``."""
    out: dict[str, str] = {}
    for s in sets or ():
        key, eq, value = s.partition("=")
        if not eq or not key.strip():
            raise RecordingError(f"--set {s!r}: expected KEY=VALUE (e.g. task.k_n_m=[150,150])")
        out[key.strip()] = value.strip()
    return out


def session_overrides(session: Mapping[str, Any]) -> dict[str, str]:
    """The ``--set`` overrides the session ran with (``overrides``, else ``config.set``)."""
    ov = session.get("overrides")
    if isinstance(ov, dict):
        return {str(k): str(v) for k, v in ov.items()}
    sets = (session.get("config") or {}).get("set") or []
    if isinstance(sets, str):
        sets = [s for s in sets.split(";") if s]
    return parse_sets([str(s) for s in sets])


def _scenario_attachment(rec: Recording, name: str) -> tuple[str, bytes] | None:
    """The attached scenario TOML: ``NAME.toml``, else the one TOML with a [task] table."""
    if f"{name}.toml" in rec.attachments:
        return f"{name}.toml", rec.attachments[f"{name}.toml"]
    for att, data in sorted(rec.attachments.items()):
        if not att.endswith(".toml"):
            continue
        try:
            raw = tomllib.loads(data.decode())
        except (UnicodeDecodeError, tomllib.TOMLDecodeError):
            continue
        if isinstance(raw.get("task"), dict):
            return att, data
    return None


def hand_params_of(rec: Recording, notes: list[str] | None = None):
    """The recording's hand parameters (defaults overlaid with the ``hand_params`` record)."""
    from qddhand.hand_model.errors import HandModelError
    from qddhand.hand_model.params import load_params, params_from_table

    recorded = rec.metadata.get("hand_params")
    if not isinstance(recorded, dict) or not recorded:
        if notes is not None:
            notes.append("no hand_params metadata: using the default (paper) hand")
        return load_params(None)
    try:
        return params_from_table(recorded)  # its fingers list: the recorded hand's count
    except (HandModelError, TypeError) as e:
        raise RecordingError(f"{rec.path}: its hand_params metadata is not usable: {e}") from None


def scenario_of(rec: Recording, overrides: Mapping[str, str], notes: list[str]):
    """(scenario, where it came from) of the recording's session with ``overrides``: the
    attached TOML, else the packaged scenario of that name (noted in ``notes``)."""
    from qddhand.scenarios.errors import ScenarioError
    from qddhand.scenarios.loader import load_scenario

    name = str(rec.session.get("scenario") or "")
    if not name:
        raise RecordingError(f"{rec.path}: its session metadata names no scenario")
    att = _scenario_attachment(rec, name)
    try:
        if att is not None:
            with tempfile.TemporaryDirectory(prefix="qdd-resim-") as d:
                p = Path(d) / Path(att[0]).name
                p.write_bytes(att[1])
                return load_scenario(str(p), overrides), f"attachment {att[0]}"
        notes.append(f"no scenario attached: using the current packaged scenario {name!r}")
        sc = load_scenario(name, overrides)
        return sc, sc.source
    except ScenarioError as e:
        raise RecordingError(f"scenario of {rec.path}: {e}") from None


def _inputs(rec: Recording, fingers: int):
    """encoders[tick][finger] and commands[tick][finger] of the session's hand."""
    hand_id = rec.session.get("hand_id")
    topics: dict[str, tuple[str, int]] = {}
    for key in rec.channels:
        try:
            hid, suffix = keys.split(key)
        except ProtoError:
            continue
        mt = _FINGER_KEY.match(suffix)
        if mt and (hand_id is None or hid == hand_id) and int(mt.group(1)) < fingers:
            topics[key] = (mt.group(2), int(mt.group(1)))
    kinds = {kind for kind, _ in topics.values()}
    if "encoder" not in kinds:
        raise RecordingError(f"{rec.path} has no encoder channel: nothing to re-simulate")
    if "command" not in kinds:
        raise RecordingError(f"{rec.path} has no torque command channel: nothing to compare")
    encoders: dict[int, dict[int, m.EncoderReading]] = {}
    commands: dict[int, dict[int, m.TorqueCommand]] = {}
    readings: dict[int, list[m.EncoderReading]] = {}
    for key, _, msg in rec.decoded(list(topics)):
        kind, f = topics[key]
        if kind == "command":
            commands.setdefault(msg.tick, {})[f] = msg
        elif rec.lockstep:
            encoders.setdefault(msg.tick, {})[f] = msg
        else:
            readings.setdefault(f, []).append(msg)
    if not rec.lockstep:  # each loop counts its own ticks: pair by stamp (module docstring)
        stamps = {f: [r.t_ns for r in rs] for f, rs in readings.items()}
        for k, cmds in commands.items():
            t_ns = min(c.t_ns for c in cmds.values())
            for f, rs in readings.items():
                i = bisect.bisect_right(stamps[f], t_ns)
                if i:
                    encoders.setdefault(k, {})[f] = rs[i - 1]
    return encoders, commands


def resim(
    path: RecordingPath,
    sets: Sequence[str] | Mapping[str, str] | None = None,
    tolerance_nm: float = 0.0,
) -> ResimResult:
    """Re-run the coordinator on ``path``'s encoder readings; see the module docstring."""
    from qddhand.services.coordinator.controller import Coordinator

    if not (isinstance(tolerance_nm, int | float) and math.isfinite(tolerance_nm)) or (
        tolerance_nm < 0
    ):
        raise RecordingError(f"--tolerance must be a finite number >= 0 Nm (got {tolerance_nm})")
    extra = dict(sets) if isinstance(sets, Mapping) else parse_sets(sets)
    rec = open_recordings(path)
    own = session_overrides(rec.session)
    notes: list[str] = []
    scenario, source = scenario_of(rec, {**own, **extra}, notes)
    params = hand_params_of(rec, notes)
    try:
        coordinator = Coordinator(
            params, scenario.task, scenario.dt_s, first_step_s=scenario.impedance_period_s
        )
    except (ValueError, TypeError, KeyError) as e:
        raise RecordingError(f"scenario {scenario.name} [task]: {e}") from None
    res = ResimResult(
        path=rec.path,
        scenario=scenario.name,
        scenario_source=source,
        overrides=own,
        extra=extra,
        tolerance_nm=float(tolerance_nm),
        impedance_every=scenario.impedance_every,
        dt_s=scenario.dt_s,
        notes=notes,
    )
    rec_every = rec.session.get("impedance_every")
    if rec_every not in (None, scenario.impedance_every):
        notes.append(
            f"session ran with impedance_every={rec_every}, resim uses {scenario.impedance_every}"
        )
    n = params.n_fingers
    encoders, commands = _inputs(rec, n)
    every = scenario.impedance_every
    ticks = sorted(k for k in set(encoders) | set(commands) if k % every == 0)
    for k in ticks:
        encs = encoders.get(k, {})
        if len(encs) < n:
            res.missing_encoders.append(k)
            continue
        recorded = commands.get(k, {})
        # realtime: at the command's own stamp, so each reading's age (the prediction) is the
        # session's; lockstep: the tick's control time, as the session ran
        t_ns = None if rec.lockstep or not recorded else min(c.t_ns for c in recorded.values())
        try:
            out = coordinator.step(k, [encs[f] for f in range(n)], t_ns)
        except (ValueError, ArithmeticError) as e:
            raise RecordingError(f"the coordinator failed at tick {k}: {e}") from None
        if len(recorded) < n:
            res.missing_commands.append(k)
        res.ticks += 1
        for cmd in out.commands:
            rc = recorded.get(cmd.finger)
            if rc is None:
                continue
            for j, (a, b) in enumerate(zip(cmd.torque_nm, rc.torque_nm, strict=True)):
                err = abs(float(a) - float(b))
                fj = (cmd.finger, j)
                if err > res.max_error_nm.get(fj, -1.0):
                    res.max_error_nm[fj] = err
                    res.max_error_tick[fj] = k
                if err > tolerance_nm or math.isnan(err):
                    res.over[fj] = res.over.get(fj, 0) + 1
                    if res.first is None:
                        res.first = Divergence(k, cmd.finger, j, float(b), float(a))
    if res.ticks == 0:
        raise RecordingError(f"{rec.path}: no impedance tick has every finger's encoder reading")
    return res
