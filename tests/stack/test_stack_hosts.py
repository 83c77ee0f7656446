"""The services on three hosts (scripts/netns-hosts): Linux network namespaces linked by
veth pairs, a Zenoh router in each, linked router to router through a 2 ms ± 0.5 ms TCP
relay (docs/deployment.md). Needs root and iproute2 (this machine and CI have both)."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest
from helpers import REPO, acl_decisions, acl_denied, holds_ball, run_scenario, wait_for

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.recorder.reader import open_recording
from qddhand.recorder.tools import digest, info

pytestmark = [
    pytest.mark.stack,
    pytest.mark.serial,
    pytest.mark.skipif(
        os.geteuid() != 0 or shutil.which("ip") is None,
        reason="network namespaces need root and iproute2",
    ),
]

SCRIPT = REPO / "scripts" / "netns-hosts"
PROBE = Path(__file__).with_name("netns_probe.py")
SAFE_NS = 100_000_000  # the bound: the boards in their safe state within 100 ms
DELAY_MIN_MS = 1.5  # 2 ms - 0.5 ms: no chunk leaves the relay earlier
FOCS = keys.foc_services(2)
HOSTS = "abc"


@pytest.fixture
def prefix():
    """A namespace prefix of its own; afterwards none of its namespaces or links is left."""
    p = "qt" + uuid.uuid4().hex[:6]
    yield p
    left = namespaces(p)
    for ns in left:
        subprocess.run(["ip", "netns", "del", ns], check=False)
    assert not left, f"namespaces left behind: {left}"
    links = subprocess.run(["ip", "-o", "link"], check=False, capture_output=True, text=True).stdout
    assert not re.search(r"^\d+: to-[abc][@:]", links, re.M), links  # no veth end out here


def namespaces(prefix: str) -> list[str]:
    out = subprocess.run(
        ["ip", "netns", "list"], check=False, capture_output=True, text=True
    ).stdout
    return [ln.split()[0] for ln in out.splitlines() if ln.startswith(f"{prefix}-")]


def hosts(prefix: str, hand_id: str, d: Path, scenario: str, *args: str) -> list[str]:
    return [
        *(sys.executable, str(SCRIPT), scenario, "--prefix", prefix, "--hand-id", hand_id),
        *("--record-path", str(d / "hosts.mcap"), "--log-dir", str(d / "logs"), *args),
    ]


def run_hosts(
    prefix: str, hand_id: str, d: Path, scenario: str, *args: str, timeout_s: float
) -> subprocess.CompletedProcess:
    """scripts/netns-hosts on ``scenario`` to its end (its output captured)."""
    cmd = hosts(prefix, hand_id, d, scenario, *args)
    return subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=timeout_s)


def relay_delays_ms(log_dir: Path) -> list[tuple[int, float]]:
    """(chunks, min delay ms) of every direction of both relays that carried something."""
    text = "".join((log_dir / f"delay-{h}a.log").read_text() for h in "bc")
    found = re.findall(r"(\d+) chunks, \d+ bytes, delay min/p50/max ([\d.]+)/", text)
    return [(int(n), float(lo)) for n, lo in found]


def test_lockstep_press_across_three_hosts_gives_the_one_host_digest(hand_id, prefix, tmp_path):
    one = run_scenario("press", hand_id, tmp_path, tag="one")
    assert one.code == 0
    r = run_hosts(prefix, hand_id, tmp_path, "press", timeout_s=180)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "verdict: PASS" in r.stdout
    assert digest(tmp_path / "hosts.mcap") == digest(one.record_path)
    delays = relay_delays_ms(tmp_path / "logs")
    assert len(delays) == 4 and all(n > 0 for n, _ in delays), delays  # both ways, both links
    assert all(lo >= DELAY_MIN_MS for _, lo in delays), delays


def test_secure_lockstep_press_across_three_hosts_gives_the_one_host_digest(
    hand_id, prefix, tmp_path
):
    """--profile secure: TLS links, an identity per service, each router's ACL on its
    clients, the linked routers trusted to forward theirs (docs/design.md §10): the open
    one-host digest, router a admitted b's commands from its link, no router denied a
    message."""
    one = run_scenario("press", hand_id, tmp_path, tag="one")
    r = run_hosts(prefix, hand_id, tmp_path, "press", "--profile", "secure", timeout_s=180)
    assert r.returncode == 0, r.stdout + r.stderr
    assert digest(tmp_path / "hosts.mcap") == digest(one.record_path)
    logs = tmp_path / "logs"
    forwarded = ("router", "authorized", "Put (ingress)", keys.command(hand_id, 0))
    assert acl_decisions(logs / "router-a.log")[forwarded] > 0
    for h in HOSTS:
        assert acl_denied(logs / f"router-{h}.log") == set(), f"router {h} denied"


def test_realtime_hold_ball_holds_with_the_links_delayed(hand_id, prefix, tmp_path, monkeypatch):
    """The scenario's own verdict, no operator: a 75 ms watchdog (as in test_stack_realtime)
    rides out this VM's loop stalls, which would otherwise trip it now and then."""
    monkeypatch.setenv("QDD_WATCHDOG_S", "0.075")
    r = run_hosts(prefix, hand_id, tmp_path, "hold_ball", "--clock", "realtime", timeout_s=120)
    assert r.returncode == 0, r.stdout + r.stderr  # the scenario's own verdict passed
    assert open_recording(tmp_path / "hosts.mcap").outcome["passed"]
    delays = relay_delays_ms(tmp_path / "logs")
    print("relay chunks, min delay ms:", delays)
    assert len(delays) == 4 and all(lo >= DELAY_MIN_MS for _, lo in delays), delays


