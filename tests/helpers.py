"""Helpers shared by the tests (import them from here, never from conftest or from another
test module): starting and finding the processes of a test, running scenarios and CLI
commands, Zenoh clients, malformed payloads."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from types import SimpleNamespace

import zenoh

from qddhand.launcher import RunOptions, free_port, run
from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.services.shell import pacer
from qddhand.services.shell.bus import open_session
from qddhand.services.shell.config import resolve
from qddhand.services.shell.node import Tick

REPO = Path(__file__).resolve().parents[1]


def processes_with_env(var: str, value: str) -> list[int]:
    """PIDs whose environment has ``var=value`` (how a test finds every process it started)."""
    needle = f"{var}={value}".encode()
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            if needle in (d / "environ").read_bytes().split(b"\0"):
                out.append(int(d.name))
        except OSError:
            continue
    return out


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def wait_for(pred, timeout_s: float, what: str, interval_s: float = 0.05):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(interval_s)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")


def qddhand(*args: str, env: dict | None = None, **kw) -> subprocess.Popen:
    """Start ``qddhand ARGS`` (the venv's interpreter) in the background."""
    return subprocess.Popen(
        [sys.executable, "-m", "qddhand", *args],
        cwd=REPO,
        env={**os.environ, **(env or {})},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        **kw,
    )


def qddhand_done(
    *args: str, cwd: Path = REPO, env: dict | None = None, timeout_s: float = 180
) -> subprocess.CompletedProcess:
    """``qddhand ARGS`` (the venv's interpreter) run to its end, stdout and stderr apart;
    ``env``: the whole environment (default: this process's)."""
    return subprocess.run(
        [sys.executable, "-m", "qddhand", *args],
        cwd=cwd,
        env=os.environ if env is None else env,
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )


def start_run(
    hand_id: str,
    port: int,
    log_dir: Path,
    *args: str,
    scenario: str = "press",
    env: dict | None = None,
) -> subprocess.Popen:
    """``qddhand run SCENARIO`` on its own hand id and port, in the background; returns once
    physics runs its loop. ``env``: more environment (e.g. ``QDD_MODE``)."""
    p = qddhand(
        "run",
        scenario,
        "--hand-id",
        hand_id,
        "--port",
        str(port),
        "--log-dir",
        str(log_dir),
        *args,
        env=env,
    )
    log = log_dir / "physics.log"
    wait_for(lambda: log.exists() and "running" in log.read_text(), 30, "the run to start")
    return p


def run_and_act(
    hand_id: str, port: int, log_dir: Path, act, *args: str, timeout_s: float = 120
) -> tuple[int, str]:
    """:func:`start_run` with ARGS, then ``act(lines)`` (the stdout lines so far, growing)
    while it runs: (exit code, stdout). The run is killed if it outlives ``timeout_s``."""
    p = start_run(hand_id, port, log_dir, *args)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(p.stdout), daemon=True)
    reader.start()
    try:
        act(lines)
        code = p.wait(timeout=timeout_s)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=10)
    reader.join(10)
    return code, "".join(lines)


@contextlib.contextmanager
def realtime_run(
    hand_id: str,
    port: int,
    log_dir: Path,
    duration_s: float,
    record: str = "",
    *,
    scenario: str = "press",
    env: dict | None = None,
    extra_args: tuple[str, ...] = (),
):
    """A realtime ``qddhand run SCENARIO`` in the background, killed at the end whatever
    happens; yields (process, recording path or None). ``extra_args``: more ``run``
    arguments (e.g. ``-f compose.yaml -f overlay.yaml``)."""
    rec = log_dir / record if record else None
    out = ["--record-path", str(rec)] if rec else ["--no-record"]
    p = start_run(
        hand_id,
        port,
        log_dir,
        "--clock",
        "realtime",
        "--set",
        f"duration_s={duration_s}",
        *out,
        *extra_args,
        scenario=scenario,
        env=env,
    )
    try:
        yield p, rec
    finally:
        p.kill()
        p.wait()


