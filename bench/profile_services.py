"""Benchmark: where each service's CPU goes during a lockstep (or realtime) press.

Starts the full recorded stack with ``qddhand run``, and while physics runs samples every
service process for ``--seconds``:

- from /proc, the CPU of each thread: the Python thread(s) against Zenoh's runtime threads
  (``rx-*``, ``tx-*``, ``net-*``, ``acc-*``), in core-s per wall s;
- with py-spy (``pip install py-spy``), sampling only while a thread holds the GIL
  (``--gil``), the Python functions that take the most of that time, inclusive, grouped by
  what they are (decode, encode, Zenoh put/recv, physics step, FOC sub-steps, MCAP
  writing, ...). Without ``--gil`` a loop blocked in Zenoh's ``recv`` (GIL released, in
  100 ms native waits) is sampled as busy: that read "63-85 % in Zenoh's receive path"
  before; the GIL-held time is 3-6 % there.

    ./dev bench profile_services [--clock lockstep|realtime] [--seconds 5] [--top 8]
"""

from __future__ import annotations

import argparse
import collections
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from results import add_save_option, keep

REPO = Path(__file__).resolve().parent.parent

#: What a frame is, by the first pattern its ``function (file)`` text contains.
GROUPS = (
    ("decode", ("decode (", "from_mapping", "check (proto")),
    ("encode", ("encode (", "to_wire")),
    ("zenoh put", ("put (services/shell/bus", "put_raw")),
    ("zenoh recv/drain", ("get (services/shell/bus", "drain (services/shell/bus")),
    ("world step (PyBullet)", ("step (services/physics/world",)),
    ("ground truth", ("truth (services/physics", "truth_message")),
    ("FOC sub-steps", ("run_tick (services/foc",)),
    ("impedance + task", ("step (services/coordinator/controller",)),
    ("judge", ("observe (services/physics/judges",)),
    ("MCAP write", ("write (recorder/writer", "add_message")),
    ("health", ("poll (services/shell/health",)),
)


RATE_HZ = 200  # py-spy samples per second
#: Simulated seconds the run lasts per wall second sampled: a fast lockstep (RTF 2.7 under
#: SCHED_FIFO) must not end inside the window; the run is stopped once sampling is done.
SIM_S_PER_WALL_S = 4

#: Zenoh's runtime thread pools (thread names ``rx-0``, ``tx-0``, ...); the rest is Python.
ZENOH_POOLS = ("rx", "tx", "net", "acc", "app")


def descendants(root: int) -> set[int]:
    """Every process below ``root`` (the stack this bench started, no other)."""
    parent = {}
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            st = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            continue
        parent[int(pid)] = int(st[st.rindex(")") + 2 :].split()[1])
    out, frontier = set(), {root}
    while frontier:
        frontier = {p for p, pp in parent.items() if pp in frontier} - out
        out |= frontier
    return out


def services(root: int) -> dict[str, int]:
    """name -> pid of each ``qddhand service NAME`` process below ``root``."""
    out = {}
    for pid in descendants(root):
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
        except OSError:
            continue
        if "service" in argv and "qddhand" in " ".join(argv):
            name = argv[argv.index("service") + 1]
            if "--finger" in argv:
                name += argv[argv.index("--finger") + 1]
            out[name] = int(pid)
    return out


def thread_cpu(pid: int) -> dict[str, float]:
    """Thread kind ('python' or Zenoh's runtime pool name) -> CPU s so far ({} once the
    process has gone)."""
    hz = os.sysconf("SC_CLK_TCK")
    out: dict[str, float] = collections.defaultdict(float)
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        try:
            st = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        except OSError:
            continue
        comm = st[st.index("(") + 1 : st.rindex(")")]
        f = st[st.rindex(")") + 2 :].split()
        pool = comm.split("-")[0]
        out[pool if pool in ZENOH_POOLS else "python"] += (int(f[11]) + int(f[12])) / hz
    return out


def group_of(frame: str) -> str | None:
    for name, pats in GROUPS:
        if any(p in frame for p in pats):
            return name
    return None


