"""The open graph (issue 27): compose overlays that add, rename or replace nodes, user nodes
with their own message types recorded with their schemas, a realtime node that joins a
running stack, and the one-line refusal of a bad graph before any process starts."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import signal
import statistics
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import jsonschema
import pytest
from helpers import (
    REPO,
    client_when_up,
    processes_with_env,
    qddhand,
    qddhand_done,
    realtime_run,
    secure_client,
    service_pid,
    wait_for,
)
from live import Live, first_event, hold_the_ball, stop_run
from mcap.reader import make_reader

from qddhand.launcher import free_port
from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.recorder.reader import open_recording
from qddhand.recorder.tools import canonical_payload, digest

COMPOSE = REPO / "compose.yaml"
SLIP = "examples/slip_detector"
PD = "examples/my_controller"
SLIP_KEY = "slip/estimate"
FOCS = keys.foc_services(2)
SAFE_NS = 100_000_000  # the bound: the boards in the safe state within 100 ms
CURRENT_SETTLE_NS = 5_000_000  # the current loop takes a few ticks to reach zero torque


def run_args(scenario: str, hand_id: str, d: Path, tag: str, *files: str) -> list[str]:
    """The arguments of a recorded lockstep ``qddhand run`` (``files``: its -f overlays)."""
    f = [x for path in files for x in ("-f", path)]
    f = ["-f", str(COMPOSE), *f] if files else []
    return [
        "run",
        scenario,
        *f,
        "--hand-id",
        hand_id,
        "--port",
        str(free_port()),
        "--record-path",
        str(d / f"{tag}.mcap"),
        "--log-dir",
        str(d / f"logs-{tag}"),
    ]


def runs_in_parallel(*argvs: list[str], timeout_s: float = 240) -> list[tuple[int, str]]:
    """Each ``qddhand ARGV`` in the background at once; (exit code, output) of each."""
    procs = [qddhand(*a) for a in argvs]
    try:
        outs = [p.communicate(timeout=timeout_s)[0] for p in procs]
        return [(p.returncode, out) for p, out in zip(procs, outs, strict=True)]
    finally:
        for p in procs:
            p.kill()
            p.wait()


def channel_digest(path: Path, wanted) -> str:
    """recorder.tools.digest's hash over the channels of ``wanted`` only (same order, same
    canonical payloads)."""
    items = sorted(
        (key, log_ns, canonical_payload(data))
        for key, log_ns, _, data in open_recording(path).messages(list(wanted))
    )
    h = hashlib.sha256()
    for key, log_ns, data in items:
        k = key.encode()
        h.update(struct.pack("<I", len(k)) + k + struct.pack("<QI", log_ns, len(data)) + data)
    return h.hexdigest()


def not_health(rec) -> list[str]:
    """The channels digest hashes (every one but health)."""
    return [k for k, ch in rec.channels.items() if ch.msg_type is not m.Health]


def example_module(path: str):
    """An example's module, loaded from its file (not put on sys.path)."""
    spec = importlib.util.spec_from_file_location(f"example_{Path(path).stem}", REPO / path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def suffixes(rec, hand_id: str) -> dict[str, int]:
    """Message counts per channel, by key under hand/ID/."""
    return {keys.split(k)[1]: n for k, n in rec.counts.items() if keys.split(k)[0] == hand_id}


# ------------------------------------------------------------------- lockstep overlays


@pytest.mark.stack
def test_slip_detector_is_recorded_with_its_schema_and_changes_nothing_else(hand_id, tmp_path):
    """hold_ball with the slip detector overlay, twice, and without it, at once (three
    stacks on their own ports): the detector's user stream is recorded with its JSON
    Schema, every 10th tick for every finger; info and the Foxglove export show it; the two
    runs with it digest the same, and without the user stream the same as the run without
    the detector: a node that only reads changes nothing of the loop."""
    overlay = str(REPO / SLIP / "compose.yaml")
    results = runs_in_parallel(
        run_args("hold_ball", hand_id, tmp_path, "a1", overlay),
        run_args("hold_ball", hand_id, tmp_path, "a2", overlay),
        run_args("hold_ball", hand_id, tmp_path, "c"),
    )
    for code, out in results:
        assert code == 0 and "verdict: PASS" in out, out
    a1, a2, c = (tmp_path / f"{t}.mcap" for t in ("a1", "a2", "c"))
    ra, rc = open_recording(a1), open_recording(c)
    key = keys.user_stream(hand_id, SLIP_KEY)
    ch = ra.channels[key]
    assert ch.user and ch.schema_name == "qddhand.slip_estimate"
    assert ra.user_channels == [key] and not rc.user_channels
    # one estimate per finger every 10th tick of the run (its ticks: finger 0's readings)
    n_ticks = ra.counts[keys.encoder(hand_id, 0)]
    assert n_ticks == 3000  # hold_ball: 3 s at 1 kHz
    assert ch.count == n_ticks // 10 * ra.n_fingers == 600
    fields = set(example_module(f"{SLIP}/slip.py").SlipEstimate.json_schema()["required"])
    got = [x.to_dict() for _, _, x in ra.decoded([key])]
    assert all(set(d) | {"v"} == fields for d in got), fields
    assert sorted((d["tick"], d["finger"]) for d in got) == [
        (k, f) for k in range(0, n_ticks, 10) for f in range(ra.n_fingers)
    ]
    assert all(d["t_ns"] == d["tick"] * 1_000_000 for d in got)  # lockstep: control time
    with open(a1, "rb") as f:  # the mcap library's own reader: the schema as recorded
        schema, channel, _ = next(make_reader(f).iter_messages(topics=[key]))
    assert (schema.name, schema.encoding, channel.message_encoding) == (
        "qddhand.slip_estimate",
        "jsonschema",
        "msgpack",
    )
    assert set(json.loads(schema.data)["required"]) == fields
    # info lists it as a user stream
    r = qddhand_done("info", str(a1))
    assert r.returncode == 0, r.stderr
    (line,) = [ln for ln in r.stdout.splitlines() if ln.split()[:1] == [key]]
    assert line.split()[1:3] == ["qddhand.slip_estimate", "600"] and line.endswith("user")
    # the Foxglove export carries it as JSON with its JSON Schema
    fox = tmp_path / "fox.mcap"
    r = qddhand_done("export", "--foxglove", str(a1), "-o", str(fox))
    assert r.returncode == 0, r.stdout + r.stderr
    with open(fox, "rb") as f:
        msgs = [(s, c_, json.loads(x.data)) for s, c_, x in make_reader(f).iter_messages([key])]
    assert len(msgs) == 600
    schema, channel, _ = msgs[0]
    assert (schema.name, schema.encoding, channel.message_encoding) == (
        "qddhand.slip_estimate",
        "jsonschema",
        "json",
    )
    spec = json.loads(schema.data)
    assert set(spec["required"]) == fields
    for _, _, d in msgs[::50]:
        jsonschema.validate(d, spec)
    # the same run twice: the same digest
    assert digest(a1) == digest(a2)
    # without the user stream (health never counts) run A is run C
    assert channel_digest(a1, not_health(ra)) == digest(a1)  # (the library's hash, reproduced)
    builtin = [k for k in not_health(ra) if k != key]
    assert sorted(builtin) == sorted(not_health(rc))
    assert channel_digest(a1, builtin) == digest(c)


@pytest.mark.stack
def test_the_coordinator_renamed_still_runs_press(hand_id, tmp_path, press_recording):
    """An overlay drops `coordinator` and adds `ctl`, the same service under another node
    name: the graph shows ctl as the commands' publisher and press passes; the recording
    is a normal press recording's with ctl's event and health in place of the
    coordinator's, the same messages per stream (health is wall-timed: present, not
    counted)."""
    overlay = tmp_path / "ctl.yaml"
    overlay.write_text(
        f"""services:
  coordinator: {{ profiles: [off] }}
  ctl:
    extends: {{ file: {COMPOSE}, service: coordinator }}
    command: [qddhand, service, coordinator, --node-name, ctl]
    healthcheck: {{ test: [CMD, qddhand, health, ctl] }}
    profiles: !reset []
    x-qddhand: !override
      barrier: true
      inputs: {{ finger/*/encoder: encoder }}
      outputs: {{ finger/*/command: command, coordinator/state: state }}
      serves: [control]
"""
    )
    g = qddhand_done("graph", "-f", str(COMPOSE), "-f", str(overlay), timeout_s=60)
    assert g.returncode == 0, g.stderr
    lines = g.stdout.splitlines()
    assert "  finger/*/command  ctl -> foc0, foc1" in lines, g.stdout
    assert not [ln for ln in lines if ln.startswith("coordinator ")], g.stdout
    r = qddhand_done(*run_args("press", hand_id, tmp_path, "ctl", str(overlay)))
    assert r.returncode == 0 and "verdict: PASS" in r.stdout, r.stdout + r.stderr
    renamed = suffixes(open_recording(tmp_path / "ctl.mcap"), hand_id)
    normal = suffixes(open_recording(press_recording), "h0")
    rename = {"event/coordinator": "event/ctl", "health/coordinator": "health/ctl"}
    expected = {rename.get(k, k): n for k, n in normal.items()}
    assert set(renamed) == set(expected)
    assert {k: n for k, n in renamed.items() if not k.startswith("health/")} == {
        k: n for k, n in expected.items() if not k.startswith("health/")
    }


@pytest.mark.stack
def test_my_controller_replaces_the_coordinator(hand_id, tmp_path):
    """press with the joint-space PD node in place of the coordinator: judged (a joint PD
    misses the Cartesian 1 N by ~7%: a FAIL is expected), the boards took pd's commands
    (one per 5 ticks per finger) and the scale felt them (0.85 .. 1.1 N)."""
    overlay = str(REPO / PD / "compose.yaml")
    r = qddhand_done(*run_args("press", hand_id, tmp_path, "pd", overlay))
    assert r.returncode in (0, 1) and "verdict: " in r.stdout, r.stdout + r.stderr
    rec = open_recording(tmp_path / "pd.mcap")
    got = suffixes(rec, hand_id)
    assert "event/coordinator" not in got and "health/coordinator" not in got, got
    assert "coordinator/state" not in got and got["health/pd"] > 0
    n_ticks = got["finger/0/encoder"]
    for f in range(2):
        commands = [c for _, _, c in rec.decoded([keys.command(hand_id, f)])]
        assert len(commands) == n_ticks // 5, (f, len(commands))
        assert [c.tick for c in commands] == list(range(0, n_ticks, 5))
        assert commands[0].arm and not any(c.arm for c in commands[1:])
    force = rec.outcome["metrics"]["force_mean_n"]
    assert 0.85 < force < 1.1, force


# --------------------------------------------------------------------------- realtime


@pytest.fixture
def watchdog_with_margin(monkeypatch):
    """As in test_stack_realtime: a 75 ms watchdog keeps this 2-core VM's occasional 50 ms
    stalls from tripping it while a kill still trips it within 100 ms."""
    monkeypatch.setenv("QDD_WATCHDOG_S", "0.075")


def lines_until(p: subprocess.Popen, needle: str, timeout_s: float) -> str:
    """``p``'s output (text, stdout and stderr merged) up to and including the first line
    that holds ``needle``; an AssertionError with what it said if none comes in time."""
    got: list[str] = []
    done = threading.Event()

    def read() -> None:
        for line in p.stdout:
            got.append(line)
            if needle in line:
                break
        done.set()

    threading.Thread(target=read, daemon=True).start()
    assert done.wait(timeout_s) and needle in "".join(got[-1:]), "".join(got)
    return "".join(got)


@pytest.mark.stack
@pytest.mark.serial  # realtime timing: nothing beside it
@pytest.mark.usefixtures("watchdog_with_margin")
def test_sigkill_of_my_controller_brings_the_boards_to_zero_torque_within_100ms(
    hand_id, port, tmp_path
):
    """Realtime press with the PD node as the controller: once its commands drive the
    boards, SIGKILL it. Each board's watchdog trips within 100 ms of the kill (its event,
    on the senders' monotonic clock as recorded) and its motors apply zero torque after."""
    overlay = ("-f", str(COMPOSE), "-f", str(REPO / PD / "compose.yaml"))
    with realtime_run(hand_id, port, tmp_path, 60, "pd.mcap", extra_args=overlay) as (p, rec):
        with client_when_up(port) as s:
            live = Live(s, hand_id)
            wait_for(lambda: "pd" in live.health, 20, "pd's health")
            wait_for(lambda: live.applied_nm() > 1e-3, 20, "pd's torque on finger 0's board")
            pid = service_pid(hand_id, f"node {PD}/pd.py")
            assert pid is not None
            kill_ns = time.monotonic_ns()
            os.kill(pid, signal.SIGKILL)
            wait_for(
                lambda: all(live.event(n, m.EventKind.WATCHDOG, after_ns=kill_ns) for n in FOCS),
                10,
                "both boards' watchdogs",
            )
            live.wait_truth_s(0.2, "the boards at zero torque for a while")
        stop_run(p)
    r = open_recording(rec)
    assert keys.health(hand_id, "pd") in r.channels
    events = [e for _, _, e in r.decoded([keys.event(hand_id, n) for n in FOCS])]
    delays = {}
    for f, n in enumerate(FOCS):
        before = [a for _, _, a in r.decoded([keys.encoder(hand_id, f)]) if a.t_ns < kill_ns]
        # pd drove the board: finger 0 presses, finger 1 holds its pose against gravity
        driven = max(abs(x) for a in before[-200:] for x in a.applied_torque_nm)
        assert driven > (1e-3 if f == 0 else 1e-4), (n, driven)
        trip = first_event(events, n, m.EventKind.WATCHDOG, after_ns=kill_ns)
        assert trip is not None, events
        delays[n] = trip.t_ns - kill_ns
        late = [
            abs(x)
            for _, _, a in r.decoded([keys.encoder(hand_id, f)])
            if a.t_ns > trip.t_ns + CURRENT_SETTLE_NS
            for x in a.applied_torque_nm
        ]
        assert late and max(late) < 0.01, (n, max(late))
        assert statistics.median(late) < min(1e-3, driven / 10), (n, driven, late)
    print({n: f"{d / 1e6:.1f} ms" for n, d in delays.items()})
    assert all(0 < d < SAFE_NS for d in delays.values()), delays


@pytest.mark.stack
@pytest.mark.serial  # realtime timing: nothing beside it
@pytest.mark.usefixtures("watchdog_with_margin")
def test_a_realtime_node_joins_a_running_stack_and_leaves_without_harm(hand_id, port, tmp_path):
    """A realtime hold_ball, the ball held: the slip detector, declared in no graph, joins
    (`qddhand node`), reports health and shows in `qddhand status`; SIGKILLed, it leaves
    the grasp untouched (no fault, no watchdog). Its stream is recorded from its join."""
    connect = ("--hand-id", hand_id, "--connect", f"tcp/127.0.0.1:{port}")
    with realtime_run(hand_id, port, tmp_path, 60, "join.mcap", scenario="hold_ball") as (p, rec):
        with client_when_up(port) as s:
            live = Live(s, hand_id)
            hold_the_ball(live, s, hand_id)
            join_wall_ns, join_ns = time.time_ns(), time.monotonic_ns()
            argv = ["node", f"{SLIP}/slip.py:SlipDetector", "--clock", "realtime", *connect]
            node = subprocess.Popen(
                [sys.executable, "-m", "qddhand", *argv, "--scenario", "hold_ball"],
                cwd=REPO,
                env={**os.environ, "QDD_HAND_ID": hand_id},  # (found if left behind)
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                start_new_session=True,
            )
            try:
                wait_for(lambda: "slip_detector" in live.health, 30, "the node's health")
                status = qddhand_done("status", "--once", *connect, timeout_s=30)
                assert status.returncode == 0, status.stdout + status.stderr
                rows = {ln.split()[0]: ln.split() for ln in status.stdout.splitlines()[1:]}
                assert "slip_detector" in rows, status.stdout
                assert rows["slip_detector"][1:3] == ["running", "yes"], status.stdout
                os.killpg(node.pid, signal.SIGKILL)
                node.wait(timeout=10)
            finally:
                if node.poll() is None:
                    os.killpg(node.pid, signal.SIGKILL)
                out, _ = node.communicate(timeout=10)
            assert node.returncode == -signal.SIGKILL, out
            live.wait_truth_s(1.0, "a second after the node left")
            assert live.grasped()
            assert not live.trips(join_ns), live.trips(join_ns)
        stop_run(p)
    r = open_recording(rec)
    key = keys.user_stream(hand_id, SLIP_KEY)
    assert r.channels[key].schema_name == "qddhand.slip_estimate"
    stamped = [(log_ns, e) for _, log_ns, e in r.decoded([key])]
    assert stamped and stamped[0][0] > join_wall_ns
    assert all(e.t_ns > join_ns for _, e in stamped)
    # recorded from its first estimates on: the first within a second of its first health
    assert stamped[0][0] < live.first_health_wall_ns["slip_detector"] + 1e9
    assert len({e.finger for _, e in stamped}) == 2
    trips = (m.EventKind.FAULT, m.EventKind.WATCHDOG)
    events = [e for _, _, e in r.decoded([k for k in r.channels if "/event/" in k])]
    assert not [e for e in events if e.kind in trips and e.t_ns > join_ns], events


@pytest.mark.stack
@pytest.mark.serial  # realtime timing: nothing beside it
@pytest.mark.usefixtures("watchdog_with_margin")
def test_in_the_secure_profile_a_node_without_credentials_gets_nothing(
    hand_id, port, tmp_path, credentials
):
    """A secured realtime hold_ball, the ball held: the slip detector joins with no
    credentials of its own (it is in no graph the router admits: it authenticates as
    operator and says so in one warning) and then as ``guest`` (signed by the project CA,
    in no ACL subject). Neither reaches anything: no estimate, health or token of it is
    recorded or seen, no service refused a message (nothing reached one), the grasp holds."""
    secure = ("--profile", "secure", "--certs", str(credentials))
    connect = ("--hand-id", hand_id, "--connect", f"tcp/127.0.0.1:{port}", *secure)
    env = {"QDD_PROFILE": "secure", "QDD_CERTS": str(credentials)}
    with realtime_run(
        hand_id, port, tmp_path, 60, "sec.mcap", scenario="hold_ball", extra_args=secure
    ) as (p, rec):
        with secure_client(port, env) as s:
            live = Live(s, hand_id)
            hold_the_ball(live, s, hand_id)
            join_ns = time.monotonic_ns()
            argv = ["node", f"{SLIP}/slip.py:SlipDetector", "--clock", "realtime", *connect]
            argv += ["--scenario", "hold_ball", "--set", "duration_s=60"]
            for who in ((), ("--identity", "guest")):
                node = qddhand(*argv, *who, env={"QDD_HAND_ID": hand_id})
                try:
                    head = lines_until(node, 'msg="running"', 30)  # built, connected, stepping
                    live.wait_truth_s(0.5, "the node stepping for half a second")
                    assert node.poll() is None, head
                    node.send_signal(signal.SIGTERM)
                    out = head + node.communicate(timeout=20)[0]
                finally:
                    node.kill()
                    node.wait()
                assert node.returncode == 0, out
                warned = "authenticates as operator, which publishes nothing" in out
                assert warned == (not who), out
            assert "slip_detector" not in live.health
            live.wait_truth_s(0.5, "half a second after the nodes left")
            assert live.grasped() and not live.trips(join_ns), live.trips(join_ns)
        stop_run(p)
    r = open_recording(rec)
    assert keys.user_stream(hand_id, SLIP_KEY) not in r.channels
    assert keys.health(hand_id, "slip_detector") not in r.channels
    last = {h.service: h for _, _, h in r.decoded([k for k in r.channels if "/health/" in k])}
    assert all(h.rejected == 0 for h in last.values()), last


# ------------------------------------------------------------- a bad graph: one line

NODES = '''
from qddhand.api import Node, messages


class NotANode:
    """No subclass of Node."""


class DictPublisher(Node):
    """Publishes with dict as its message type."""

    def __init__(self, ctx):
        self.inputs = (ctx.input("enc", "finger/*/encoder", messages.EncoderReading, every=5),)
        self.out = ctx.publisher("slip/estimate", dict)

    def step(self, tick):
        return "running"


class Silent(Node):
    """Reads the encoders, publishes nothing."""

    def __init__(self, ctx):
        self.inputs = (ctx.input("enc", "finger/*/encoder", messages.EncoderReading, every=5),)

    def step(self, tick):
        return "running"
'''


def _node_service(command: str, block: str, drop_coordinator: bool = False) -> str:
    drop = "  coordinator: { profiles: [off] }\n" * drop_coordinator
    return f"""services:
{drop}  extra:
    extends: {{ file: {COMPOSE}, service: coordinator }}
    command: [{command}]
    profiles: !reset []
    x-qddhand: !override
      barrier: true
      {block}
"""


ENC_IN = "inputs: { finger/*/encoder: encoder }"
BAD_OVERLAYS = {
    "module not found": (
        _node_service("qddhand, node, nosuchmod:X, --name, extra", ENC_IN),
        ["node nosuchmod", "module not found", "nosuchmod"],
    ),
    "not a node": (
        _node_service("qddhand, node, NODES:NotANode, --name, extra", ENC_IN),
        ["NotANode is not a node", "subclass of qddhand.api.Node"],
    ),
    "undeclared message type": (
        _node_service(
            "qddhand, node, NODES:DictPublisher, --name, extra",
            ENC_IN + "\n      outputs: { slip/estimate: slip_estimate }",
        ),
        ["node extra", "output slip/estimate", "dict", "not a declared message type"],
    ),
    "bad field": (
        "services:\n  coordinator:\n    x-qddhand: { barier: true }\n",
        ["services.coordinator.x-qddhand.barier", "unknown field", "barrier"],
    ),
    "input nobody publishes": (
        _node_service(
            "qddhand, node, NODES:Silent, --name, extra", "inputs: { nobody/publishes: encoder }"
        ),
        ["node extra", "input nobody/publishes", "no node publishes it"],
    ),
    "two publishers": (
        _node_service(
            "qddhand, service, coordinator, --node-name, extra",
            ENC_IN + "\n      outputs: { finger/0/command: command }",
        ),
        ["node extra", "output finger/0/command", "coordinator publishes it too", "one publisher"],
    ),
    "silent replacement": (
        _node_service(
            "qddhand, node, NODES:Silent, --name, extra",
            ENC_IN + "\n      outputs: { finger/*/command: command }",
            drop_coordinator=True,
        ),
        ["node extra", "declares output finger/*/command", "publishes nothing on it"],
    ),
    "coordinator dropped": (
        "services:\n  coordinator: { profiles: [off] }\n",
        ["node foc0", "input finger/0/command", "no node publishes it"],
    ),
}


@pytest.mark.parametrize("case", BAD_OVERLAYS)
def test_a_bad_overlay_is_one_error_line_and_starts_nothing(hand_id, tmp_path, case):
    """Every mistake of an overlay or of its node is found before any process starts: one
    `error:` line on stderr naming what is wrong, exit 2, no service started (its log
    directory stays empty, no process with the run's hand id)."""
    nodes = tmp_path / "nodes.py"
    nodes.write_text(NODES)
    text, words = BAD_OVERLAYS[case]
    overlay = tmp_path / "bad.yaml"
    overlay.write_text(text.replace("NODES:", f"{nodes}:"))
    logs = tmp_path / "logs"
    r = qddhand_done(
        "run", "press", "-f", str(COMPOSE), "-f", str(overlay), "--hand-id", hand_id,
        "--log-dir", str(logs), "--no-record", timeout_s=60,
    )  # fmt: skip
    assert r.returncode == 2, r.stdout + r.stderr
    (line,) = r.stderr.splitlines()
    assert line.startswith("error: ") and "Traceback" not in r.stdout + r.stderr, r.stderr
    for w in words:
        assert w in line, (w, line)
    assert not (logs.exists() and list(logs.iterdir())), list(logs.iterdir())
    assert not processes_with_env("QDD_HAND_ID", hand_id)