def secure_client(port: int, env: dict, ident: str = "operator") -> zenoh.Session:
    """A secured session as ``ident`` (its credentials in ``env``'s QDD_CERTS; ``env``: the
    QDD_* settings of the secure profile), a client of the router on 127.0.0.1:``port``."""
    conn = {"QDD_IDENTITY": ident, "QDD_CONNECT": f"tcp/127.0.0.1:{port}"}
    return open_session(resolve("operator", env={**env, **conn}))


def client(port: int) -> zenoh.Session:
    """A test's own Zenoh client session to the stack's router."""
    conf = zenoh.Config.from_json5(
        '{mode: "client", scouting: {multicast: {enabled: false}, gossip: {enabled: false}}}'
    )
    conf.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{port}"]')
    return zenoh.open(conf)


def client_when_up(port: int, timeout_s: float = 20) -> zenoh.Session:
    def attempt():
        try:
            return client(port)
        except zenoh.ZError:
            return None

    return wait_for(attempt, timeout_s, f"a router on port {port}")


def service_pid(hand_id: str, needle: str) -> int | None:
    """The PID of the test's process whose command line contains ``needle``."""
    for pid in processes_with_env("QDD_HAND_ID", hand_id):
        if needle in cmdline(pid):
            return pid
    return None


def left_behind(hand_ids, grace_s: float = 3.0) -> list[str]:
    """Command lines of the processes of ``hand_ids`` still there after ``grace_s`` (then
    killed): a test of several hands asserts there are none."""
    deadline = time.monotonic() + grace_s
    while True:
        left = [p for h in hand_ids for p in processes_with_env("QDD_HAND_ID", h)]
        if not left or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    lines = [cmdline(p) for p in left]
    for pid in left:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    return lines


def run_scenario(
    name: str,
    hand_id: str,
    tmp_path: Path,
    *sets: str,
    tag: str = "run",
    record: bool = True,
    clock: str = "lockstep",
    **opts,
):
    """Run a scenario on a local stack in-process (the launcher); recorded under tmp_path.
    ``opts``: more RunOptions (e.g. profile, certs)."""
    res = run(
        RunOptions(
            scenario=name,
            hand_id=hand_id,
            sets=sets,
            clock=clock,
            record=record,
            record_path=str(tmp_path / f"{tag}.mcap") if record else "",
            log_dir=str(tmp_path / f"logs-{tag}"),
            quiet=True,
            **opts,
        ),
        out=lambda s: None,
    )
    assert res.failed == "", f"run failed: {res.failed} (logs {res.log_dir})"
    assert res.verdict is not None
    return res


