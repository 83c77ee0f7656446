"""Benchmark: realtime-mode loop jitter and deadline misses vs a bare paced Python loop.

In one run on this machine:
  1. baseline: a bare Python loop paced exactly like the services (services.shell.pacer:
     sleep, then spin to the deadline) at 1 kHz for ``--duration`` s, alone;
  2. the full stack in realtime mode (1 kHz FOC and physics, 200 Hz impedance) with the
     recorder for ``--duration`` s; each loop's periods are taken from the publish
     timestamps it put in its messages (monotonic ns): physics rotor(k), foc encoder(k),
     coordinator command(k), over physics' span (the boards linger past its last tick, to
     end after it, and a stall there is no deadline of the run).
Jitter = |period - nominal| of those stamps. A miss is the loops' own, as ``qddhand run``
reports it: a period over 1.5 x nominal from one iteration's start to the next
(services.shell.health.LoopStats, MISS_FACTOR), counted by each loop and folded from its
health messages (services.shell.deadlines); the bare loop counts its misses with the same
LoopStats. Prints p50/p99/max per loop, the miss rate, and the ratio of each loop's p99
jitter to the bare loop's.

    ./dev bench realtime_jitter [--duration 30] [--rt-priority N] [--spin-us auto|N]

``--spin-us`` sets the pacer's busy-wait before each deadline for the bare loop and every
service (QDD_SPIN_US; auto: none on a machine with fewer cores than busy loops).
``--rt-priority N`` runs the bare loop and every service's loop thread under SCHED_FIFO at N,
the services' other threads (Zenoh's, the alarm) at N - 1 (QDD_RT_PRIORITY; default: what
``qddhand run --clock realtime`` uses, 50 with more cores than the stack's busy loops where
permitted, else 0: normal scheduling).
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from results import add_save_option, keep  # noqa: E402

from qddhand.launcher import RunOptions, run  # noqa: E402
from qddhand.proto import keys  # noqa: E402
from qddhand.recorder.reader import open_recording  # noqa: E402
from qddhand.services.shell.config import fifo_priority_arg  # noqa: E402
from qddhand.services.shell.health import LoopStats  # noqa: E402
from qddhand.services.shell.log import service_log  # noqa: E402
from qddhand.services.shell.pacer import (  # noqa: E402
    Pacer,
    apply_realtime_policy,
    auto_rt_priority,
    fifo_permitted,
    spin_s,
)


def stats(stamps_ns: list[int], nominal_s: float, miss: float) -> dict[str, float]:
    """Jitter percentiles of the periods between ``stamps_ns``, µs, and the ``miss`` share."""
    periods = [(b - a) * 1e-9 for a, b in itertools.pairwise(stamps_ns)]
    jit = sorted(abs(p - nominal_s) * 1e6 for p in periods)
    n = len(jit)
    return {
        "p50": jit[n // 2],
        "p99": jit[min(n - 1, int(0.99 * n))],
        "max": jit[-1],
        "miss": miss,
        "n": n,
    }


def bare_loop(duration_s: float, period_s: float, priority: int, spin: str) -> dict[str, float]:
    apply_realtime_policy(service_log("bench", "info"), priority, "")
    loop = LoopStats(period_s=period_s)
    pacer = Pacer(period_s, loop, spin_s(spin))
    stamps = []
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        pacer.wait()
        stamps.append(time.monotonic_ns())
    if priority > 0:  # back to normal scheduling for the stack's launcher
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return stats(stamps, period_s, loop.misses / max(loop.count - 1, 1))


def stack(
    duration_s: float, tmp: Path, scenario: str = "press", hands: int = 1, **opts
) -> dict[str, dict[str, float]]:
    """A recorded realtime run of ``scenario`` (``hands`` hands on one router; ``opts``:
    more RunOptions); the jitter stats of each loop of each hand."""
    ids = tuple(f"rtbench{i}" for i in range(hands)) if hands > 1 else ()
    res = run(
        RunOptions(
            scenario=scenario,
            hand_id="rtbench",
            hands=ids,
            clock="realtime",
            sets=(f"duration_s={duration_s}",),
            record_path=str(tmp / "rt.mcap"),
            log_dir=str(tmp / "logs"),
            quiet=True,
            timeout_s=30.0,
            **opts,
        ),
        out=lambda s: None,
    )
    if res.failed:
        raise SystemExit(f"realtime run failed: {res.failed}; logs in {res.log_dir}")
    out = {}
    for h in res.hands or ():
        missed = {o.service: o.missed for o in h.loops}  # the run's own deadline report
        rec = open_recording(h.record_path)
        of = f" {h.hand_id}" if ids else ""
        loops = {f"physics{of} (1 kHz)": ("physics", keys.rotor(h.hand_id), 1e-3)}
        for f in range(rec.n_fingers):
            loops[f"foc{f}{of} (1 kHz)"] = (f"foc{f}", keys.encoder(h.hand_id, f), 1e-3)
        loops[f"coordinator{of} (200 Hz)"] = ("coordinator", keys.command(h.hand_id, 0), 5e-3)
        span = None  # physics' first and last tick: the boards linger past the end
        for name, (service, key, nominal) in loops.items():
            stamps = [msg.t_ns for _, _, msg in rec.decoded([key])]
            span = span or (stamps[0], stamps[-1])
            inside = [t for t in stamps if span[0] <= t <= span[1]]
            out[name] = stats(inside, nominal, missed[service])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--duration", type=float, default=30.0, help="seconds per measurement")
    ap.add_argument(
        "--rt-priority",
        type=fifo_priority_arg,
        help="SCHED_FIFO priority (0: off; default: qddhand run's)",
    )
    ap.add_argument("--spin-us", default="auto", help="pacer busy-wait, µs (default auto)")
    add_save_option(ap)
    a = ap.parse_args()
    if a.rt_priority is None:  # what a realtime run uses by default (launcher.run)
        auto = auto_rt_priority("realtime")
        a.rt_priority = 0 if auto and fifo_permitted(auto) else auto
    os.environ["QDD_RT_PRIORITY"] = str(a.rt_priority)
    os.environ["QDD_SPIN_US"] = a.spin_us
    print(
        f"scheduling: {f'SCHED_FIFO {a.rt_priority}' if a.rt_priority else 'normal'}\n"
        f"baseline: bare paced loop at 1 kHz for {a.duration:g} s "
        f"(spin {spin_s(a.spin_us) * 1e6:.0f} us) ...",
        flush=True,
    )
    base = bare_loop(a.duration, 1e-3, a.rt_priority, a.spin_us)
    print(f"stack: realtime press for {a.duration:g} s with the recorder ...", flush=True)
    with tempfile.TemporaryDirectory() as d:
        loops = stack(a.duration, Path(d))
    print()
    print(
        f"{'loop':24s} {'p50 us':>8s} {'p99 us':>8s} {'max us':>9s} {'miss %':>7s} "
        f"{'p99/bare':>9s} {'periods':>8s}"
    )
    rows = [("bare paced loop", base), *loops.items()]
    for name, s in rows:
        ratio = s["p99"] / base["p99"] if base["p99"] else float("inf")
        print(
            f"{name:24s} {s['p50']:8.0f} {s['p99']:8.0f} {s['max']:9.0f} "
            f"{100 * s['miss']:7.2f} {ratio:9.1f} {s['n']:8d}"
        )
    fast = [s for n, s in loops.items() if "1 kHz" in n]  # the target's loops (issue #13)
    ok = max(s["p99"] for s in fast) <= 3 * base["p99"] and max(s["miss"] for s in fast) <= 0.005
    print(
        "target, every 1 kHz loop: p99 jitter <= 3x bare and misses <= 0.5%: "
        + ("met" if ok else "NOT met")
    )
    if a.save:
        name, worst = max(
            ((n, s) for n, s in loops.items() if "1 kHz" in n), key=lambda x: x[1]["p99"]
        )
        keep(
            "realtime_jitter",
            "p99 period jitter of the realtime press's 1 kHz loops against a bare Python loop "
            "paced like the services",
            figure=f"{worst['p99']:.0f} us p99 jitter ({name.split()[0]}, the worst 1 kHz loop)",
            baseline=f"{base['p99']:.0f} us p99 jitter (bare paced loop)",
            ratio=worst["p99"] / base["p99"] if base["p99"] else float("inf"),
            extra={
                "worst_1khz_miss_pct": round(100 * max(s["miss"] for s in fast), 3),
                "target_met": ok,
                "duration_s": a.duration,
            },
        )


if __name__ == "__main__":
    main()