SKEW = ("--clock-skew-b", "1000")  # host b's monotonic clock 1000 s ahead: another computer's
HINT = "--stamp-clock realtime on every one (docs/deployment.md)"


def test_monotonic_stamps_of_skewed_hosts_are_refused_with_a_hint(hand_id, prefix, tmp_path):
    """Host b on a monotonic clock 1000 s ahead, the default monotonic stamps: the
    coordinator refuses a's readings and the recorder b's messages, each logging it once
    with the hint; nothing of b's is recorded, the boards apply no torque (no command is
    admitted) and the verdict fails: nothing silently misbehaves."""
    args = ("--clock", "realtime", "--set", "duration_s=2", *SKEW)
    r = run_hosts(prefix, hand_id, tmp_path, "hold_ball", *args, timeout_s=120)
    assert r.returncode == 1 and "verdict: FAIL" in r.stdout, r.stdout + r.stderr
    logs = tmp_path / "logs"
    for name, side in (("coordinator", "behind"), ("recorder", "ahead of")):
        said = [ln for ln in (logs / f"{name}.log").read_text().splitlines() if HINT in ln]
        assert len(said) == 1 and f"stamps 1000 s {side} this host's" in said[0], said
    rec = open_recording(tmp_path / "hosts.mcap")
    assert rec.session["time_base"]["stamp_clock"] == "monotonic"
    assert not any(n for k, n in rec.counts.items() if k.endswith(("/command", "/state")))
    stats = rec.metadata["receive_stats"][keys.health(hand_id, "coordinator")]
    assert stats["count"] == 0 and stats["rejected"] > 0, stats
    readings = [a for f in range(2) for _, _, a in rec.decoded([keys.encoder(hand_id, f)])]
    assert readings and all(abs(x) < 0.01 for a in readings for x in a.applied_torque_nm)


def test_realtime_stamps_hold_the_ball_across_skewed_hosts(hand_id, prefix, tmp_path, monkeypatch):
    """The same skew with --stamp-clock realtime (CLOCK_REALTIME, one clock on this
    machine as on synchronised computers): the realtime hold_ball passes its own verdict,
    b's messages are recorded and the time base says the stamps are wall time."""
    monkeypatch.setenv("QDD_WATCHDOG_S", "0.075")  # as the delayed run above
    args = ("--clock", "realtime", "--stamp-clock", "realtime", *SKEW)
    r = run_hosts(prefix, hand_id, tmp_path, "hold_ball", *args, timeout_s=120)
    assert r.returncode == 0 and "stamps on realtime" in r.stdout, r.stdout + r.stderr
    rec = open_recording(tmp_path / "hosts.mcap")
    base = rec.session["time_base"]
    assert base["stamp_clock"] == "realtime" and base["t_ns_to_log_ns"] == 0
    assert rec.outcome["passed"] and rec.counts[keys.state(hand_id)] > 0
    assert 0 <= rec.session_s(rec.end_ns) < 60  # session time from the recorder's start
    assert "since 20" in info(tmp_path / "hosts.mcap")
    logs = "".join(p.read_text() for p in (tmp_path / "logs").glob("*.log"))
    assert HINT not in logs


