"""Report figures of a recording (matplotlib, Agg: no display needed).

Panels (``what``), each one or two stacked axes, control time on the x axis except timing:

- ``joints``: joint angles theta1/theta2 per finger, from the coordinator state (the
  encoder estimate) and from ground truth;
- ``fingertips``: fingertip x and y per finger, estimate x vs desired x_d (coordinator
  state) and ground truth;
- ``torques``: motor torque commands per finger and motor;
- ``currents``: measured q-axis currents per finger and motor (encoder readings);
- ``timing``: loop period p50/p99 and loop rate per service vs wall time (health);
- ``force``: scale force and per-finger contact force (ground truth).

One line (colour) per finger of the recorded hand (:attr:`Recording.n_fingers`).
Coordinator events (phase changes, contacts, faults) are drawn as thin vertical lines.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Sequence
from pathlib import Path

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.reader import Recording
from qddhand.recorder.split_set import RecordingPath, open_recordings

PANELS = ("joints", "fingertips", "torques", "currents", "timing", "force")
FORMATS = (".png", ".svg", ".pdf")
_FINGER_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red")  # one per finger
_MOTOR_STYLES = ("-", "--")


@dataclasses.dataclass
class _Series:
    """Columns decoded from the recording (times in s) of a hand of ``n_fingers``."""

    n_fingers: int
    state_t: list[float] = dataclasses.field(default_factory=list)
    state: list[m.CoordinatorState] = dataclasses.field(default_factory=list)
    truth_t: list[float] = dataclasses.field(default_factory=list)
    truth: list[m.GroundTruth] = dataclasses.field(default_factory=list)
    cmd: dict[int, tuple[list[float], list[tuple[float, float]]]] = dataclasses.field(
        default_factory=dict
    )
    enc: dict[int, tuple[list[float], list[tuple[float, float]]]] = dataclasses.field(
        default_factory=dict
    )
    health: dict[str, list[m.Health]] = dataclasses.field(default_factory=dict)
    events: list[tuple[float, m.Event]] = dataclasses.field(default_factory=list)

    def has(self, panel: str) -> bool:
        return {
            "joints": bool(self.state or self.truth),
            "fingertips": bool(self.state or self.truth),
            "torques": bool(self.cmd),
            "currents": bool(self.enc),
            "timing": any(len(h) > 1 for h in self.health.values()),
            "force": bool(self.truth),
        }[panel]


_NEEDS = {
    "joints": "coordinator/state or truth",
    "fingertips": "coordinator/state or truth",
    "torques": "finger/*/command",
    "currents": "finger/*/encoder",
    "timing": "health/* (two messages or more)",
    "force": "truth",
}


def parse_what(what: str | Sequence[str] | None) -> list[str] | None:
    """``"joints,force"`` -> the panels; None = every panel that has data."""
    if what is None:
        return None
    parts = what.split(",") if isinstance(what, str) else [p for w in what for p in w.split(",")]
    names = [p.strip() for p in parts if p.strip()]
    if not names:
        raise RecordingError(f"--what: give one or more of {','.join(PANELS)}")
    bad = [n for n in names if n not in PANELS]
    if bad:
        raise RecordingError(f"--what: unknown panel {bad[0]!r} (choose from {','.join(PANELS)})")
    return list(dict.fromkeys(names))


def check_output(out: str | os.PathLike[str]) -> Path:
    """A path we can write a figure to, else RecordingError (checked before any work)."""
    p = Path(out)
    if p.is_dir():
        raise RecordingError(f"-o {p} is a directory; give a file name such as {p / 'plot.png'}")
    if p.suffix.lower() not in FORMATS:
        raise RecordingError(f"-o {p}: the figure file must end in {', '.join(FORMATS)}")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise RecordingError(f"-o {p}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise RecordingError(f"-o {p}: not writable")
    return p


def _collect(rec: Recording) -> _Series:
    s = _Series(rec.n_fingers)
    # the panels are of built-in streams: user streams' channels are not read (cmd_plot notes them)
    for key, log_ns, msg in rec.decoded([k for k, c in rec.channels.items() if not c.user]):
        t = rec.session_s(log_ns)
        try:
            keys.split(key)
        except ProtoError:
            continue
        if isinstance(msg, m.CoordinatorState):
            s.state_t.append(t)
            s.state.append(msg)
        elif isinstance(msg, m.GroundTruth):
            s.truth_t.append(t)
            s.truth.append(msg)
        elif isinstance(msg, m.TorqueCommand):
            ts, vs = s.cmd.setdefault(msg.finger, ([], []))
            ts.append(t)
            vs.append(msg.torque_nm)
        elif isinstance(msg, m.EncoderReading):
            ts, vs = s.enc.setdefault(msg.finger, ([], []))
            ts.append(t)
            vs.append(msg.i_q_a)
        elif isinstance(msg, m.Health):
            s.health.setdefault(msg.service, []).append(msg)
        elif isinstance(msg, m.Event):
            s.events.append((t, msg))
    return s


def _axes_count(panel: str) -> int:
    return 2 if panel in ("fingertips", "timing") else 1


def _events(ax, s: _Series, label: bool) -> None:
    for t, e in s.events:
        if e.kind == m.EventKind.TASK_START:
            continue
        ax.axvline(t, color="0.6", lw=0.8, ls=":", zorder=0)
        if label:
            text = e.detail if e.kind == m.EventKind.PHASE else f"{e.kind}: {e.detail}"
            ax.annotate(
                text[:40],
                (t, 1.0),
                xycoords=("data", "axes fraction"),
                xytext=(2, -2),
                textcoords="offset points",
                fontsize=7,
                color="0.35",
                va="top",
                rotation=90,
            )


def _joints(ax, s: _Series) -> None:
    for f in range(s.n_fingers):
        c = _FINGER_COLORS[f]
        for j in range(2):
            if s.state:
                ax.plot(
                    s.state_t,
                    [x.theta_rad[f][j] for x in s.state],
                    color=c,
                    ls=_MOTOR_STYLES[j],
                    label=f"finger {f} θ{j + 1} (encoders)",
                )
            if s.truth:
                ax.plot(
                    s.truth_t,
                    [x.joint_angle_rad[f][j] for x in s.truth],
                    color=c,
                    ls=_MOTOR_STYLES[j],
                    lw=3,
                    alpha=0.25,
                    label=f"finger {f} θ{j + 1} (truth)",
                )
    ax.set_ylabel("joint angle (rad)")
    ax.set_title("Joint angles")


def _fingertips(axes, s: _Series) -> None:
    for j, (ax, name) in enumerate(zip(axes, ("x", "y"), strict=True)):
        for f in range(s.n_fingers):
            c = _FINGER_COLORS[f]
            if s.state:
                ax.plot(
                    s.state_t,
                    [1e3 * x.x_m[f][j] for x in s.state],
                    color=c,
                    label=f"finger {f} {name} (estimate)",
                )
                ax.plot(
                    s.state_t,
                    [1e3 * x.x_d_m[f][j] for x in s.state],
                    color=c,
                    ls="--",
                    label=f"finger {f} {name}_d (desired)",
                )
            if s.truth:
                ax.plot(
                    s.truth_t,
                    [1e3 * x.fingertip_m[f][j] for x in s.truth],
                    color=c,
                    lw=3,
                    alpha=0.25,
                    label=f"finger {f} {name} (truth)",
                )
        ax.set_ylabel(f"fingertip {name} (mm)")
        ax.set_title(f"Fingertip {name} (finger plane): estimate vs desired vs truth")


def _per_motor(ax, data, ylabel: str, title: str, unit_label: str) -> None:
    for f, (ts, vs) in sorted(data.items()):
        c = _FINGER_COLORS[f]
        for j in range(2):
            ax.step(
                ts,
                [v[j] for v in vs],
                where="post",
                color=c,
                ls=_MOTOR_STYLES[j],
                lw=1.0,
                label=f"finger {f} motor {j + 1} {unit_label}",
            )
    ax.set_ylabel(ylabel)
    ax.set_title(title)


def _timing(axes, s: _Series, start_wall_ns: int | None) -> None:
    services = {k: v for k, v in sorted(s.health.items()) if len(v) > 1}
    t0 = start_wall_ns or min(h.wall_ns for v in services.values() for h in v)
    colors = [f"C{i}" for i in range(10)]
    ax_p, ax_r = axes
    for i, (svc, hs) in enumerate(services.items()):
        c = colors[i % 10]
        ok = [h for h in hs if h.period_p50_us > 0]
        t = [(h.wall_ns - t0) / 1e9 for h in ok]
        ax_p.plot(t, [h.period_p50_us / 1e3 for h in ok], color=c, marker=".", label=f"{svc} p50")
        ax_p.plot(
            t, [h.period_p99_us / 1e3 for h in ok], color=c, ls="--", lw=0.9, label=f"{svc} p99"
        )
        rt = [h for h in hs if h.loop_hz > 0]
        ax_r.plot(
            [(h.wall_ns - t0) / 1e9 for h in rt],
            [h.loop_hz for h in rt],
            color=c,
            marker=".",
            label=svc,
        )
    for ax in axes:
        ax.set_yscale("log")
        ax.set_xlabel("wall time since session start (s)")
    ax_p.set_ylabel("loop period (ms)")
    ax_p.set_title("Loop period per service (health: median solid, 99th percentile dashed)")
    ax_r.set_ylabel("loop rate (Hz)")
    ax_r.set_title("Loop rate per service (health)")


def _force(ax, s: _Series) -> None:
    ax.plot(s.truth_t, [x.scale_force_n for x in s.truth], color="k", label="scale force")
    for f in range(s.n_fingers):
        ax.plot(
            s.truth_t,
            [x.finger_contact_force_n[f] for x in s.truth],
            color=_FINGER_COLORS[f],
            lw=0.9,
            ls="--",
            label=f"finger {f} contact force",
        )
    # An impact transient can be ten times the steady force; keep the steady part readable.
    values = sorted(
        v for x in s.truth for v in (x.scale_force_n, *x.finger_contact_force_n) if math.isfinite(v)
    )
    if values:
        peak = values[-1]
        p99 = values[min(len(values) - 1, int(0.99 * len(values)))]
        if p99 > 0 and peak > 3 * p99:
            at = max(
                (max(x.scale_force_n, *x.finger_contact_force_n), t)
                for x, t in zip(s.truth, s.truth_t, strict=True)
            )[1]
            ax.set_ylim(min(0.0, values[0]) - 0.05 * p99, 2.0 * p99)
            ax.annotate(
                f"peak {peak:.3g} N at {at:.3f} s (clipped)",
                (at, 2.0 * p99),
                xytext=(6, -12),
                textcoords="offset points",
                fontsize=8,
                arrowprops={"arrowstyle": "->", "color": "0.3"},
            )
    ax.set_ylabel("force (N)")
    ax.set_title("Forces (ground truth)")


def plot(
    path: RecordingPath,
    out: str | os.PathLike[str],
    what: str | Sequence[str] | None = None,
    dpi: int = 110,
) -> tuple[Path, list[str]]:
    """Draw the panels ``what`` (default: all with data) of ``path`` into ``out``.

    Returns (the file written, the panels drawn). RecordingError on a bad recording, an
    unknown or empty panel, or an output path that cannot be written.
    """
    panels = parse_what(what)
    dst = check_output(out)
    fig, panels = figure(open_recordings(path), panels)
    try:
        fig.savefig(dst, dpi=dpi)
    except OSError as e:
        raise RecordingError(f"cannot write {dst}: {e}") from None
    return dst, panels


def figure(rec: Recording, panels: list[str] | None = None):
    """The matplotlib Figure of ``panels`` (default: all with data) and the panels drawn;
    the control panels share one x axis of session time spanning the recording."""
    s = _collect(rec)
    if panels is None:
        panels = [p for p in PANELS if s.has(p)]
        if not panels:
            raise RecordingError(f"{rec.path} has nothing to plot (no state, truth, command, ...)")
    else:
        empty = [p for p in panels if not s.has(p)]
        if empty:
            raise RecordingError(
                f"{rec.path} has no data for panel {empty[0]!r} (it needs {_NEEDS[empty[0]]})"
            )

    from matplotlib.figure import Figure  # no pyplot: no global state, no GUI backend

    n_axes = sum(_axes_count(p) for p in panels)
    fig = Figure(figsize=(11, 1.2 + 2.7 * n_axes), layout="constrained")
    axes = fig.subplots(n_axes, 1, squeeze=False)[:, 0]
    control_axes = []
    i = 0
    for p in panels:
        group = list(axes[i : i + _axes_count(p)])
        i += len(group)
        if p == "joints":
            _joints(group[0], s)
        elif p == "fingertips":
            _fingertips(group, s)
        elif p == "torques":
            _per_motor(group[0], s.cmd, "torque (N·m)", "Motor torque commands", "")
        elif p == "currents":
            _per_motor(group[0], s.enc, "i_q (A)", "Measured q-axis currents (encoder)", "")
        elif p == "timing":
            _timing(group, s, rec.session.get("start_wall_ns"))
        elif p == "force":
            _force(group[0], s)
        if p != "timing":
            control_axes.extend(group)
    for k, ax in enumerate(control_axes):
        ax.set_xlabel("control time (s)" if rec.lockstep else "time since session start (s)")
        _events(ax, s, label=k == 0)
        first, last = rec.session_s(rec.start_ns), rec.session_s(rec.end_ns)
        ax.set_xlim(first, max(last, first + 1e-3))
    if len(control_axes) > 1:
        for ax in control_axes[1:]:
            ax.sharex(control_axes[0])
    for ax in axes:
        ax.grid(True, alpha=0.35)
        handles, _ = ax.get_legend_handles_labels()
        if handles:
            ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8, frameon=False)
    session = rec.session
    title = (
        f"scenario {session.get('scenario', '?')} (seed {session.get('seed', '?')}, "
        f"{session.get('clock', '?')}, hand {session.get('hand_id', '?')}) — {rec.path.name}"
    )
    outcome = rec.outcome
    if outcome:
        verdict = "PASSED" if outcome.get("passed") else "FAILED"
        title += f"\nverdict: {verdict} — {outcome.get('reason', '')}"
    fig.suptitle(title, fontsize=12, fontweight="bold")
    return fig, panels
