"""Benchmark: real-time factor of the full lockstep stack vs the raw Zenoh round trip.

Runs, in one invocation on this machine:
  1. a ping-pong between two processes through a router, with the services' own session
     settings (client mode, packaged JSON5 config) — the baseline: median round trip;
  2. the full stack (router, physics, foc x2, coordinator, recorder) in lockstep on a 5 s
     scenario, ``--repeat`` times — the real-time factor (simulated s per wall s) and, from
     physics' log, where a tick's wall time goes, and from the recorded health messages
     (``cpu_s``: user + system of the whole process, Zenoh's threads included) the CPU
     each service burns per simulated second.
Prints medians and the ratios: tick period / round trip (the best RTF a stack that needs one
physics<->foc round trip per tick could reach) and the achieved RTF against it.

    ./dev bench lockstep_rtf [--repeat 3] [--duration 5] [--mode auto|client|peer]
                             [--rt-priority 50]

``--rt-priority N`` runs this tree's loop services under SCHED_FIFO (QDD_RT_PRIORITY=N) and,
interleaved, the same tree under normal scheduling as "normal sched". Ratios are printed for
each against the baseline revision, and for this tree against "normal sched".
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from results import add_save_option, keep  # noqa: E402

from qddhand.launcher import free_port  # noqa: E402
from qddhand.services.shell.config import fifo_priority_arg  # noqa: E402


def pingpong_role(port: int, role: str, n: int) -> None:
    """One end of the ping-pong; the session settings (mode, profile) come from QDD_* env."""
    import zenoh

    from qddhand.proto import keys
    from qddhand.services.shell.bus import zenoh_config
    from qddhand.services.shell.config import resolve

    cfg = resolve("bench", env={**os.environ, "QDD_CONNECT": f"tcp/127.0.0.1:{port}"})
    with zenoh.open(zenoh_config(cfg)) as s:
        # the coordinator's command out, foc0's encoder reading back (what the ACL allows)
        ping, pong = keys.command("bench", 0), keys.encoder("bench", 0)
        inkey, outkey = (ping, pong) if role == "pong" else (pong, ping)
        pub = s.declare_publisher(outkey, congestion_control=zenoh.CongestionControl.BLOCK)
        sub = s.declare_subscriber(inkey, zenoh.handlers.FifoChannel(64))
        deadline = time.monotonic() + 10
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        payload = b"x" * 120  # the size of an encoder reading
        if role == "pong":
            for _ in range(n + 200):
                pub.put(sub.recv().payload.to_bytes())
            return
        for _ in range(200):
            pub.put(payload)
            sub.recv()
        rtts = []
        for _ in range(n):
            t = time.perf_counter()
            pub.put(payload)
            sub.recv()
            rtts.append(time.perf_counter() - t)
        print(" ".join(f"{r * 1e6:.1f}" for r in rtts))


def pingpong(n: int, env: dict[str, str]) -> list[float]:
    """Round trips (us) through a router; ``env``: QDD_* session settings of all three."""
    port = free_port()
    env = {**os.environ, **env}
    router = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "qddhand",
            "service",
            "router",
            "--connect",
            f"tcp/127.0.0.1:{port}",
        ],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        time.sleep(1.0)
        args = [sys.executable, __file__, "--role"]
        pong = subprocess.Popen(
            [*args, "pong", "--port", str(port), "--n", str(n)],
            cwd=REPO,
            env={**env, "QDD_IDENTITY": "foc0"},
        )
        ping = subprocess.run(
            [*args, "ping", "--port", str(port), "--n", str(n)],
            cwd=REPO,
            env={**env, "QDD_IDENTITY": "coordinator"},
            capture_output=True,
            text=True,
            timeout=120,
            check=True,
        )
        pong.wait(timeout=30)
    finally:
        router.terminate()
        router.wait(timeout=10)
    return [float(x) for x in ping.stdout.split()]


def cpu_per_sim_s(path: Path, rtf: float) -> dict[str, float]:
    """Core-seconds of CPU per simulated second of each service while physics ran: the
    slope of its recorded ``cpu_s`` over wall time within physics' loop, divided by RTF."""
    from qddhand.proto import messages as m
    from qddhand.recorder.reader import open_recording

    rec = open_recording(path)
    keys = [k for k, ch in rec.channels.items() if ch.msg_type is m.Health]
    by: dict[str, list[m.Health]] = {}
    for _, _, h in rec.decoded(keys):
        by.setdefault(h.service, []).append(h)
    run = [h.wall_ns for h in by["physics"] if h.tick > 0]
    w0, w1 = min(run), max(run)
    out = {}
    for name, hs in sorted(by.items()):
        inside = [h for h in hs if w0 <= h.wall_ns <= w1]
        if len(inside) >= 2:
            a, b = inside[0], inside[-1]
            out[name] = (b.cpu_s - a.cpu_s) / ((b.wall_ns - a.wall_ns) * 1e-9) / rtf
    return out