def recorded_run(scenario: str, d: Path, *args: str) -> Path:
    """``qddhand run SCENARIO ARGS`` in a subprocess (it must pass), recorded to
    ``d/SCENARIO.mcap`` with its logs in ``d/logs``; the recording."""
    path = d / f"{scenario}.mcap"
    argv = ["run", scenario, *args, "--record-path", str(path), "--log-dir", str(d / "logs")]
    r = subprocess.run(
        [sys.executable, "-m", "qddhand", *argv],
        check=False,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    return path


def run_cli(argv):
    """Run one of the recording subcommands (recorder.cli) in-process; its exit code."""
    import argparse

    from qddhand.recorder.cli import add_commands

    p = argparse.ArgumentParser(prog="qddhand")
    add_commands(p.add_subparsers(dest="command", required=True))
    a = p.parse_args([str(x) for x in argv])
    return a.fn(a)


@contextlib.contextmanager
def standalone_router(log_path: Path, *args: str, env: dict | None = None):
    """``qddhand service router ARGS`` on a free loopback port, stopped at the end whatever
    happens; yields its port once it listens."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "qddhand", "service", "router", "--connect", endpoint, *args],
            cwd=REPO,
            env={**os.environ, **(env or {})},
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
    try:

        def listening() -> bool:
            assert proc.poll() is None, f"router exited with {proc.returncode}"
            with socket.socket() as s:
                s.settimeout(0.2)
                return s.connect_ex(("127.0.0.1", port)) == 0

        wait_for(listening, 15, "the router to listen")
        wait_for(lambda: "listening" in log_path.read_text(errors="replace"), 15, "router up")
        yield port
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)


_ACL_LINE = re.compile(
    r"ThreadId\((\d+)\) zenoh::net::routing::interceptor::access_control: (.*)$", re.M
)
_DECISION = re.compile(
    r"(?:Using cached result: )?(\w+) (?:on \S*(?:CertCommonName|Username)\(([^)]+)\)\S* )?"
    r"is (authorized|unauthorized) to (.+) on (\S+)$"
)


def acl_decisions(log: Path) -> Counter[tuple[str, str, str, str]]:
    """The ACL decisions a router logged on the messages it received or sent, counted by
    (identity, authorized|unauthorized, message and flow, key); the identity: the session's
    certificate common name or user name, else its zid. Left out: the permissions
    of every message kind it computes once for a key a session declares (the lines after
    "caching permissions for", up to the last kind, Declare Liveliness Subscriber)."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", log.read_text())
    who: dict[str, str] = {}
    caching: set[str] = set()  # threads computing a key's permissions
    out: Counter[tuple[str, str, str, str]] = Counter()
    for thread, msg in _ACL_LINE.findall(text):
        if "caching permissions for" in msg:
            caching.add(thread)
        elif d := _DECISION.match(msg):
            zid, ident, verdict, what, key = d.groups()
            if ident:
                who[zid] = ident
            if thread not in caching:
                out[(who.get(zid, zid), verdict, what, key)] += 1
            elif what.startswith("Declare Liveliness Subscriber"):
                caching.discard(thread)
    return out


def acl_denied(log: Path) -> set[tuple[str, str, str, str]]:
    """:func:`acl_decisions`' keys of the messages a router's ACL denied."""
    return {d for d in acl_decisions(log) if d[1] == "unauthorized"}


BALL_REST_Z_M = 0.18  # the ball's centre resting on its stand (scenarios/hold_ball.toml)


def holds_ball(truth: m.GroundTruth) -> bool:
    """Ground truth: the ball off its stand, every fingertip pressing on it."""
    (ball,) = (o for o in truth.objects if o.name == "ball")
    return ball.position_m[2] - BALL_REST_Z_M > 0.001 and min(truth.finger_contact_force_n) > 0.5


def phase_changes(res) -> list[str]:
    """The coordinator's phase changes (``old -> new``) of a run, in order."""
    return [e.detail for e in res.events if e.kind == m.EventKind.PHASE]


def board_reading(
    finger: int,
    t_ns: int,
    *,
    tick: int = 0,
    counts: tuple[int, int] = (0, 0),
    applied_torque_nm: tuple[float, float] = (0.0, 0.0),
) -> m.EncoderReading:
    """A board's report with its motors at rest and cool (what varies: the arguments)."""
    return m.EncoderReading(
        tick=tick,
        t_ns=t_ns,
        finger=finger,
        counts=counts,
        velocity_rad_s=(0.0, 0.0),
        i_q_a=(0.0, 0.0),
        i_d_a=(0.0, 0.0),
        bus_current_a=0.0,
        winding_temp_c=(25.0, 25.0),
        status=0,
        applied_torque_nm=applied_torque_nm,
    )


