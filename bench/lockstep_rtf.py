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
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from qddhand.launcher import RunOptions, free_port, run  # noqa: E402


def pingpong_role(port: int, role: str, n: int) -> None:
    """One end of the ping-pong; the session settings (mode, profile) come from QDD_* env."""
    import zenoh

    from proto import keys
    from services.shell.bus import zenoh_config
    from services.shell.config import resolve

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
    from proto import messages as m
    from recorder.reader import open_recording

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


def stack_run(duration_s: float, tmp: Path, i: int, **opts) -> dict[str, float]:
    """One recorded lockstep press; physics' final figures and each service's CPU per
    simulated second (``cpu_NAME``). ``opts``: more RunOptions."""
    log_dir = tmp / f"logs{i}"
    res = run(
        RunOptions(
            scenario="press",
            hand_id=f"bench{i}",
            sets=(f"duration_s={duration_s}",),
            record_path=str(tmp / f"bench{i}.mcap"),
            log_dir=str(log_dir),
            quiet=True,
            **opts,
        ),
        out=lambda s: None,
    )
    if res.code != 0:
        raise SystemExit(f"stack run failed ({res.failed or res.verdict}); logs in {log_dir}")
    done = [ln for ln in (log_dir / "physics.log").read_text().splitlines() if 'msg="done"' in ln][
        -1
    ]
    out = {k: float(v) for k, v in re.findall(r"(\w+)=([0-9.]+)", done) if k != "passed"}
    cpu = cpu_per_sim_s(tmp / f"bench{i}.mcap", out["real_time_factor"])
    out |= {f"cpu_{k}": v for k, v in cpu.items()}
    out["cpu_total"] = sum(cpu.values())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--repeat", type=int, default=3, help="stack runs (median reported)")
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds per run")
    ap.add_argument("--pings", type=int, default=3000, help="ping-pong round trips")
    ap.add_argument(
        "--mode",
        choices=("auto", "client", "peer"),
        default="auto",
        help="Zenoh session mode of the stack (auto: peers in the open profile)",
    )
    ap.add_argument("--role", help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.role:
        pingpong_role(a.port, a.role, a.n)
        return
    os.environ["QDD_MODE"] = a.mode
    print(
        f"baseline: {a.pings} ping-pong round trips through a router ({a.mode} mode) ...",
        flush=True,
    )
    rtts = pingpong(a.pings, {"QDD_MODE": a.mode})
    rtt = statistics.median(rtts)
    p90 = sorted(rtts)[int(0.9 * len(rtts))]
    with tempfile.TemporaryDirectory() as d:
        runs = []
        for i in range(a.repeat):
            print(
                f"stack run {i + 1}/{a.repeat}: press, {a.duration:g} s lockstep, recorded ...",
                flush=True,
            )
            runs.append(stack_run(a.duration, Path(d), i))
    med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    rtf = med["real_time_factor"]
    tick_us = 1000.0
    bound = tick_us / rtt
    each = ", ".join(f"{r['real_time_factor']:.2f}" for r in runs)
    wait, step, pub = (med[f"{k}_us_per_tick"] for k in ("wait", "step", "publish"))
    print()
    print(f"zenoh round trip (baseline)   median {rtt:7.0f} us   p90 {p90:7.0f} us")
    print(f"tick period / round trip      {bound:7.2f}   (RTF bound at one round trip per tick)")
    print(f"stack real-time factor        median {rtf:7.2f}   runs {each}")
    print(f"RTF / bound                   {rtf / bound:7.2f}")
    print(
        f"tick wall time                {tick_us / rtf:7.0f} us (physics: wait for foc {wait:.0f}"
    )
    print(f"                              + step {step:.0f} + publish {pub:.0f} us)")
    print(f"target RTF >= 2 at 1 kHz FOC / 200 Hz impedance: {'met' if rtf >= 2 else 'NOT met'}")
    print()
    print("CPU per simulated second (core-s / s, medians)")
    for k in sorted(k for k in med if k.startswith("cpu_") and k != "cpu_total"):
        print(f"  {k[4:]:<14}{med[k]:7.2f}")
    total = med["cpu_total"]
    print(f"  {'total':<14}{total:7.2f}   target <= 0.8: {'met' if total <= 0.8 else 'NOT met'}")


if __name__ == "__main__":
    main()
