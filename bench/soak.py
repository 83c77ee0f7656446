"""Benchmark: a long realtime session, held for ``--minutes`` (30 by default).

A realtime ``form_closure_box`` (``--scenario``) runs for N minutes through the scripting API
(``qddhand.Stack``, recorded), at the run's default scheduling or ``--rt-priority N``.
Every ``--interval`` s (10) it samples each process of the stack: resident memory, CPU and
open file descriptors, and the recording's size. Afterwards, from the
recording's health messages (the same figures ``qddhand info`` reads): messages the senders
counted against what the recorder found lost, and each loop's deadline misses, per
sample. Prints a table per sample and a summary, and writes a PNG (``--png``).

Targets: after the first minute (the baseline, measured in this run) no process grows by
more than 5 % of its RSS per 30 min (a least-squares slope over the samples after it; the
median of the pairwise slopes beside it); zero messages lost; the object held throughout
(the scenario's verdict: the box within 5 mm of its place in the hand from 1.3 s to the
end).

Why a form-closure grasp and not ``hold_ball``: the ball of ``hold_ball`` sits 7.7 mm above
the line of the squeezing fingertips, so the squeeze pushes it up (0.8 N against its 0.3 N
weight) and only friction keeps it in; PyBullet's friction lets it creep (rolling up at
about 0.05 mm/s after some 25 s, measured in lockstep), past the 2 mm limit in under two
minutes. A box wedged by the links against the palm needs no friction to stay: in a 60 s
lockstep run it settles 0.11 mm from its place and stays there (docs/design.md §5).

    ./dev bench soak --minutes 3            # a quick look
    ./dev bench soak [--minutes 30] [--png soak.png] [--keep-recording]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from results import add_save_option, keep  # noqa: E402

import qddhand  # noqa: E402
from qddhand.proto import keys  # noqa: E402
from qddhand.recorder.reader import open_recording  # noqa: E402
from qddhand.recorder.tools import lost  # noqa: E402
from qddhand.services.shell.config import fifo_priority_arg  # noqa: E402
from qddhand.services.shell.deadlines import loops_of  # noqa: E402

MIB = 1 << 20
GROWTH_LIMIT = 0.05  # of a process's RSS at the end of the first minute, per 30 min
SETTLE_S = 60.0  # the first minute: start-up, caches, the first chunks


def service_name(p: psutil.Process) -> str:
    """``physics``, ``foc0``, ``router``...: the service a stack process runs (its
    command line ``... service NAME [--finger N]``), else its executable's name."""
    try:
        cmd = p.cmdline()
    except psutil.Error:
        return "?"
    if "service" in cmd:
        i = cmd.index("service")
        name = cmd[i + 1] if i + 1 < len(cmd) else "?"
        if "--finger" in cmd:
            name += cmd[cmd.index("--finger") + 1]
        return name
    return Path(cmd[0]).name if cmd else "?"


class Sampler:
    """Every process under this one (the stack's, started by ``qddhand.Stack``): RSS (MiB),
    CPU (% of one core since the last sample) and open fds, per sample."""

    def __init__(self) -> None:
        self.me = psutil.Process()
        self.cpu: dict[int, float] = {}
        self.rows: list[dict] = []  # {t_s, wall_ns, file_mib, procs: {name: (rss, cpu, fds)}}
        self.t0 = time.monotonic()
        self.last = self.t0

    def sample(self, record: Path) -> dict:
        now = time.monotonic()
        dt = max(now - self.last, 1e-3)
        self.last = now
        procs = {}
        for p in self.me.children(recursive=True):
            try:
                with p.oneshot():
                    name = service_name(p)
                    if name in ("?", "python", "python3"):
                        continue
                    cpu_s = sum(p.cpu_times()[:2])
                    rss = p.memory_info().rss / MIB
                    fds = p.num_fds()
            except psutil.Error:  # ended between the listing and the look
                continue
            was = self.cpu.get(p.pid)
            self.cpu[p.pid] = cpu_s
            pct = 100 * (cpu_s - was) / dt if was is not None else float("nan")
            procs[name] = (rss, pct, fds)
        size = record.stat().st_size / MIB if record.exists() else 0.0
        row = {"t_s": now - self.t0, "wall_ns": time.time_ns(), "file_mib": size, "procs": procs}
        self.rows.append(row)
        return row