def record_lockstep_tick(w, k: int, encs, coordinator, every: int, *, record_encoders=True) -> None:
    """Into SessionWriter ``w`` (hand h0): tick ``k``'s encoder readings ``encs`` (unless
    ``record_encoders`` is false) and, at impedance ticks, the commands ``coordinator``
    computes from them: a hand-made lockstep session for resim."""
    if record_encoders:
        for e in encs:
            w.record(keys.encoder("h0", e.finger), e.encode(), time.time_ns(), None)
    if k % every == 0:
        for c in coordinator.step(k, encs).commands:
            w.record(keys.command("h0", c.finger), c.encode(), time.time_ns(), None)


class RecordedPublisher:
    """A publisher stand-in that keeps what is put on it (``sent``)."""

    def __init__(self, key: str) -> None:
        self.key, self.sent = key, []

    def put(self, msg) -> None:
        self.sent.append(msg)


def health_msg(**kw) -> m.Health:
    """A health message of a running foc0 (``kw``: other fields)."""
    base = dict(
        tick=1,
        t_ns=1,
        service="foc0",
        state="running",
        loop_hz=1000.0,
        period_p50_us=1000.0,
        period_p99_us=1100.0,
        period_max_us=1500.0,
        deadline_misses=0,
        rejected=4,
        queue_drops=0,
        input_age_p50_us=1500.0,
        input_age_p99_us=4200.0,
        input_age_max_us=12300.0,
        rejected_stale=3,
        sent={},
        wall_ns=1,
        cpu_s=2.0,
        cpu_pct=28.6,
    )
    return m.Health(**{**base, **kw})


def node_context(bus, scenario, params):
    """A NodeContext on ``bus`` (a RecordingBus) in compose.yaml's graph for ``params``'
    fingers: what a node's constructor takes."""
    from qddhand.services.shell.context import NodeContext
    from qddhand.services.shell.topology import service_graph

    graph = service_graph("", (), params.n_fingers)
    return NodeContext(bus, bus.log, graph, scenario, params)


class RecordingBus:
    """What a node's constructor and step use of the bus, without Zenoh: publishers that
    record (``pubs[key].sent``), a queryable with nothing pending, refusals counted in
    ``rejected`` (``reasons``). ``cfg``: hand ``hn``, realtime, compose.yaml's graph, plus
    ``cfg_extra``."""

    def __init__(self, name: str, **cfg_extra) -> None:
        self.name = name
        base = {
            "hand_id": "hn",
            "clock": "realtime",
            "graph": "",
            "serial_boards": False,
            "finger": None,
        }
        self.cfg = SimpleNamespace(**{**base, **cfg_extra})
        self.log = SimpleNamespace(warning=lambda *a, **k: None, info=lambda *a, **k: None)
        self.pubs: dict[str, RecordedPublisher] = {}
        self.rejected = 0
        self.reasons: list[str] = []

    def publisher(self, key: str, remote_only: bool = False) -> RecordedPublisher:
        return self.pubs.setdefault(key, RecordedPublisher(key))

    def queryable(self, key: str):
        return SimpleNamespace(key=key, drain=list)

    def reject(self, key: str, err: Exception) -> None:
        self.rejected += 1
        self.reasons.append(str(err))


def node_tick(node, k: int, now_s: float, fresh: dict, latest: dict, *, received_s=None, **kw):
    """A realtime Tick for stepping ``node`` by hand at ``now_s`` (stamped on it)."""
    received = {i.name: [received_s or now_s] * len(i.fingers) for i in node.inputs}
    return Tick(
        k=k,
        t_ns=round(now_s * 1e9),
        t_next_ns=round(now_s * 1e9),
        now_s=now_s,
        fresh=fresh,
        latest=latest,
        received_s=received,
        **kw,
    )


def fifo_permitted() -> bool:
    """Whether this process may use SCHED_FIFO (the launcher's probe, on a passing thread)."""
    return not pacer.fifo_permitted(1)


def rss_kib(pid: int) -> int:
    """Resident memory of process ``pid``, KiB (0 once it has ended)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return 0
    return int(re.search(r"^VmRSS:\s+(\d+) kB", status, re.M).group(1))
