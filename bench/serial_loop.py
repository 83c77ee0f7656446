"""Benchmark: the command-to-reading round trip through a serial line vs the in-process
board, and the serial bytes per second per board against the link budget.

In one run on this machine, for each ``--modes`` (ascii, binary): a router, finger 0 as
bridge + pseudo-terminal + emulated board (``qddhand service foc --serial`` and ``qddhand
board-emulator``), finger 1 as today's foc service (the board simulated in-process), both
realtime. The bench plays physics (the rotors at rest, rotor state at 1 kHz) and the
coordinator: a torque step of +-``--torque`` Nm on both fingers every 100 ms (at a random
phase to the boards' 200 Hz monitor instants), commands at 200 Hz. Round trip: from the
command that starts a step (its t_ns, monotonic) to the arrival of the first reading of
that finger whose applied torque (K_t i_q) is past the step's midpoint. Bytes/s: the
bridge's counts of the line (health ``serial_rx_bytes``, ``serial_tx_bytes``) over the run,
against the worst-case budget (services/foc/link_budget.py, docs/serial_protocol.md §5) and
baud / 10.

    ./dev bench serial_loop [--duration 10] [--modes ascii,binary] [--baud 921600]
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import zenoh  # noqa: E402
from results import add_save_option, keep  # noqa: E402

from qddhand.hand_model.params import DEFAULT_PARAMS as P  # noqa: E402
from qddhand.launcher import free_port  # noqa: E402
from qddhand.proto import keys  # noqa: E402
from qddhand.proto import messages as m  # noqa: E402
from qddhand.services.foc.link_budget import budget, capacity_bps  # noqa: E402
from qddhand.services.shell.bus import zenoh_config  # noqa: E402
from qddhand.services.shell.config import resolve  # noqa: E402

HAND = "serialbench"
STEP_S = 0.1
READING_HZ = COMMAND_HZ = 200.0


class Stack:
    """The bench's processes; ``stop()`` ends them all (SIGTERM, then SIGKILL)."""

    def __init__(self, env: dict[str, str], logs: Path) -> None:
        self.env, self.logs, self.procs = env, logs, {}

    def start(self, name: str, *args: str) -> None:
        log = open(self.logs / f"{name}.log", "wb")  # noqa: SIM115 (owned by Popen)
        self.procs[name] = subprocess.Popen(
            [sys.executable, "-m", "qddhand", *args],
            env=self.env,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
        log.close()

    def wait_log(self, name: str, text: str, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        path = self.logs / f"{name}.log"
        while text not in path.read_text(errors="replace"):
            if self.procs[name].poll() is not None or time.monotonic() > deadline:
                raise SystemExit(f"{name} did not start:\n{path.read_text(errors='replace')}")
            time.sleep(0.05)

    def stop(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in self.procs.values():
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


class Driver:
    """Physics and the coordinator, as far as the boards can tell: rotor states at 1 kHz,
    torque steps at 200 Hz; every reading's arrival and every health message kept."""

    def __init__(self, session: zenoh.Session, torque_nm: float) -> None:
        self.s, self.torque_nm = session, torque_nm
        self.readings: dict[int, list[tuple[int, float]]] = {0: [], 1: []}
        self.steps: list[tuple[int, float, float]] = []  # (t_ns, from, to)
        self.health: dict[str, m.Health] = {}
        self.stop = threading.Event()
        self.rotor = session.declare_publisher(keys.rotor(HAND))
        self.cmds = [session.declare_publisher(keys.command(HAND, f)) for f in range(2)]
        for f in range(2):
            session.declare_subscriber(keys.encoder(HAND, f), lambda s, f=f: self._reading(f, s))
        session.declare_subscriber(keys.health_all(HAND), self._health)
        self.tokens = [session.liveliness().declare_token(keys.alive(HAND, n))
                       for n in ("physics", "coordinator")]  # fmt: skip

    def _reading(self, f: int, sample: zenoh.Sample) -> None:
        e = m.EncoderReading.decode(sample.payload.to_bytes())
        self.readings[f].append((time.monotonic_ns(), e.applied_torque_nm[0]))

    def _health(self, sample: zenoh.Sample) -> None:
        h = m.Health.decode(sample.payload.to_bytes())
        self.health[h.service] = h

    def physics(self) -> None:
        k, nxt = 0, time.monotonic()
        zero = ((0.0, 0.0), (0.0, 0.0))
        while not self.stop.is_set():
            self.rotor.put(
                m.RotorState(tick=k, t_ns=time.monotonic_ns(), angle_rad=zero, velocity_rad_s=zero)
                .encode()
            )  # fmt: skip
            k += 1
            nxt += 1e-3
            time.sleep(max(0.0, nxt - time.monotonic()))

    def coordinator(self, duration_s: float) -> None:
        k, nxt, level = 0, time.monotonic(), 0.0
        end = nxt + duration_s
        per_step = round(STEP_S * COMMAND_HZ)
        while time.monotonic() < end:
            if k % per_step == 0:  # at a random phase to the boards' monitor instants
                time.sleep(random.uniform(0.0, 1.0 / COMMAND_HZ))
                nxt = time.monotonic()
            t_ns = time.monotonic_ns()
            if k % per_step == 0:
                new = self.torque_nm if level <= 0 else -self.torque_nm
                self.steps.append((t_ns, level, new))
                level = new
            for f, pub in enumerate(self.cmds):
                cmd = m.TorqueCommand(
                    tick=k, t_ns=t_ns, finger=f, torque_nm=(level, 0.0), arm=k == 0
                )
                pub.put(cmd.encode())
            k += 1
            nxt += 1.0 / COMMAND_HZ
            time.sleep(max(0.0, nxt - time.monotonic()))

    def round_trips_ms(self, f: int) -> list[float]:
        """Per step after the first: first arrival past the step's midpoint, ms."""
        out = []
        readings = self.readings[f]
        for t_ns, old, new in self.steps[2:]:
            mid = 0.5 * (old + new)
            past = next((t for t, a in readings if t > t_ns and (a - mid) * (new - old) > 0), None)
            if past is not None and past - t_ns < STEP_S * 1e9:
                out.append((past - t_ns) * 1e-6)
        return out


def one_mode(mode: str, duration_s: float, baud: int, torque_nm: float, tmp: Path) -> dict:
    port = free_port()
    link = tmp / f"board0-{mode}.pty"
    env = {
        **os.environ,
        "QDD_HAND_ID": HAND,
        "QDD_CLOCK": "realtime",
        "QDD_CONNECT": f"tcp/127.0.0.1:{port}",
        "QDD_WATCHDOG_S": "0.2",
    }
    logs = tmp / mode
    logs.mkdir()
    stack = Stack(env, logs)
    try:
        stack.start("router", "service", "router")
        stack.wait_log("router", "listening")
        stack.start("board0", "board-emulator", "--finger", "0", "--pty", "--link", str(link))
        stack.wait_log("board0", "running")
        stack.start("foc0", "service", "foc", "--finger", "0", "--serial", str(link),
                    "--baud", str(baud), "--serial-mode", mode)  # fmt: skip
        stack.start("foc1", "service", "foc", "--finger", "1")
        stack.wait_log("foc0", "running")
        stack.wait_log("foc1", "running")
        cfg = resolve("bench", env={**env, "QDD_MODE": "client"})
        with zenoh.open(zenoh_config(cfg)) as session:
            drv = Driver(session, torque_nm)
            threading.Thread(target=drv.physics, daemon=True).start()
            time.sleep(0.5)  # the boards follow physics' rotor state
            h0 = drv.health.get("foc0")
            t0 = time.monotonic()
            drv.coordinator(duration_s)
            time.sleep(0.6)  # a health message after the last command
            h1, t1 = drv.health.get("foc0"), time.monotonic()
            drv.stop.set()
    finally:
        stack.stop()
    if h0 is None or h1 is None:
        raise SystemExit(f"no health from foc0; logs in {logs}")
    span_s = (h1.wall_ns - h0.wall_ns) * 1e-9 or (t1 - t0)
    rx = (h1.sent["serial_rx_bytes"] - h0.sent["serial_rx_bytes"]) / span_s
    tx = (h1.sent["serial_tx_bytes"] - h0.sent["serial_tx_bytes"]) / span_s
    return {
        "serial": drv.round_trips_ms(0),
        "in-process": drv.round_trips_ms(1),
        "rx_bps": rx,
        "tx_bps": tx,
        "refused": h1.sent["serial_refused"],
        "budget": budget(mode, P.motor.current_limit_a, READING_HZ, COMMAND_HZ),
    }


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--duration", type=float, default=10.0, help="seconds of steps per mode")
    ap.add_argument("--modes", default="ascii,binary", help="comma-separated: ascii, binary")
    ap.add_argument("--baud", type=int, default=921600, help="the bridge's baud rate")
    ap.add_argument("--torque", type=float, default=0.05, help="step amplitude, Nm")
    add_save_option(ap)
    a = ap.parse_args()
    results = {}
    with tempfile.TemporaryDirectory() as d:
        for mode in a.modes.split(","):
            print(f"{mode}: {a.duration:g} s of torque steps, finger 0 over the serial line, "
                  "finger 1 in-process ...", flush=True)  # fmt: skip
            results[mode] = one_mode(mode, a.duration, a.baud, a.torque, Path(d))
    cap = capacity_bps(a.baud)
    print(f"\nround trip, command -> reading past the step's midpoint (ms; {a.baud} baud)")
    print(f"{'mode':8s} {'path':11s} {'n':>4s} {'median':>7s} {'p90':>7s} {'max':>7s}")
    for mode, r in results.items():
        for path in ("serial", "in-process"):
            v = sorted(r[path])
            if not v:
                print(f"{mode:8s} {path:11s}    0 (no step seen)")
                continue
            p90 = v[min(len(v) - 1, int(0.9 * len(v)))]
            print(f"{mode:8s} {path:11s} {len(v):4d} {statistics.median(v):7.2f} {p90:7.2f} "
                  f"{v[-1]:7.2f}")  # fmt: skip
        extra = statistics.median(r["serial"]) - statistics.median(r["in-process"])
        print(f"{mode:8s} serial - in-process, medians: {extra:+.2f} ms")
    print(f"\nserial bytes/s per board (measured | worst-case budget | baud/10 = {cap:.0f})")
    for mode, r in results.items():
        b = r["budget"]
        up = f"{r['rx_bps']:7.0f} | {b.up_bps:7.0f} | {100 * r['rx_bps'] / cap:5.1f} %"
        down = f"{r['tx_bps']:6.0f} | {b.down_bps:6.0f} | {100 * r['tx_bps'] / cap:5.1f} %"
        print(f"{mode:8s} board->host {up}   host->board {down}   refused {r['refused']}")
    if a.save:
        rt = {  # mode: median round trip (serial, in-process), ms
            mode: (statistics.median(r["serial"]), statistics.median(r["in-process"]))
            for mode, r in results.items()
        }
        head, (ser, inproc) = next(iter(rt.items()))  # the first of --modes
        keep(
            "serial_loop",
            "command-to-reading round trip through the serial bridge and an emulated board "
            "against the in-process board, the same torque steps",
            figure=f"{ser:.2f} ms round trip (serial, {head}, {a.baud} baud)",
            baseline=f"{inproc:.2f} ms round trip (in-process board)",
            ratio=ser / inproc,
            extra={
                **{f"{m} serial - in-process, ms": round(s - i, 2) for m, (s, i) in rt.items()},
                **{
                    f"{m} board->host % of baud/10": round(100 * r["rx_bps"] / cap, 1)
                    for m, r in results.items()
                },
            },
        )


if __name__ == "__main__":
    main()
