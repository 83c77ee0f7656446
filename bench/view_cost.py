"""Benchmark: what watching a run live costs (`qddhand run --view`, a Foxglove client on it).

In one invocation, interleaved, ``--repeat`` times each:
  1. lockstep press of ``--duration`` simulated s without the viewer (the baseline), then
     with it at each ``--max-hz`` (0: every message forwarded): real-time factor and the
     stack's CPU per simulated second (wait4 of every process, the viewer's included, net of
     a 0.2 s run: bench/lockstep_rtf);
  2. realtime press of ``--rt-duration`` s, the same configurations: each loop's deadline
     misses (period > 1.5 x nominal) and p99 jitter, from the recorded stamps
     (bench/realtime_jitter).
With the viewer a client (tests/foxglove_client.py, in this process) subscribes to every
channel as it is advertised and drains it (``view@N``), or only to a typical layout's
topics (``panels@N``: PANELS). The viewer's own CPU
(% of one core while it bridged) is from its log. Prints medians per configuration and the
ratios to the baseline.

    ./dev bench view_cost [--repeat 3] [--duration 5] [--rt-duration 10] [--max-hz 100,0]
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from foxglove_client import FoxgloveClient  # noqa: E402
from lockstep_rtf import checked, lockstep_and_realtime_parser, per_sim_s  # noqa: E402
from realtime_jitter import stack  # noqa: E402
from results import add_save_option, keep  # noqa: E402
from websockets.exceptions import ConnectionClosed, InvalidHandshake  # noqa: E402

from qddhand.launcher import free_port  # noqa: E402

LOOPS = ("physics (1 kHz)", "foc0 (1 kHz)", "foc1 (1 kHz)", "coordinator (200 Hz)")


#: What a typical layout subscribes to: a 3D panel, a plot of one finger's currents and a
#: State Transitions panel of the task phases (the "panels@N" configurations).
PANELS = ("/tf", "/scene", "/desired", "finger/0/encoder", "coordinator/state")


class Watcher:
    """A Foxglove client in a thread: connects whenever a viewer serves on ``port``,
    subscribes to every channel as it is advertised (or, with ``panels``, to those ending in
    one of PANELS) and counts the data messages of the last connection (the measured run: a
    short run for the start-up CPU precedes it)."""

    def __init__(self, port: int, panels: bool = False) -> None:
        self.port = port
        self.panels = panels
        self.messages = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                client = FoxgloveClient(self.port, timeout_s=2)
            except (OSError, InvalidHandshake):  # not serving yet, or stopping
                time.sleep(0.05)
                continue
            self.messages = 0
            with client:
                try:
                    while not self.stop.is_set():
                        if client.receive(0.2) is not None:
                            self.messages += 1
                        new = sorted(set(client.channels) - set(client.topics.values()))
                        if self.panels:
                            new = [t for t in new if t.endswith(PANELS)]
                        if new:
                            client.subscribe(*new)
                except ConnectionClosed:
                    pass

    def join(self) -> int:
        self.stop.set()
        self.thread.join(timeout=10)
        return self.messages


def viewer_cpu_pct(log_dir: Path) -> float:
    """The viewer's CPU while it bridged (its ``bridged`` log line), % of one core."""
    text = (log_dir / "viewer.log").read_text(errors="replace")
    found = re.findall(r'msg="bridged".*cpu_pct=([0-9.]+)', text)
    if not found:
        raise SystemExit(f"no 'bridged' line in {log_dir}/viewer.log")
    return float(found[-1])


def lockstep(config: str, max_hz: str | None, duration_s: float, tmp: Path, i: int) -> dict:
    tag = f"ls{i}_{config.replace('@', '_')}"
    if max_hz is None:
        return per_sim_s(REPO, duration_s, tmp, tag, cli="qddhand", mode="auto")
    port = free_port()
    watcher = Watcher(port, panels=config.startswith("panels"))
    try:
        out = per_sim_s(
            REPO,
            duration_s,
            tmp,
            tag,
            cli="qddhand",
            mode="auto",
            extra=("--view", "--view-port", str(port)),
            env_extra={"QDD_VIEW_MAX_HZ": max_hz},
        )
    finally:
        out_msgs = watcher.join()
    out["viewer_cpu_pct"] = viewer_cpu_pct(tmp / f"logs_{tag}")
    out["client_messages"] = out_msgs
    return out


def realtime(config: str, max_hz: str | None, duration_s: float, tmp: Path, i: int) -> dict:
    d = tmp / f"rt{i}_{config.replace('@', '_')}"
    d.mkdir()
    if max_hz is None:
        loops = stack(duration_s, d)
        return {"loops": loops}
    os.environ["QDD_VIEW_MAX_HZ"] = max_hz
    port = free_port()
    watcher = Watcher(port, panels=config.startswith("panels"))
    try:
        loops = stack(duration_s, d, view=True, view_port=port)
    finally:
        msgs = watcher.join()
    return {"loops": loops, "viewer_cpu_pct": viewer_cpu_pct(d / "logs"), "client_messages": msgs}