def growth(rows: list[dict], name: str) -> tuple[float, float, float] | None:
    """(RSS at the end of the first minute, MiB; its growth per 30 min as a share of it, by
    the least-squares slope and by the median of the pairwise slopes) of process ``name``
    over the samples after the first minute. The median slope (Theil-Sen) is the trend
    without a backlog's spike that came back; the target is judged on the least squares."""
    pts = [(r["t_s"], r["procs"][name][0]) for r in rows if name in r["procs"]]
    late = [(t, v) for t, v in pts if t >= SETTLE_S]
    if len(late) < 3:
        return None
    t, v = np.array(late).T
    slope = np.polyfit(t, v, 1)[0]  # MiB/s
    i, j = np.triu_indices(len(t), 1)
    median = float(np.median((v[j] - v[i]) / (t[j] - t[i])))
    return v[0], slope * 1800 / v[0], median * 1800 / v[0]


def health_by_sample(rec_path: Path, hand_id: str, walls_ns: list[int]):
    """Per sample (its wall time, ns): the messages the senders had counted (their health's
    ``sent``), what the recorder had found lost (its health's ``lost``) and each loop's
    deadline misses, from the last health message of each service before it."""
    rec = open_recording(rec_path)
    latest: dict[str, object] = {}
    out = []
    pending = list(walls_ns)
    prefix = keys.health_all(hand_id)[:-1]
    topics = [k for k in rec.channels if k.startswith(prefix)]
    for _, _, h in rec.decoded(topics):
        while pending and h.wall_ns > pending[0]:
            out.append(_fold(latest))
            pending.pop(0)
        latest[h.service] = h
    out += [_fold(latest) for _ in pending]
    return rec, out


def _fold(latest: dict) -> dict:
    rec = latest.get("recorder")
    loops = loops_of(None)
    return {
        "sent": sum(sum(h.sent.values()) for n, h in latest.items() if n != "recorder"),
        "lost": rec.sent.get("lost", 0) if rec else 0,
        "misses": {n: h.deadline_misses for n, h in latest.items() if n in loops},
    }


def plot(rows: list[dict], health: list[dict], png: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t_min = [r["t_s"] / 60 for r in rows]
    names = sorted({n for r in rows for n in r["procs"]})
    fig, axes = plt.subplots(2, 2, figsize=(12, 8), sharex=True)
    for name in names:
        for ax, i in ((axes[0][0], 0), (axes[0][1], 1), (axes[1][0], 2)):
            ax.plot(t_min, [r["procs"].get(name, (np.nan,) * 3)[i] for r in rows], label=name)
    axes[0][0].set_ylabel("RSS, MiB")
    axes[0][1].set_ylabel("CPU, % of one core")
    axes[1][0].set_ylabel("open file descriptors")
    rate = np.gradient([r["file_mib"] for r in rows], t_min) if len(rows) > 1 else [0.0]
    ax = axes[1][1]
    ax.plot(t_min, rate, label="recording, MiB/min", color="k")
    ax.set_ylabel("recording written, MiB/min")
    misses = [sum(h["misses"].values()) for h in health]
    ax2 = ax.twinx()
    ax2.plot(t_min, misses, color="tab:red", label="deadline misses (all loops)")
    ax2.set_ylabel("deadline misses so far", color="tab:red")
    for a in axes.flat:
        a.axvline(SETTLE_S / 60, color="grey", lw=0.8, ls=":")
        a.grid(alpha=0.3)
    axes[1][0].set_xlabel("minutes")
    axes[1][1].set_xlabel("minutes")
    axes[0][0].legend(fontsize=7, ncol=2)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png, dpi=110)


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--minutes", type=float, default=30.0, help="session length (default 30)")
    ap.add_argument(
        "--scenario",
        default="form_closure_box",
        help="scenario held (default form_closure_box; see above for hold_ball)",
    )
    ap.add_argument("--interval", type=float, default=10.0, help="seconds between samples")
    ap.add_argument("--png", default="soak.png", help="the figure's path (default soak.png)")
    ap.add_argument(
        "--keep-recording", action="store_true", help="keep the MCAP (default: deleted)"
    )
    ap.add_argument(
        "--rt-priority",
        type=fifo_priority_arg,
        help="the loops' SCHED_FIFO priority (0: normal scheduling; default: qddhand run's)",
    )
    add_save_option(ap)
    a = ap.parse_args()
    if a.minutes <= 0 or a.interval <= 0:
        ap.error("--minutes and --interval must be > 0")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        record = Path.cwd() / "soak.mcap" if a.keep_recording else tmp / "soak.mcap"
        sampler = Sampler()
        duration_s = a.minutes * 60
        print(
            f"soak: realtime {a.scenario} for {a.minutes:g} min, a sample every {a.interval:g} s",
            flush=True,
        )
        with qddhand.Stack(
            a.scenario,
            clock="realtime",
            duration_s=duration_s,
            record=record,
            hand_id="soak",
            log_dir=str(tmp / "logs"),
            rt_priority=a.rt_priority,
        ) as stack:
            print(f"stack up (logs {stack.log_dir})", flush=True)
            while stack.alive:
                row = sampler.sample(record)
                rss = sum(v[0] for v in row["procs"].values())
                print(
                    f"  {row['t_s'] / 60:6.2f} min  {len(row['procs'])} processes, "
                    f"RSS {rss:7.1f} MiB, recording {row['file_mib']:8.1f} MiB",
                    flush=True,
                )
                stack.wait(a.interval)
        res = stack.result
        print(f"reading the recording's health ({record.stat().st_size / MIB:.0f} MiB) ...")
        rec, health = health_by_sample(record, "soak", [r["wall_ns"] for r in sampler.rows])
        gaps = lost(rec)
        report(sampler.rows, health, res, gaps, png=Path(a.png), a=a)
        return 0


