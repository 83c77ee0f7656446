"""Benchmark: the CPU and real-time factor of the lockstep stack's messages alone.

Five processes replay the lockstep press's message pattern over Zenoh, with the services'
own session settings (peers in the open profile, found through a router), the same keys
and payload sizes, and nothing else: no physics, no FOC model, no impedance, no decoding,
no MCAP (docs/design.md §3.4):

- physics: rotor(k) and truth(k) out, then waits for encoder(k) of both boards;
- focN: waits rotor(k) (and command(k-1) after an impedance tick), puts encoder(k);
- coordinator: at impedance ticks waits both encoder(k), puts two commands and its state;
- recorder: one subscription on everything, counted.

That is 4.6 puts and 9.4 deliveries per 1 ms tick, as the stack. In the same run, the full
stack (``lockstep_rtf``'s recorded press) for the ratio. What the stack costs beyond this
floor is what any work on the services can still win; the floor itself only falls with
fewer messages or processes.

With ``--baseline REV`` the same press of that revision runs too, interleaved, and the
report says what a cut of 2.5x against it (the headroom issue's title) would leave beyond
the floor for all the services' own work, beside PyBullet's step alone.

    ./dev bench message_floor [--repeat 3] [--duration 5] [--baseline 9f60379]
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from lockstep_rtf import baseline_tree, checked, per_sim_s, remove_tree  # noqa: E402
from results import add_save_option, keep  # noqa: E402

from qddhand.launcher import free_port  # noqa: E402

ROLES = ("recorder", "coordinator", "foc0", "foc1", "physics")
HAND = "floor"
#: Mean payload bytes of each stream in a recorded lockstep press (encoded msgpack).
SIZE = {"rotor": 125, "truth": 377, "encoder": 229, "command": 64, "state": 338}
EVERY = 5  # impedance_every
WARMUP = 300  # ticks before the measured window
END = b"END"


def role(name: str, port: int, ticks: int) -> None:
    """One process of the pattern; prints its CPU (s) and, for physics, the wall time (s)
    over the measured ticks."""
    import zenoh

    from qddhand.proto import keys
    from qddhand.services.shell.bus import zenoh_config
    from qddhand.services.shell.config import resolve

    env = {**os.environ, "QDD_CONNECT": f"tcp/127.0.0.1:{port}", "QDD_MODE": "peer"}
    with zenoh.open(zenoh_config(resolve("bench", env=env))) as s:

        def pub(key):
            return s.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)

        def sub(key):
            return s.declare_subscriber(key, zenoh.handlers.FifoChannel(65536))

        def payload(kind):
            return b"x" * SIZE[kind]

        start = [0.0, 0.0]

        def mark():
            r = resource.getrusage(resource.RUSAGE_SELF)
            start[:] = [r.ru_utime + r.ru_stime, time.perf_counter()]

        def report():
            r = resource.getrusage(resource.RUSAGE_SELF)
            print(f"{r.ru_utime + r.ru_stime - start[0]:.6f} {time.perf_counter() - start[1]:.6f}")

        if name == "recorder":
            inbox = sub(f"{keys.hand(HAND)}/**")
            inbox.recv()
            mark()  # from the first message: its window spans the whole run, warm-up too
            while not inbox.recv().payload.to_bytes().startswith(END):
                pass
            report()
        elif name == "coordinator":
            enc = sub(keys.encoder_all(HAND))
            cmds = [pub(keys.command(HAND, f)) for f in range(2)]
            state = pub(keys.state(HAND))
            k = 0
            while not any(enc.recv().payload.to_bytes().startswith(END) for _ in range(2)):
                for c in cmds:
                    c.put(payload("command"))
                state.put(payload("state"))
                k += EVERY
                if k == WARMUP:
                    mark()
            report()
        elif name.startswith("foc"):
            f = int(name[3:])
            rotor, cmd = sub(keys.rotor(HAND)), sub(keys.command(HAND, f))
            report_, between = pub(keys.encoder(HAND, f)), pub(keys.encoder_between(HAND, f))
            for k in range(ticks + 2):  # rotor(0..ticks), then the end
                if k == WARMUP:
                    mark()
                if rotor.recv().payload.to_bytes().startswith(END):
                    report_.put(END)  # the coordinator's wait ends too
                    time.sleep(0.5)  # (close drops what is queued)
                    break
                if k >= 1 and (k - 1) % EVERY == 0:
                    cmd.recv()
                (report_ if k % EVERY == 0 else between).put(payload("encoder"))
            report()
        else:  # physics
            rotor, truth = pub(keys.rotor(HAND)), pub(keys.truth(HAND))
            enc = sub(keys.encoder_every_tick_all(HAND))
            time.sleep(2.0)  # every other role subscribed (they started first)
            rotor.put(payload("rotor"))
            truth.put(payload("truth"))
            for k in range(ticks):
                if k == WARMUP:
                    mark()
                enc.recv()
                enc.recv()
                rotor.put(payload("rotor"))
                truth.put(payload("truth"))
            report()
            rotor.put(END)
            time.sleep(0.5)  # session.close() drops what is queued (docs/design.md §9)


def floor_run(ticks: int) -> dict[str, float]:
    """One run of the pattern: per role its CPU per simulated s; physics' real-time factor."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen(
        [sys.executable, "-m", "qddhand", "service", "router", "--connect", endpoint],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    procs = {}
    try:
        time.sleep(1.0)
        for n in ROLES:
            procs[n] = subprocess.Popen(
                [sys.executable, __file__, "--role", n, "--port", str(port), "--ticks", str(ticks)],
                cwd=REPO,
                stdout=subprocess.PIPE,
                text=True,
            )
        out = {}
        for n, p in procs.items():
            text, _ = p.communicate(timeout=ticks * 0.01 + 60)
            if p.returncode:
                raise SystemExit(f"error: the {n} role failed (exit {p.returncode})")
            out[n] = [float(x) for x in text.split()]
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
        router.terminate()
        router.wait(timeout=10)
    measured = ticks - WARMUP
    sim_s = measured * 1e-3
    rtf = sim_s / out["physics"][1]
    res = {"rtf": rtf}
    for n, (cpu, wall) in out.items():
        # the recorder's window is the whole run: its CPU per wall s, over the run's RTF
        res[n] = cpu / wall / rtf if n == "recorder" else cpu / sim_s
    res["total"] = sum(res[n] for n in ROLES)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--repeat", type=int, default=3, help="runs of each (medians)")
    ap.add_argument("--duration", type=float, default=5.0, help="simulated s per run")
    ap.add_argument(
        "--baseline",
        metavar="REV",
        help="git revision whose press runs alongside, interleaved, for the 2.5x budget",
    )
    ap.add_argument("--role", help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--ticks", type=int, help=argparse.SUPPRESS)
    add_save_option(ap)
    a = ap.parse_args()
    if a.role:
        role(a.role, a.port, a.ticks)
        return
    checked(a)
    ticks = round(a.duration * 1000) + WARMUP
    floors, stacks, bases = [], [], []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        base = baseline_tree(a.baseline, tmp) if a.baseline else None
        try:
            for i in range(a.repeat):
                also = f", then {a.baseline}'s stack" if base else ""
                print(
                    f"run {i + 1}/{a.repeat}: the messages alone, then the stack{also} ...",
                    flush=True,
                )
                floors.append(floor_run(ticks))
                stacks.append(per_sim_s(REPO, a.duration, tmp, f"s{i}", cli="qddhand", mode="auto"))
                if base:
                    bases.append(
                        per_sim_s(base[0], a.duration, tmp, f"b{i}", cli=base[1], mode="auto")
                    )
        finally:
            if base:
                remove_tree(base[0])
    f = {k: statistics.median(r[k] for r in floors) for k in floors[0]}
    rtf = statistics.median(r["real_time_factor"] for r in stacks)
    cpu = statistics.median(r["cpu_total"] for r in stacks)
    print("\nCPU per simulated second, core-s / s (medians)")
    print(f"{'':14}{'floor':>8}{'stack':>8}")
    for n in sorted(ROLES):
        st = statistics.median(r.get(f"cpu_{n}", float("nan")) for r in stacks)
        print(f"  {n:<12}{f[n]:8.2f}{st:8.2f}")
    print(f"  {'total':<12}{f['total']:8.2f}{cpu:8.2f}   (stack: whole, wait4, router included)")
    print(f"real-time factor: floor {f['rtf']:.2f}, stack {rtf:.2f}")
    print(
        f"the messages alone are {f['total'] / cpu:.0%} of the stack's CPU and bound its RTF "
        f"at {f['rtf']:.2f}; the headroom targets (CPU <= 0.8, RTF >= 2) are "
        + ("within" if f["total"] <= 0.8 and f["rtf"] >= 2 else "beyond")
        + " this pattern's reach"
    )
    if bases:
        budget(
            a.baseline,
            bases,
            f["total"],
            cpu,
            statistics.median(r["step_us_per_tick"] for r in stacks),
        )
    if a.save:
        keep(
            "message_floor",
            "CPU of the lockstep press's message pattern alone (5 processes over Zenoh, no "
            "work) against the full stack, per simulated second",
            figure=f"{f['total']:.2f} core-s / sim s (messages alone)",
            baseline=f"{cpu:.2f} core-s / sim s (full stack)",
            ratio=f["total"] / cpu,
            extra={"floor_rtf": round(f["rtf"], 3), "stack_rtf": round(rtf, 3)},
        )


def budget(
    rev: str, bases: list[dict[str, float]], floor: float, cpu: float, step_us: float
) -> None:
    """What a 2.5x cut against ``rev`` leaves beyond the ``floor`` (core-s per simulated s)
    for the services' own work, against what that work costs now (``cpu`` less the floor)
    and PyBullet's step alone (``step_us`` per 1 ms tick)."""
    base = statistics.median(r["cpu_total"] for r in bases)
    target = base / 2.5
    step = step_us * 1e-3
    print(
        f"{rev}: {base:.2f} core-s per simulated s; this tree / {base / cpu:.2f}. "
        f"A cut of 2.5x is {target:.2f}: beyond the floor that leaves {target - floor:.2f} "
        f"for all the services' own work, which now takes {cpu - floor:.2f}, "
        f"PyBullet's step alone {step:.2f}"
    )


if __name__ == "__main__":
    main()