def stack_run(
    tree: Path,
    duration_s: float,
    tmp: Path,
    tag: str,
    *,
    cli: str,
    mode: str,
    scenario: str = "press",
    hands: int = 1,
    extra: Sequence[str] = (),
    env_extra: Mapping[str, str] | None = None,
) -> dict[str, float]:
    """One recorded lockstep run of ``scenario`` (``hands`` hands on one router) of the
    source tree ``tree`` (``python -m CLI run``, plus ``extra`` arguments and ``env_extra``
    environment); physics' final figures (of the first hand; ``rtf_min``: the slowest
    hand's real-time factor), the whole stack's CPU (``cpu_s``: user + system of every
    process it started, from ``wait4``) and, where health carries it, each service's CPU
    per simulated second (``cpu_NAME``, one hand only)."""
    log_dir = tmp / f"logs_{tag}"
    rec = tmp / f"{tag}.mcap"
    env = {**os.environ, "PYTHONPATH": str(tree), **(env_extra or {})}
    if tree == REPO:
        env["QDD_MODE"] = mode  # an older tree runs its own default (client)
    ids = ",".join(f"b{abs(hash(tag)) % 10**6}x{i}" for i in range(hands))
    argv = [sys.executable, "-m", cli, "run", scenario, "--hand-id", ids]
    argv += ["--set", f"duration_s={duration_s:g}", "--record-path", str(rec)]
    argv += ["--log-dir", str(log_dir), *extra]
    # an older tree gets a second try: 9f60379 can lose a run to an end-of-run race fixed since
    for tries_left in reversed(range(1 if tree == REPO else 2)):
        shutil.rmtree(log_dir, ignore_errors=True)
        proc = subprocess.Popen(
            argv, cwd=tree, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        _, status, usage = os.wait4(proc.pid, 0)
        code = proc.returncode = os.waitstatus_to_exitcode(status)
        if code in (0, 1) and not (code and duration_s > 1):  # 1: a failed verdict
            break
        kept = Path(tempfile.mkdtemp(prefix=f"qddhand-bench-{tag}-"))
        shutil.copytree(log_dir, kept, dirs_exist_ok=True)  # tmp goes when the bench ends
        if not tries_left:
            raise SystemExit(f"stack run of {tree} failed (exit {code}); logs in {kept}")
        print(f"  stack run of {tree} failed (exit {code}; logs in {kept}); again", flush=True)
    dones = [physics_done(p) for p in sorted(log_dir.glob("physics*.log"))]
    out = dict(dones[0])
    out["rtf_min"] = min(d["real_time_factor"] for d in dones)
    out["cpu_s"] = usage.ru_utime + usage.ru_stime
    try:
        cpu = cpu_per_sim_s(rec, out["real_time_factor"]) if hands == 1 else {}
    except (KeyError, AttributeError, ValueError):
        cpu = {}  # an older tree: its health has no cpu_s
    out |= {f"cpu_{k}": v for k, v in cpu.items()}
    return out


def lockstep_and_realtime_parser(doc: str) -> argparse.ArgumentParser:
    """The options of a bench that runs each configuration in lockstep and in realtime
    (``--repeat``, ``--duration``, ``--rt-duration``; see :func:`checked`)."""
    ap = argparse.ArgumentParser(
        description=doc, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--repeat", type=int, default=3, help="runs per configuration (medians)")
    ap.add_argument("--duration", type=float, default=5.0, help="lockstep simulated s per run")
    ap.add_argument("--rt-duration", type=float, default=10.0, help="realtime s per run")
    return ap


def checked(a: argparse.Namespace) -> argparse.Namespace:
    """``a`` if its lockstep run is longer than the 0.2 s run netted out of it."""
    if a.duration <= 0.2:
        raise SystemExit("error: --duration must be more than 0.2 s")
    return a


def physics_done(log: Path) -> dict[str, float]:
    """The figures of physics' final ``done`` log line (real_time_factor, per-tick times)."""
    done = [ln for ln in log.read_text().splitlines() if 'msg="done"' in ln][-1]
    return {k: float(v) for k, v in re.findall(r"(\w+)=([0-9.]+)", done) if k != "passed"}


def per_sim_s(
    tree: Path, duration_s: float, tmp: Path, tag: str, *, cli: str, mode: str, **more
) -> dict[str, float]:
    """:func:`stack_run` (``more``: its ``extra`` and ``env_extra``), with ``cpu_total``: the
    stack's CPU per simulated second, net of start-up and shutdown (the CPU of a 0.2 s run
    of the same tree subtracted)."""
    short = stack_run(tree, 0.2, tmp, f"{tag}_short", cli=cli, mode=mode, **more)
    out = stack_run(tree, duration_s, tmp, tag, cli=cli, mode=mode, **more)
    out["cpu_total"] = (out["cpu_s"] - short["cpu_s"]) / (duration_s - 0.2)
    return out


def baseline_tree(rev: str, tmp: Path) -> tuple[Path, str]:
    """A checkout of ``rev`` (git worktree) and the module its CLI runs as."""
    where = tmp / "baseline"
    try:
        subprocess.run(
            ["git", "-C", str(REPO), "worktree", "add", "--detach", str(where), rev],
            check=True,
            capture_output=True,
            text=True,
        )
    except (OSError, subprocess.CalledProcessError) as e:
        why = getattr(e, "stderr", "") or e
        raise SystemExit(f"error: cannot check out baseline {rev}: {why}".strip()) from None
    cli = "qddhand" if (where / "qddhand" / "__main__.py").exists() else "services"
    return where, cli


def remove_tree(where: Path) -> None:
    subprocess.run(
        ["git", "-C", str(REPO), "worktree", "remove", "--force", str(where)],
        capture_output=True,
        check=False,
    )


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--repeat", type=int, default=3, help="stack runs per tree (medians)")
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds per run")
    ap.add_argument("--pings", type=int, default=3000, help="ping-pong round trips")
    ap.add_argument(
        "--baseline",
        default="9f60379",
        help="git revision run alongside, interleaved, as the baseline ('none': skip; "
        "default: 9f60379, the tree the headroom issue measured)",
    )
    ap.add_argument(
        "--mode",
        choices=("auto", "client", "peer"),
        default="auto",
        help="Zenoh session mode of the stack (auto: peers in the open profile)",
    )
    ap.add_argument(
        "--rt-priority",
        type=fifo_priority_arg,
        default=0,
        metavar="N",
        help="SCHED_FIFO priority of this tree's loop services (QDD_RT_PRIORITY), beside the "
        "same tree at normal scheduling (0: off)",
    )
    ap.add_argument("--role", help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, help=argparse.SUPPRESS)
    add_save_option(ap)
    a = ap.parse_args()
    if a.role:
        pingpong_role(a.port, a.role, a.n)
        return
    checked(a)
    print(
        f"baseline: {a.pings} ping-pong round trips through a router ({a.mode} mode) ...",
        flush=True,
    )
    rtts = pingpong(a.pings, {"QDD_MODE": a.mode})
    rtt = statistics.median(rtts)
    p90 = sorted(rtts)[int(0.9 * len(rtts))]
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        trees = {"this tree": (REPO, "qddhand")}
        if a.rt_priority:
            trees["normal sched"] = (REPO, "qddhand")
        if a.baseline != "none":
            trees[a.baseline] = baseline_tree(a.baseline, tmp)
        runs: dict[str, list[dict[str, float]]] = {name: [] for name in trees}
        try:
            for i in range(a.repeat):
                for name, (tree, cli) in trees.items():
                    print(
                        f"run {i + 1}/{a.repeat} of {name}: press, {a.duration:g} s lockstep, "
                        "recorded (and a 0.2 s run for the start-up CPU) ...",
                        flush=True,
                    )
                    tag = f"{i}_{name.replace(' ', '')}"
                    prio = a.rt_priority if name == "this tree" else 0
                    env = {"QDD_RT_PRIORITY": str(prio)}
                    runs[name].append(
                        per_sim_s(tree, a.duration, tmp, tag, cli=cli, mode=a.mode, env_extra=env)
                    )
        finally:
            if a.baseline != "none":
                remove_tree(trees[a.baseline][0])
    med = report(runs, rtt, p90)
    if a.save:
        rtf, bound = med["this tree"]["real_time_factor"], 1000.0 / rtt
        pairs = {f"{n} vs {r}": (med[n], med[r]) for n, r in ratio_pairs(list(med))}
        keep(
            "lockstep_rtf",
            "real-time factor of the full lockstep press against its bound at one Zenoh round "
            "trip per 1 ms tick (tick period / the median ping-pong round trip)",
            figure=f"RTF {rtf:.2f} ({a.mode} mode)",
            baseline=f"RTF bound {bound:.2f} (round trip {rtt:.0f} us)",
            ratio=rtf / bound,
            extra={
                "cpu_core_s_per_sim_s": round(med["this tree"]["cpu_total"], 3),
                **{
                    k: f"RTF x{m['real_time_factor'] / r['real_time_factor']:.2f}, "
                    f"CPU / {r['cpu_total'] / m['cpu_total']:.2f}"
                    for k, (m, r) in pairs.items()
                },
            },
        )


def ratio_pairs(names: Sequence[str]) -> list[tuple[str, str]]:
    """(measured, reference) pairs to print ratios for: this tree, and the same tree at
    normal scheduling, each against the baseline revision (the issue's ratio), then this
    tree against normal scheduling (what the realtime policy alone buys)."""
    rev = [n for n in names if n not in ("this tree", "normal sched")]
    own = [n for n in ("this tree", "normal sched") if n in names]
    pairs = [(n, r) for r in rev for n in own]
    if len(own) == 2:
        pairs.append(("this tree", "normal sched"))
    return pairs


def report(
    runs: dict[str, list[dict[str, float]]], rtt: float, p90: float
) -> dict[str, dict[str, float]]:
    """Prints the medians, the ratios and the targets; the medians per tree."""
    med = {
        name: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for name, rs in runs.items()
    }
    cur = med["this tree"]
    tick_us = 1000.0
    bound = tick_us / rtt
    print()
    print(f"zenoh round trip               median {rtt:7.0f} us   p90 {p90:7.0f} us")
    print(f"tick period / round trip       {bound:7.2f}   (RTF bound at one round trip per tick)")
    for name, rs in runs.items():
        each = ", ".join(f"{r['real_time_factor']:.2f}" for r in rs)
        rtf = med[name]["real_time_factor"]
        print(
            f"real-time factor {name:>12}  median {rtf:5.2f}   runs {each}   "
            f"{rtf / bound:.2f} of the bound"
        )
    wait, step, pub = (cur[f"{k}_us_per_tick"] for k in ("wait", "step", "publish"))
    print(
        f"tick wall time (this tree)     {tick_us / cur['real_time_factor']:7.0f} us "
        f"(physics: wait for foc {wait:.0f} + step {step:.0f} + publish {pub:.0f} us)"
    )
    print()
    print("CPU per simulated second, core-s / s (medians; per service from recorded health)")
    for k in sorted(k for k in cur if k.startswith("cpu_") and k not in ("cpu_total", "cpu_s")):
        print(f"  {k[4:]:<14}{cur[k]:7.2f}")
    for name in runs:
        print(f"  {'total ' + name:<22}{med[name]['cpu_total']:7.2f}   (whole stack, wait4)")
    rtf = cur["real_time_factor"]
    total = cur["cpu_total"]
    print()
    for name, ref in ratio_pairs(list(med)):
        print(
            f"{name} vs {ref}: CPU per simulated s / "
            f"{med[ref]['cpu_total'] / med[name]['cpu_total']:.2f}, "
            f"real-time factor x {med[name]['real_time_factor'] / med[ref]['real_time_factor']:.2f}"
        )
    print(
        f"targets: RTF >= 2: {'met' if rtf >= 2 else 'NOT met'}; "
        f"total CPU <= 0.8 core-s per simulated s: {'met' if total <= 0.8 else 'NOT met'}"
    )
    for ref in (n for n in med if n not in ("this tree", "normal sched")):
        cut = med[ref]["cpu_total"] / total
        print(
            f"target: CPU / 2.5 against {ref}: {'met' if cut >= 2.5 else 'NOT met'} (/ {cut:.2f})"
        )
    return med


if __name__ == "__main__":
    main()