def report(rows, health, res, gaps, *, png: Path, a) -> None:
    names = sorted({n for r in rows for n in r["procs"]})
    print()
    print(f"{'min':>6s} " + " ".join(f"{n[:11]:>11s}" for n in names) + "         sent   lost")
    for r, h in zip(rows, health, strict=True):
        cells = " ".join(
            f"{r['procs'][n][0]:7.1f}/{r['procs'][n][2]:<3d}" if n in r["procs"] else " " * 11
            for n in names
        )
        print(f"{r['t_s'] / 60:6.2f} {cells}   {h['sent']:>10d} {h['lost']:>6d}")
    print(
        "(cells: RSS MiB / open fds; sent: what the senders had counted; lost: what the "
        "recorder found missing against those counts)"
    )
    print()
    worst = worst_median = 0.0
    print(
        f"{'process':14s} {'RSS@1min MiB':>13s} {'growth /30min':>14s} {'median slope':>13s}"
        f" {'CPU % med':>10s}"
    )
    for n in names:
        g = growth(rows, n)
        cpu = np.nanmedian([r["procs"][n][1] for r in rows if n in r["procs"]] or [np.nan])
        if g is None:
            print(f"{n:14s} {'(too short)':>13s} {'':>28s} {cpu:10.1f}")
            continue
        worst, worst_median = max(worst, g[1]), max(worst_median, g[2])
        print(f"{n:14s} {g[0]:13.1f} {100 * g[1]:13.2f}% {100 * g[2]:12.2f}% {cpu:10.1f}")
    total_min = rows[-1]["t_s"] / 60 if rows else 0.0
    written = rows[-1]["file_mib"] if rows else 0.0
    misses = health[-1]["misses"] if health else {}
    print()
    print(f"recording: {written:.1f} MiB, {written / max(total_min, 1e-9):.1f} MiB/min")
    print("deadline misses: " + ", ".join(f"{k} {v}" for k, v in misses.items()))
    for line in (o for o in res.deadlines):
        print(f"  {line.service:12s} {100 * line.missed:.3f} % of {line.steps}")
    print(f"lost: {len(gaps)} gap(s)" + "".join(f"\n  {g}" for g in gaps))
    verdict = "PASS" if res.passed else f"FAIL ({res.reason or res.failed})"
    print(f"verdict: {verdict}")
    print(f"scheduling: {f'SCHED_FIFO {res.rt_priority}' if res.rt_priority else 'normal'}")
    ok_mem = worst <= GROWTH_LIMIT
    print(
        f"targets: growth <= {100 * GROWTH_LIMIT:g} %/30 min: "
        f"{'met' if ok_mem else 'NOT met'} (worst {100 * worst:.2f} %); zero lost: "
        f"{'met' if not gaps else 'NOT met'}; object held: {'met' if res.passed else 'NOT met'}"
    )
    plot(rows, health, png, f"soak: realtime {a.scenario}, {total_min:.1f} min")
    print(f"figure: {png}")
    if a.save:
        keep(
            "soak",
            f"a long realtime {a.scenario}: the worst process's RSS growth after the first minute",
            figure=f"{100 * worst:.2f} % RSS growth per 30 min (worst process)",
            baseline="RSS at the end of the first minute (this run)",
            ratio=worst,
            extra={
                "minutes": a.minutes,
                "lost_gaps": len(gaps),
                "passed": bool(res.passed),
                "worst_median_slope": round(worst_median, 4),
            },
        )


if __name__ == "__main__":
    sys.exit(main())
