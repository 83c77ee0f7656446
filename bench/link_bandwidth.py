"""Benchmark: what crosses the network between hosts, at which rate, and the bandwidth it
needs (docs/deployment.md "What crosses the network").

Runs a realtime ``hold_ball`` on three hosts (scripts/netns-hosts: physics and the boards
on a, the coordinator on b, the recorder on c; root needed), or reads such a run
(``--run DIR``: its hosts.mcap and logs/). From the recording, each stream's sender host
and encoded size (median) (the payloads as they crossed the wire: proto/messages.py's
msgpack), its nominal rate from the session (dt, impedance_every, health_hz; events
as they came); from the relays' byte counts on the links, Zenoh's framing overhead per message
(a→c carries every message of a and b, once). Prints, per link direction, the streams
crossing it (those a subscriber on the far side asks for) and the bandwidth: payload, and
with the measured overhead.

    ./dev bench link_bandwidth [--duration 4] [--run DIR]
"""

from __future__ import annotations

import argparse
import collections
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from results import add_save_option, keep

from qddhand.proto import keys
from qddhand.recorder.reader import open_recording

REPO = Path(__file__).resolve().parent.parent

#: the host of each stream's sender (scripts/netns-hosts' placement); others: host a
SENT_FROM_B = ("finger/*/command", "coordinator/state", "event/coordinator", "health/coordinator")
SENT_FROM_C = ("health/recorder",)


def host_of(stream: str) -> str:
    def match(patterns) -> bool:
        return any(re.fullmatch(p.replace("*", r"\d+"), stream) for p in patterns)

    return "b" if match(SENT_FROM_B) else "c" if match(SENT_FROM_C) else "a"


def crosses_to_b(stream: str) -> bool:
    """What the coordinator subscribes: every finger's encoder readings."""
    return re.fullmatch(r"finger/\d+/encoder", stream) is not None


def nominal_hz(session: dict, stream: str) -> float | None:
    """The rate the scenario publishes a periodic stream at (None: not periodic)."""
    tick_hz = 1.0 / session["dt_s"]
    if stream.startswith("health/"):
        return session["health_hz"] * (3 if stream == "health/router" else 1)  # 3 routers
    if stream == "truth":
        return tick_hz / session["config"]["truth_every"]
    if stream == "rotor" or stream.endswith("/encoder"):
        return tick_hz
    if stream.endswith("/command") or stream == "coordinator/state":
        return tick_hz / session["impedance_every"]
    return None


def run_hosts(d: Path, duration_s: float) -> None:
    cmd = [sys.executable, str(REPO / "scripts/netns-hosts"), "hold_ball", "--clock", "realtime"]
    cmd += ["--set", f"duration_s={duration_s}", "--record-path", str(d / "hosts.mcap")]
    cmd += ["--log-dir", str(d / "logs")]
    if subprocess.run(cmd, check=False, timeout=300).returncode not in (0, 1):  # 1: a failed
        raise SystemExit("error: the run across the hosts did not finish")  # grasp still counts


def relay_bytes(d: Path) -> dict[str, int]:
    """Bytes each relay direction carried: 'a->b', 'b->a', 'a->c', 'c->a'."""
    out = {}
    for h in "bc":
        text = (d / "logs" / f"delay-{h}a.log").read_text()
        for way, n in re.findall(r"(to|from) target: \d+ chunks, (\d+) bytes", text):
            link = f"{h}->a" if way == "to" else f"a->{h}"
            out[link] = out.get(link, 0) + int(n)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0])
    ap.add_argument("--duration", type=float, default=4.0, help="simulated s (default 4)")
    ap.add_argument("--run", type=Path, help="a netns-hosts run dir (hosts.mcap, logs/)")
    add_save_option(ap)
    a = ap.parse_args()
    d = a.run or Path(tempfile.mkdtemp(prefix="link_bandwidth-"))
    if a.run is None:
        run_hosts(d, a.duration)
    r = open_recording(d / "hosts.mcap")
    sizes: dict[str, list[int]] = collections.defaultdict(list)
    times: dict[str, list[int]] = collections.defaultdict(list)
    for key, t, _, data in r.messages():
        stream = keys.split(key)[1]
        sizes[stream].append(len(data))
        times[stream].append(t)
    rows = []
    for stream, ss in sorted(sizes.items()):
        ts = times[stream]
        hz = nominal_hz(r.session, stream)
        if hz is None:  # events, the verdict: as they came
            hz = (len(ts) - 1) / ((ts[-1] - ts[0]) / 1e9) if len(ts) > 2 else 0.0
        rows.append((stream, host_of(stream), hz, statistics.median(ss), len(ss), sum(ss)))
    relays = relay_bytes(d)
    # a->c carries every message sent on a or b once (the routers' health: 3 senders, 1 key)
    n_ac = sum(n for s, h, _, _, n, _ in rows if h != "c" and s != "health/router")
    p_ac = sum(p for s, h, _, _, _, p in rows if h != "c" and s != "health/router")
    overhead = (relays["a->c"] - p_ac) / n_ac
    print(f"run: {d}  duration {r.session_s(r.end_ns):.1f} s of session")
    print(f"relay a->c: {relays['a->c']} bytes for {n_ac} messages of {p_ac} payload bytes:")
    print(f"  Zenoh framing, declarations and keep-alives: {overhead:.1f} bytes per message\n")
    print(f"{'stream':28} {'from':>4} {'rate Hz':>8} {'bytes':>6} {'kbit/s':>8} {'+framing':>9}")
    for stream, h, hz, size, _, _ in rows:
        kb, kb_all = hz * size * 8 / 1e3, hz * (size + overhead) * 8 / 1e3
        print(f"{stream:28} {h:>4} {hz:8.1f} {size:6.0f} {kb:8.1f} {kb_all:9.1f}")
    links = {
        "a->b (boards -> coordinator)": lambda s, h: h == "a" and crosses_to_b(s),
        "b->a (coordinator -> boards, recorder)": lambda s, h: h == "b",
        "a->c (everything -> recorder)": lambda s, h: h != "c" and s != "health/router",
    }
    print()
    bw = {}  # link: (payload, with framing) kbit/s
    for name, crosses in links.items():
        sel = [(hz, size) for s, h, hz, size, _, _ in rows if crosses(s, h)]
        pay = sum(hz * size for hz, size in sel) * 8 / 1e3
        full = sum(hz * (size + overhead) for hz, size in sel) * 8 / 1e3
        print(f"{name:40} {pay:8.0f} kbit/s payload, {full:8.0f} kbit/s with framing")
        bw[name.split()[0]] = (pay, full)
    if a.save:
        pay, full = bw["a->c"]
        keep(
            "link_bandwidth",
            "bandwidth of a realtime hold_ball across three hosts: the link that carries "
            "everything to the recorder (a->c), with Zenoh's framing against the payload alone",
            figure=f"{full:.0f} kbit/s a->c with framing",
            baseline=f"{pay:.0f} kbit/s a->c payload",
            ratio=full / pay,
            extra={
                "framing_bytes_per_message": round(overhead, 1),
                **{f"{k} kbit/s (payload, framed)": [round(x) for x in v] for k, v in bw.items()},
            },
        )


if __name__ == "__main__":
    main()