class Probe:
    """tests/stack/netns_probe.py in one host's namespace: the newest truth it saw (t_ns,
    held) and every event."""

    def __init__(self, ns: str, hand_id: str) -> None:
        self.p = subprocess.Popen(
            ["ip", "netns", "exec", ns, sys.executable, str(PROBE), hand_id],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            cwd=REPO,
            env={**os.environ, "QDD_HAND_ID": hand_id},
        )
        self.up = threading.Event()
        self.truth = (0, False)
        self.events: list[tuple[str, str, int]] = []
        threading.Thread(target=self._read, daemon=True).start()
        assert self.up.wait(20), "the probe did not come up"

    def _read(self) -> None:
        for line in self.p.stdout:
            w = line.split()
            if w[0] == "probe":
                self.up.set()
            elif w[0] == "truth":
                self.truth = (int(w[1]), w[2] == "1")
            elif w[0] == "event":
                self.events.append((w[1], w[2], int(w[3])))

    def trips_after(self, t_ns: int) -> int:
        kinds = (m.EventKind.FAULT, m.EventKind.WATCHDOG)
        return sum(1 for _, k, t in self.events if k in kinds and t > t_ns)

    def close(self) -> None:
        self.p.stdin.close()
        self.p.wait(timeout=10)


def set_task(ns: str, hand_id: str) -> None:
    """The operator, on host b: restart the scenario's task (re-arms the boards)."""
    r = subprocess.run(
        ["ip", "netns", "exec", ns, sys.executable, "-m", "qddhand", "control", "set-task", ""],
        check=False,
        capture_output=True,
        text=True,
        timeout=30,
        cwd=REPO,
        env={**os.environ, "QDD_HAND_ID": hand_id},
    )
    assert r.returncode == 0, r.stdout + r.stderr


RETRY_NS = 4_000_000_000  # an operator retries a grasp not held after this long


def hold(probe: Probe, ns: str, hand_id: str, since_ns: int, timeout_s: float = 40) -> None:
    """Until the ball has been held for 0.3 s of physics time, answering a trip after
    ``since_ns`` or a grasp not made within 4 s with set_task (as test_stack_realtime's
    hold_the_ball does on this loaded VM). The 4 s are physics time as the probe has seen
    it: the probe hears host a through the delayed router links, and a retry timed by the
    wall clock restarted grasps that held but had not reached it yet."""
    deadline = time.monotonic() + timeout_s
    held_from, answered, retry_from = None, probe.trips_after(since_ns), 0
    while True:
        t, held = probe.truth
        retry_from = retry_from or t  # the first sample seen
        held_from = (held_from or t) if held else None
        if held_from is not None and t - held_from >= 300_000_000:
            return
        trips = probe.trips_after(since_ns)
        if trips > answered or (retry_from and t - retry_from > RETRY_NS):
            answered, held_from, retry_from = trips, None, t
            set_task(ns, hand_id)
        assert time.monotonic() < deadline, f"the ball not held in {timeout_s} s: {probe.events}"
        time.sleep(0.05)