def main() -> None:
    ap = lockstep_and_realtime_parser(__doc__)
    ap.add_argument(
        "--max-hz", default="100,0", help="viewer rate limits to measure, comma-separated"
    )
    add_save_option(ap)
    a = checked(ap.parse_args())
    configs: dict[str, str | None] = {"no viewer": None}
    configs |= {f"view@{hz}": hz for hz in a.max_hz.split(",")}
    configs |= {f"panels@{hz}": hz for hz in a.max_hz.split(",")[:1]}
    ls: dict[str, list[dict]] = {c: [] for c in configs}
    rt: dict[str, list[dict]] = {c: [] for c in configs}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for i in range(a.repeat):
            for c, hz in configs.items():
                print(
                    f"run {i + 1}/{a.repeat}, {c}: lockstep press {a.duration:g} s ...", flush=True
                )
                ls[c].append(lockstep(c, hz, a.duration, tmp, i))
                print(
                    f"run {i + 1}/{a.repeat}, {c}: realtime press {a.rt_duration:g} s ...",
                    flush=True,
                )
                rt[c].append(realtime(c, hz, a.rt_duration, tmp, i))
    med = report(ls, rt, a)
    if a.save:
        head = f"view@{a.max_hz.split(',')[0]}"
        (b_rtf, b_cpu), cpu = med["no viewer"], med[head][1]
        keep(
            "view_cost",
            "the lockstep press's CPU per simulated second with the live viewer and a Foxglove "
            "client subscribed to everything against the press without it",
            figure=f"{cpu:.2f} core-s / sim s ({head})",
            baseline=f"{b_cpu:.2f} core-s / sim s (no viewer)",
            ratio=cpu / b_cpu,
            extra={
                c: f"CPU x{v[1] / b_cpu:.2f}, RTF x{v[0] / b_rtf:.2f}"
                for c, v in med.items()
                if c != "no viewer"
            },
        )


def _med(values) -> float:
    return statistics.median(list(values))


def report(
    ls: dict[str, list[dict]], rt: dict[str, list[dict]], a: argparse.Namespace
) -> dict[str, tuple[float, float]]:
    """Prints the medians and the ratios; each configuration's lockstep (RTF, CPU)."""
    base = "no viewer"
    print()
    print(
        f"lockstep press, {a.duration:g} simulated s, medians of {a.repeat} "
        "(view@N: the viewer at --max-hz N, 0 = all, a client subscribed to everything; "
        "panels@N: a client subscribed to PANELS only)"
    )
    print(
        f"{'config':12s} {'RTF':>6s} {'RTF/base':>9s} {'stack CPU':>10s} {'CPU/base':>9s} "
        f"{'viewer CPU %':>13s} {'client msg':>11s}"
    )
    b_rtf = _med(r["real_time_factor"] for r in ls[base])
    b_cpu = _med(r["cpu_total"] for r in ls[base])
    med = {}
    for c, runs in ls.items():
        rtf = _med(r["real_time_factor"] for r in runs)
        cpu = _med(r["cpu_total"] for r in runs)
        med[c] = (rtf, cpu)
        vcpu = _med(r["viewer_cpu_pct"] for r in runs) if c != base else 0.0
        msgs = _med(r["client_messages"] for r in runs) if c != base else 0
        print(
            f"{c:12s} {rtf:6.2f} {rtf / b_rtf:9.2f} {cpu:10.2f} {cpu / b_cpu:9.2f} "
            f"{vcpu:13.1f} {msgs:11.0f}"
        )
    print("  (stack CPU: core-s per simulated s, every process of the run, the viewer's included)")
    print()
    print(
        f"realtime press, {a.rt_duration:g} s, medians of {a.repeat}: deadline misses % / p99 "
        "jitter us per loop"
    )
    print(f"{'config':12s} " + " ".join(f"{n:>22s}" for n in LOOPS) + f" {'viewer CPU %':>13s}")
    for c, runs in rt.items():
        cells = []
        for n in LOOPS:
            miss = _med(100 * r["loops"][n]["miss"] for r in runs)
            p99 = _med(r["loops"][n]["p99"] for r in runs)
            cells.append(f"{miss:9.2f} % {p99:7.0f} us")
        vcpu = _med(r["viewer_cpu_pct"] for r in runs) if c != base else 0.0
        print(f"{c:12s} " + " ".join(f"{x:>22s}" for x in cells) + f" {vcpu:13.1f}")
    return med


if __name__ == "__main__":
    main()