def summarize(raw: Path, top: int) -> tuple[int, list[tuple[str, float]]]:
    """The samples (GIL held) and each group's inclusive share of them, largest first."""
    total = 0
    hits: dict[str, int] = collections.Counter()
    for line in raw.read_text().splitlines():
        stack, _, n = line.rpartition(" ")
        if not n.isdigit():
            continue
        total += int(n)
        seen = {group_of(fr) for fr in stack.split(";")} - {None}
        for g in seen:
            hits[g] += int(n)
    return total, [(g, c / max(total, 1)) for g, c in hits.most_common(top)]


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("--seconds", type=float, default=5.0, help="sampling window, wall s")
    ap.add_argument("--top", type=int, default=8, help="groups shown per service")
    add_save_option(ap)
    a = ap.parse_args()
    spy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    if not Path(spy).exists():
        raise SystemExit("error: py-spy not found (pip install py-spy)")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        run = subprocess.Popen(
            [
                *(sys.executable, "-m", "qddhand", "run", "press", "--clock", a.clock),
                *("--set", f"duration_s={SIM_S_PER_WALL_S * (a.seconds + 8):g}"),
                *("--record-path", str(tmp / "p.mcap")),
                *("--log-dir", str(tmp / "logs")),
            ],
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            deadline = time.monotonic() + 30
            while len(procs := services(run.pid)) < 6 and time.monotonic() < deadline:
                time.sleep(0.2)
            time.sleep(3.0)  # past the start barrier
            before = {n: thread_cpu(p) for n, p in procs.items()}
            spies = {
                n: subprocess.Popen(
                    [
                        *(spy, "record", "--pid", str(p), "--duration", f"{a.seconds:g}"),
                        *("--rate", str(RATE_HZ), "--format", "raw", "--nonblocking", "--gil"),
                        *("-o", str(tmp / f"{n}.txt")),
                    ],
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
                for n, p in procs.items()
            }
            t0 = time.monotonic()
            for s in spies.values():
                s.wait(timeout=a.seconds + 30)
            wall = time.monotonic() - t0
            after = {n: thread_cpu(p) for n, p in procs.items()}
        finally:
            run.terminate()  # the launcher stops its stack on SIGTERM
            run.wait(timeout=120)
        print(f"{a.clock} press, {a.seconds:g} s sampled; CPU in core-s per wall s\n")
        print(f"{'service':12} {'python':>7} {'zenoh':>7} {'total':>7}")
        sums = collections.Counter()  # over the services: python, total, gil
        for n in sorted(procs):
            used = {k: after[n].get(k, 0) - before[n].get(k, 0) for k in after[n]}
            py = used.get("python", 0) / wall
            tot = sum(used.values()) / wall
            sums.update(python=py, total=tot)
            print(f"{n:12} {py:7.2f} {tot - py:7.2f} {tot:7.2f}")
        print(
            "\nPython holding the GIL (core-s per wall s) and what it does then (inclusive shares)"
        )
        for n in sorted(procs):
            raw = tmp / f"{n}.txt"
            if raw.exists():
                samples, shares = summarize(raw, a.top)
                sums["gil"] += samples / RATE_HZ / a.seconds
                rows = ", ".join(f"{g} {s:.0%}" for g, s in shares)
                print(f"  {n:12} {samples / RATE_HZ / a.seconds:5.2f}  {rows}")
    if a.save:
        keep(
            "profile_services",
            f"{a.clock} press: the CPU of the services' Python threads against the whole "
            "stack's (Python and Zenoh's runtime threads), per wall second",
            figure=f"{sums['python']:.2f} core-s / wall s (Python threads)",
            baseline=f"{sums['total']:.2f} core-s / wall s (every thread)",
            ratio=sums["python"] / sums["total"],
            extra={
                "zenoh_core_s_per_wall_s": round(sums["total"] - sums["python"], 3),
                "gil_held_core_s_per_wall_s": round(sums["gil"], 3),
            },
        )


if __name__ == "__main__":
    main()