def test_cutting_b_a_trips_the_boards_within_100ms_and_set_task_resumes(hand_id, prefix, tmp_path):
    """Realtime hold_ball across the hosts, the default 50 ms watchdog (a stall that trips
    it is answered with set_task): `ip link set to-a down` on host b (the coordinator's
    only link) puts both boards in their safe state, watchdog tripped and zero torque,
    within 100 ms of the cut, as recorded on host c (which still hears a);
    after `ip link set to-a up`, set_task from host b resumes the run and the ball is held
    again. SIGINT then stops the script, which removes everything."""
    b = f"{prefix}-b"
    args = ("--clock", "realtime", "--set", "duration_s=60")
    p = subprocess.Popen(
        hosts(prefix, hand_id, tmp_path, "hold_ball", *args), stdout=subprocess.PIPE, text=True
    )
    probe = None
    try:
        assert "hosts up" in p.stdout.readline()
        probe = Probe(b, hand_id)
        # `ip` started beforehand in host b, reading commands: the cut is the moment its
        # line is written, not after the tens of ms `ip netns exec` takes to start
        ip = subprocess.Popen(
            ["ip", "netns", "exec", b, "ip", "-batch", "-"], stdin=subprocess.PIPE, text=True
        )
        try:
            hold(probe, b, hand_id, since_ns=0)
            cut_ns = time.monotonic_ns()
            ip.stdin.write("link set to-a down\n")
            ip.stdin.flush()
            time.sleep(1.0)
            ip.stdin.write("link set to-a up\n")
            ip.stdin.close()
            assert ip.wait(timeout=10) == 0
        finally:
            ip.kill()
            ip.wait()
        up_ns = time.monotonic_ns()
        wait_for(lambda: probe.truth[0] > up_ns, 20, "host b to hear host a again")
        set_task(b, hand_id)
        hold(probe, b, hand_id, since_ns=up_ns)
        held_ns = probe.truth[0]
    finally:
        if probe is not None:
            probe.close()
        p.send_signal(signal.SIGINT)
        out, _ = p.communicate(timeout=30)
    assert p.returncode == 2 and "interrupted" in out, out
    r = open_recording(tmp_path / "hosts.mcap")
    events = [e for _, _, e in r.decoded([keys.event(hand_id, n) for n in FOCS])]
    for f, n in enumerate(FOCS):
        trip = next(e for e in events if (e.source, e.kind) == (n, "watchdog") and e.t_ns > cut_ns)
        print(n, f"watchdog {(trip.t_ns - cut_ns) / 1e6:.1f} ms after the cut")
        assert 0 < trip.t_ns - cut_ns < SAFE_NS
        tripped = [
            a
            for _, _, a in r.decoded([keys.encoder(hand_id, f)])
            if trip.t_ns + 5_000_000 < a.t_ns < up_ns
        ]
        assert tripped and all(abs(x) < 0.01 for a in tripped for x in a.applied_torque_nm)
        rearm = [e for e in events if e.source == n and e.kind == m.EventKind.REARMED]
        assert any(e.t_ns > up_ns for e in rearm), events
    truth = [t for _, _, t in r.decoded([keys.truth(hand_id)])]
    assert not any(holds_ball(t) for t in truth if cut_ns + SAFE_NS * 3 < t.t_ns < up_ns)
    assert any(holds_ball(t) for t in truth if t.t_ns >= held_ns)


def test_a_failed_run_and_sigint_leave_nothing_behind(hand_id, prefix, tmp_path):
    """A run whose foc0 fails at start (its serial port does not exist), and a run
    interrupted by SIGINT once up: exit 2, and no namespace, link or process is left (the
    fixtures check). A bad scenario is refused before any namespace is made."""
    r = subprocess.run(
        hosts(prefix, hand_id, tmp_path, "press"),
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "QDD_SERIAL0": str(tmp_path / "no-such-port")},
    )
    assert r.returncode == 2, r.stdout + r.stderr
    assert "hosts up" in r.stdout and "error: service foc0 exited" in r.stdout, r.stdout
    assert not namespaces(prefix)
    r = run_hosts(prefix, hand_id, tmp_path, "no_such_scenario", timeout_s=60)
    assert r.returncode == 2 and r.stderr.startswith("error:"), r.stdout + r.stderr
    assert "hosts up" not in r.stdout and "Traceback" not in r.stderr
    assert not namespaces(prefix)
    p = subprocess.Popen(
        hosts(prefix, hand_id, tmp_path, "press", "--set", "duration_s=60"),
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert "hosts up" in p.stdout.readline()
        assert len(namespaces(prefix)) == 3
        time.sleep(1.0)
        p.send_signal(signal.SIGINT)
        out, _ = p.communicate(timeout=30)
    finally:
        p.kill()
        p.wait()
    assert p.returncode == 2 and "interrupted" in out, out
