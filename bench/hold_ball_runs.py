"""Benchmark: realtime ``hold_ball`` held N runs in a row, quiet or under a flood.

Runs the realtime ball grasp (``--duration`` s each, recorded, nothing else started by hand)
``--runs`` times in a row and counts the passed verdicts; with ``--flood RATE`` a Zenoh
client publishes RATE malformed messages per second spread over every key the services
subscribe to, for the whole run. Per run it prints the verdict, the loops' worst period and
deadline misses (the run's deadline report, services.shell.deadlines), and every watchdog
or fault event: the cause of a drop is in the recording named on the line.

    ./dev bench hold_ball_runs [--runs 20] [--duration 14] [--flood 1000]
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


from results import add_save_option, keep  # noqa: E402

from qddhand.launcher import RunOptions, free_port, run  # noqa: E402
from qddhand.proto import keys  # noqa: E402
from qddhand.proto import messages as m  # noqa: E402
from qddhand.proto.malformed import MALFORMED  # noqa: E402
from qddhand.recorder.reader import open_recording  # noqa: E402
from qddhand.services.errors import ServiceError  # noqa: E402
from qddhand.services.shell.bus import open_session  # noqa: E402
from qddhand.services.shell.config import resolve  # noqa: E402


def flood(port: int, hand_id: str, rate_hz: float, stop: threading.Event) -> int:
    """Publish garbage at ``rate_hz`` over every subscribed key until ``stop``; the count."""
    targets = [keys.rotor(hand_id)]
    targets += [k(hand_id, f) for f in range(2) for k in (keys.command, keys.encoder)]
    env = {**os.environ, "QDD_CONNECT": f"tcp/127.0.0.1:{port}", "QDD_HAND_ID": hand_id}
    cfg = resolve("bench", env=env)  # a tool's session: a client of the stack's router
    deadline = time.monotonic() + 30
    while True:
        try:
            session = open_session(cfg)
            break
        except ServiceError:  # the launcher has not started the router yet
            if time.monotonic() > deadline or stop.is_set():
                return 0
            time.sleep(0.2)
    sent = 0
    with session:
        pubs = [session.declare_publisher(k) for k in targets]
        period = 1.0 / rate_hz
        next_t = time.monotonic()
        for pub, payload in zip(itertools.cycle(pubs), itertools.cycle(MALFORMED), strict=False):
            if stop.is_set():
                break
            pub.put(payload)
            sent += 1
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))
    return sent


def one_run(i: int, tmp: Path, duration_s: float, flood_hz: float) -> dict:
    hand_id, port = f"hb{i}", free_port()
    rec = tmp / f"hold_ball_{i}.mcap"
    stop, sent = threading.Event(), [0]
    t = threading.Thread(target=lambda: sent.__setitem__(0, flood(port, hand_id, flood_hz, stop)))
    if flood_hz > 0:
        t.start()
    try:
        res = run(
            RunOptions(
                scenario="hold_ball",
                hand_id=hand_id,
                port=port,
                clock="realtime",
                sets=(f"duration_s={duration_s}",),
                record_path=str(rec),
                log_dir=str(tmp / f"logs{i}"),
                quiet=True,
            ),
            out=lambda s: None,
        )
    finally:
        stop.set()
        if t.is_alive():
            t.join(timeout=10)
    r = open_recording(rec)
    events = [
        e
        for _, _, e in r.decoded([k for k in r.channels if "/event/" in k])
        if e.kind in (m.EventKind.WATCHDOG, m.EventKind.FAULT)
    ]
    loops = res.hands[0].loops  # the control loops, from their health (deadlines.tally)
    return {
        "passed": res.verdict is not None and res.verdict.passed,
        "reason": res.verdict.reason if res.verdict else f"no verdict (exit {res.code})",
        "max_period_ms": max(o.worst_period_us for o in loops) / 1e3,
        "misses": {o.service: o.misses for o in loops if o.misses},
        "trips": [f"{e.source}: {e.detail}" for e in events],
        "flood": sent[0],
        "path": rec,
    }


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--runs", type=int, default=20, help="runs in a row (default 20)")
    ap.add_argument("--duration", type=float, default=14.0, help="simulated s per run")
    ap.add_argument("--flood", type=float, default=0.0, help="malformed messages per s (0: none)")
    ap.add_argument("--keep", help="directory to keep the recordings in (default: a temp dir)")
    add_save_option(ap)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(a.keep or d)
        tmp.mkdir(parents=True, exist_ok=True)
        passed = 0
        for i in range(a.runs):
            r = one_run(i, tmp, a.duration, a.flood)
            passed += r["passed"]
            flood = f", {r['flood']} malformed sent" if a.flood else ""
            print(
                f"run {i + 1:2d}/{a.runs}: {'PASS' if r['passed'] else 'FAIL'} "
                f"max period {r['max_period_ms']:.1f} ms, misses {r['misses']}{flood}"
                f"\n    {r['reason']}"
                + "".join(f"\n    trip: {t}" for t in r["trips"])
                + ("" if r["passed"] or not a.keep else f"\n    recording: {r['path']}"),
                flush=True,
            )
    print(f"\nhold_ball realtime, {a.duration:g} s: {passed}/{a.runs} held", end="")
    print(f" under {a.flood:g} malformed msg/s" if a.flood else " (quiet machine)")
    if a.save:
        under = f" under {a.flood:g} malformed msg/s" if a.flood else ", no flood"
        keep(
            "hold_ball_runs",
            "realtime hold_ball runs in a row that hold the ball (passed verdicts), "
            "quiet or under a flood of malformed messages",
            figure=f"{passed} held ({a.duration:g} s each{under})",
            baseline=f"{a.runs} runs",
            ratio=passed / a.runs,
            extra={"flood_msg_per_s": a.flood, "duration_s": a.duration},
        )


if __name__ == "__main__":
    main()
