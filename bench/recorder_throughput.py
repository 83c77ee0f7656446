"""Benchmark: recorder throughput with zero loss, and recording read speed.

In one run on this machine:
  1. ``--publishers`` processes publish encoder readings (~150 bytes) as fast as Zenoh lets
     them (congestion control BLOCK: a slow recorder throttles them, nothing is dropped) to a
     real recorder process through a router; messages recorded == published is checked;
     throughput = messages / wall time from first to last publication.
  2. baseline: the mcap library's raw Writer (chunked, zstd, same chunk size) writing the
     same number of messages in-process.
  3. read speed of the file: our reader (``Recording.messages``) vs mcap's raw
     ``make_reader().iter_messages()``.
Each measurement is repeated ``--repeat`` times; medians and ratios are printed.

    ./dev bench recorder_throughput [--publishers 3] [--messages 20000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from mcap.reader import make_reader  # noqa: E402
from mcap.writer import CompressionType, Writer  # noqa: E402
from results import add_save_option, keep  # noqa: E402

from qddhand.launcher import free_port  # noqa: E402
from qddhand.proto import keys  # noqa: E402
from qddhand.proto import messages as m  # noqa: E402
from qddhand.recorder.reader import open_recording  # noqa: E402

HAND = "bench"


def payload(finger: int, i: int) -> bytes:
    return m.EncoderReading(
        tick=i,
        t_ns=i * 1_000_000,
        finger=finger,
        counts=(i, -i),
        velocity_rad_s=(0.1, 0.2),
        i_q_a=(0.5, -0.5),
        i_d_a=(0.0, 0.0),
        bus_current_a=0.3,
        winding_temp_c=(25.0, 25.0),
        status=0,
        applied_torque_nm=(0.0, 0.0),
    ).encode()


def publisher(port: int, finger: int, n: int) -> None:
    import zenoh

    from qddhand.services.shell.bus import zenoh_config
    from qddhand.services.shell.config import resolve

    cfg = resolve("bench", env={"QDD_CONNECT": f"tcp/127.0.0.1:{port}"})
    msgs = [payload(finger, i) for i in range(n)]
    with zenoh.open(zenoh_config(cfg)) as s:
        pub = s.declare_publisher(
            keys.encoder(HAND, finger), congestion_control=zenoh.CongestionControl.BLOCK
        )
        while not pub.matching_status.matching:
            time.sleep(0.01)
        for b in msgs:
            pub.put(b)


def recorder_run(publishers: int, n: int, path: Path) -> float:
    port = free_port()
    env = {
        **os.environ,
        "QDD_HAND_ID": HAND,
        "QDD_CONNECT": f"tcp/127.0.0.1:{port}",
        "QDD_RECORD_PATH": str(path),
        "QDD_SCENARIO": "press",
        "QDD_SET": f"duration_s={n / 1000:g}",  # the session spans every stamp (i ms)
    }
    py = [sys.executable, "-m", "qddhand", "service"]
    router = subprocess.Popen([*py, "router"], env=env, cwd=REPO, stderr=subprocess.DEVNULL)
    rec = subprocess.Popen([*py, "recorder"], env=env, cwd=REPO, stderr=subprocess.DEVNULL)
    try:
        time.sleep(1.5)
        pubs = [
            subprocess.Popen(
                [sys.executable, __file__, "--role", f"{port}:{f}:{n}"],
                cwd=REPO,
                stdout=subprocess.PIPE,
                text=True,
            )
            for f in range(publishers)
        ]
        for p in pubs:
            p.communicate(timeout=300)
        time.sleep(1.0)  # let the recorder drain its queue
        rec.send_signal(signal.SIGTERM)
        rec.wait(timeout=30)
    finally:
        for p in (rec, router):
            p.kill()
            p.wait()
    recording = open_recording(path)
    stats = [recording.metadata["receive_stats"][keys.encoder(HAND, f)] for f in range(publishers)]
    for f in range(publishers):
        got = recording.counts.get(keys.encoder(HAND, f), 0)
        if got != n:
            raise SystemExit(f"loss: finger {f} recorded {got} of {n}")
    first = min(s["first_receive_wall_ns"] for s in stats)
    last = max(s["last_receive_wall_ns"] for s in stats)
    return publishers * n / ((last - first) * 1e-9)  # as the recorder received them


def raw_write(publishers: int, n: int, path: Path) -> float:
    msgs = [(f, payload(f, i)) for i in range(n) for f in range(publishers)]
    t0 = time.perf_counter()
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=1024 * 1024, compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema("qddhand.encoder", "jsonschema", b"{}")
        ch = [w.register_channel(keys.encoder(HAND, i), "msgpack", sid) for i in range(publishers)]
        for i, (finger, b) in enumerate(msgs):
            w.add_message(ch[finger], log_time=i, data=b, publish_time=i)
        w.finish()
    return len(msgs) / (time.perf_counter() - t0)


def read_ours(path: Path) -> float:
    t0 = time.perf_counter()
    n = sum(1 for _ in open_recording(path).messages())
    return n / (time.perf_counter() - t0)


def read_raw(path: Path) -> float:
    t0 = time.perf_counter()
    with open(path, "rb") as f:
        n = sum(1 for _ in make_reader(f).iter_messages())
    return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--publishers", type=int, default=3, help="publisher processes")
    ap.add_argument("--messages", type=int, default=20000, help="messages per publisher")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions (medians reported)")
    ap.add_argument("--role", help=argparse.SUPPRESS)
    add_save_option(ap)
    a = ap.parse_args()
    if a.role:
        port, finger, n = map(int, a.role.split(":"))
        publisher(port, finger, n)
        return
    res: dict[str, list[float]] = {k: [] for k in ("rec", "raw", "read", "rawread")}
    with tempfile.TemporaryDirectory() as d:
        for r in range(a.repeat):
            print(f"run {r + 1}/{a.repeat}: {a.publishers} x {a.messages} messages ...", flush=True)
            rec_path, raw_path = Path(d) / f"rec{r}.mcap", Path(d) / f"raw{r}.mcap"
            res["rec"].append(recorder_run(a.publishers, a.messages, rec_path))
            res["raw"].append(raw_write(a.publishers, a.messages, raw_path))
            res["read"].append(read_ours(rec_path))
            res["rawread"].append(read_raw(rec_path))
    med = {k: statistics.median(v) for k, v in res.items()}
    size = len(payload(0, 12345))
    print()
    print(f"message size                 {size} bytes, {a.publishers} publisher processes")
    runs = ", ".join(f"{x:.0f}" for x in res["rec"])
    print(f"recorder, zero loss          median {med['rec']:9.0f} msg/s  (runs {runs})")
    print(f"mcap raw writer (baseline)   median {med['raw']:9.0f} msg/s")
    print(f"recorder / raw writer        {med['rec'] / med['raw']:9.2f}")
    print(f"read, qddhand reader         median {med['read']:9.0f} msg/s")
    print(f"read, mcap raw reader        median {med['rawread']:9.0f} msg/s")
    print(f"qddhand / raw reader         {med['read'] / med['rawread']:9.2f}")
    print("stack load for comparison    ~8600 msg/s at 1 kHz (lockstep, RTF 1)")
    if a.save:
        keep(
            "recorder_throughput",
            f"messages per second the recorder process keeps with zero loss ({a.publishers} "
            "publisher processes through a router) against mcap's raw writer in-process",
            figure=f"{med['rec']:.0f} msg/s (recorder, zero loss)",
            baseline=f"{med['raw']:.0f} msg/s (mcap raw writer)",
            ratio=med["rec"] / med["raw"],
            extra={"reader_vs_raw_reader": round(med["read"] / med["rawread"], 3)},
        )


if __name__ == "__main__":
    main()
