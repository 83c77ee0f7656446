"""Realtime clock mode and the safety chain (docs/design.md §3 and 8)."""

from __future__ import annotations

import dataclasses
import os
import signal
import statistics
import time
from pathlib import Path

import pytest
from helpers import (
    board_reading,
    client_when_up,
    holds_ball,
    qddhand,
    realtime_run,
    rss_kib,
    run_cli,
    run_scenario,
    service_pid,
    start_run,
    wait_for,
)
from live import Live, first_event, hold_the_ball, set_task, stop_run

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.proto.malformed import MALFORMED
from qddhand.recorder.plot import figure
from qddhand.recorder.reader import open_recording
from qddhand.recorder.timebase import PAST_S
from qddhand.recorder.tools import info

pytestmark = [pytest.mark.stack, pytest.mark.serial]


@pytest.fixture(autouse=True)
def watchdog_with_margin(monkeypatch):
    """This 2-core VM stalls a loop past 50 ms now and then (bench/realtime_jitter); a 75 ms
    watchdog keeps such stalls from tripping it while a kill still trips it within 100 ms."""
    monkeypatch.setenv("QDD_WATCHDOG_S", "0.075")


def test_realtime_press_passes_and_records_loop_timing(hand_id, tmp_path):
    rt = run_scenario("press", hand_id, tmp_path, "duration_s=2.0", clock="realtime")
    assert rt.code == 0, rt.verdict.reason
    assert rt.verdict.metrics["force_mean_n"] == pytest.approx(1.0, rel=0.05)
    r = open_recording(rt.record_path)
    assert r.session["clock"] == "realtime"
    for service in ("physics", "foc0", "foc1", "coordinator"):
        health = [h for _, _, h in r.decoded([keys.health(hand_id, service)])]
        assert health and max(h.period_p50_us for h in health) > 0, service
        # input ages: positive, ordered, the p99 within the coordinator's stale bound; no
        # genuine message refused as stale or future
        last = [h for h in health if h.state == "running"][-1]
        ages = (last.input_age_p50_us, last.input_age_p99_us, last.input_age_max_us)
        print(service, "input age p50/p99/max ms", [round(a / 1e3, 2) for a in ages])
        assert 0 < ages[0] <= ages[1] <= ages[2] and ages[1] < 100e3, (service, ages)
        assert all(h.rejected_stale == 0 for h in health), service
    # the run's deadline report, from the health the launcher heard: each loop's steps are
    # those of its own stream (within the last health period of the recording's count)
    loops = {o.service: o for o in rt.hands[0].loops}
    assert list(loops) == ["physics", "foc0", "foc1", "coordinator"]
    streams = {
        "physics": keys.rotor(hand_id),
        "foc0": keys.encoder(hand_id, 0),
        "foc1": keys.encoder(hand_id, 1),
        "coordinator": keys.command(hand_id, 0),
    }
    for service, key in streams.items():
        o, n = loops[service], sum(1 for _ in r.messages([key]))
        assert n // 2 <= o.steps <= n and 0 <= o.misses <= o.steps, (service, o, n)
        assert o.worst_period_us >= 1000, (service, o)  # never shorter than 1 ms


def test_realtime_hold_ball3_holds_the_ball_with_three_boards(hand_id, tmp_path):
    """The three-finger hand on the wall clock: a foc service per finger, the free ball held
    off its post (7.4 mm lift measured; judged >= 2 mm, drift <= 2 mm)."""
    rt = run_scenario("hold_ball3", hand_id, tmp_path, clock="realtime")
    assert rt.code == 0, rt.verdict.reason
    r = open_recording(rt.record_path)
    assert r.n_fingers == 3
    for service in ("foc0", "foc1", "foc2"):
        assert [h for _, _, h in r.decoded([keys.health(hand_id, service)])], service


def nominal_hz(session: dict, key: str) -> float | None:
    """The rate a stream of a press is published at (None: not periodic)."""
    tick_hz = 1.0 / session["dt_s"]
    stream = keys.split(key)[1]
    if stream.startswith("health/"):
        return session["health_hz"]
    if stream in ("rotor", "truth") or stream.endswith("/encoder"):
        return tick_hz / (session["config"]["truth_every"] if stream == "truth" else 1)
    if stream.endswith("/command") or stream == "coordinator/state":
        return tick_hz / session["impedance_every"]
    return None


def sender_hz(r, hand_id: str) -> dict[str, float]:
    """Each periodic stream's rate as its sender counted it: messages published (health's
    ``sent``, ``encoder/between`` filed on ``encoder`` as the recorder does) per wall
    second of the sender's own clock, between its first and last running health; health
    itself by its own wall stamps. On a slow hour of this 2-core VM physics runs the wall
    clock's scenario at RTF 0.87, and its streams with it, and the niced recorder's health
    timer fell to 2.6 Hz: what the recording must show then is the rate sent, not the
    nominal one."""
    out: dict[str, float] = {}
    for service in ("physics", "foc0", "foc1", "coordinator"):
        health = [h for _, _, h in r.decoded([keys.health(hand_id, service)])]
        running = [h for h in health if h.state == "running"]
        a, b = running[0], running[-1]
        span_s = (b.wall_ns - a.wall_ns) / 1e9
        assert span_s > 1.0, (service, span_s)
        for stream in b.sent:
            key = keys.recorded(f"{keys.hand(hand_id)}/{stream}")
            n = b.sent[stream] - a.sent.get(stream, 0)
            out[key] = out.get(key, 0.0) + n / span_s
    # health goes out on each sender's wall timer, which a loaded hour slows (the recorder
    # runs nice): its rate as sent is its own stamps', (n - 1) over first .. last wall_ns
    for key in r.channels:
        if keys.split(key)[1].startswith("health/"):
            stamps = [h.wall_ns for _, _, h in r.decoded([key])]
            if len(stamps) > 1 and stamps[-1] > stamps[0]:
                out[key] = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e9)
    return out


def test_realtime_recording_has_one_time_base(hand_id, port, tmp_path):
    """A realtime press: log time is wall epoch ns on one clock for every message (router
    and recorder health included), so info's duration is the scenario's on the wall clock,
    every stream's rate the one its sender published at (its nominal one when the loops
    keep their deadlines) and the plot's time axis spans the run; forged stamps far in the
    future or before the session are refused and do not stretch the timeline."""
    duration_s = 3.0
    wall0 = time.time_ns()
    with realtime_run(hand_id, port, tmp_path, duration_s, "rt.mcap") as (p, rec):
        with client_when_up(port) as s:
            for t_ns in (time.monotonic_ns() + 3600 * 10**9, 0):
                forged = m.Event(1, t_ns, "coordinator", "phase", -1, "forged stamp")
                s.put(keys.event(hand_id, "coordinator"), forged.encode())
        out, _ = p.communicate(timeout=60)
    assert p.returncode == 0, out
    r = open_recording(rec)
    assert r.session["time_base"]["log_time"] == "wall_epoch_ns"
    assert wall0 - 10**9 < r.origin_ns < r.end_ns < time.time_ns()
    assert r.start_ns >= r.origin_ns - PAST_S * 1e9  # a sender's queue at the recorder's start
    assert r.session_s(r.end_ns) < duration_s + 10  # start-up and shutdown, not forged hours
    for key in r.channels:  # every stream on the one clock: no stamp from boot or 1970
        first, last = r.session_s(r.start_ns), r.session_s(r.end_ns)
        for _, t, _, _ in r.messages([key]):
            assert first <= r.session_s(t) <= last, key
    events = [e.detail for _, _, e in r.decoded([keys.event(hand_id, "coordinator")])]
    assert "forged stamp" not in events and events
    stats = r.metadata["receive_stats"][keys.event(hand_id, "coordinator")]
    assert stats["rejected"] == 2
    text = info(rec)
    lines = text.splitlines()
    reported = [ln.split()[0] for ln in lines[lines.index("deadlines") + 1 :]]
    assert reported == ["physics", "foc0", "foc1", "coordinator"], text
    sent_hz = sender_hz(r, hand_id)
    print("rates as sent (Hz):", {keys.split(k)[1]: round(v) for k, v in sent_hz.items()})
    # the scenario's ticks over physics' own rate: its wall duration (3 s at RTF 1)
    truth_key = keys.truth(hand_id)
    n_truth = sum(1 for _ in r.messages([truth_key]))
    wall_s = n_truth / sent_hz[truth_key]
    line = next(ln for ln in text.splitlines() if ln.startswith("duration"))
    assert float(line.split()[1]) == pytest.approx(wall_s, rel=0.10), (line, wall_s)
    assert float(line.split()[1]) > 0.9 * duration_s, line  # never faster than the clock
    rates = {
        ln.split()[0]: float(ln.split()[-2])
        for ln in text.splitlines()
        if ln.startswith("  hand/") and ln.endswith("Hz")
    }
    checked = 0
    for key, hz in rates.items():
        nominal = nominal_hz(r.session, key)
        if nominal is None:
            continue
        # every stream at the rate its sender sent it (log time and the sender's stamps: one
        # time base); health on its wall timer
        want = sent_hz[key]
        assert hz == pytest.approx(want, rel=0.10), (key, hz, want)
        assert hz < 1.10 * nominal, (key, hz, nominal)  # no loop outpaces its period
        checked += 1
    assert checked >= 12, rates  # rotor, truth, 2 encoders, 2 commands, state, 5 health
    fig, _ = figure(r)
    truth = [r.session_s(t) for _, t, _, _ in r.messages([keys.truth(hand_id)])]
    for ax in fig.axes:
        if ax.get_xlabel() == "time since session start (s)":
            lo, hi = ax.get_xlim()
            assert lo <= truth[0] and truth[-1] <= hi, (lo, hi, truth[0], truth[-1])
            assert hi - lo < (truth[-1] - truth[0]) * 1.5, (lo, hi)  # the run fills the axis


def test_stalled_coordinator_trips_the_watchdogs_until_rearmed(hand_id, port, tmp_path):
    with realtime_run(hand_id, port, tmp_path, 8, "stall.mcap") as (p, rec):
        time.sleep(2.0)  # the press is under way
        pid = service_pid(hand_id, "service coordinator")
        os.kill(pid, signal.SIGSTOP)
        t_stop = time.monotonic_ns()
        time.sleep(1.0)
        os.kill(pid, signal.SIGCONT)
        time.sleep(0.5)
        with client_when_up(port) as s:  # the operator restarts the task: boards re-armed
            req = m.ControlRequest(tick=0, t_ns=0, op="set_task", task="hold", finger=-1, params={})
            replies = [
                m.ControlReply.decode(r.ok.payload.to_bytes())
                for r in s.get(keys.control(hand_id), payload=req.encode(), timeout=5)
            ]
        assert replies and replies[0].accepted
        p.communicate(timeout=60)
    r = open_recording(rec)
    events = [  # on the senders' monotonic stamps (log time is wall time in realtime)
        (e.source, e.kind, e.t_ns) for _, _, e in r.decoded([keys.event(hand_id, n) for n in FOCS])
    ]
    trips = [t for src, kind, t in events if kind == m.EventKind.WATCHDOG]
    rearms = [t for src, kind, t in events if kind == m.EventKind.REARMED]
    assert len(rearms) == 2, events
    # (at the very end the coordinator leaves before the boards do: they trip again, rightly)
    trips = [t for t in trips if t < min(rearms)]
    assert len(trips) == 2, events
    for t in trips:  # tripped within ~the watchdog period (50 ms) plus a loop or two
        assert 0 < t - t_stop < 200e6, (t - t_stop) / 1e6
    # while tripped, both motors of both fingers apply zero torque
    for f in range(2):
        tripped = [
            a
            for _, _, a in r.decoded([keys.encoder(hand_id, f)])
            if max(trips) + 5e6 < a.t_ns < min(rearms)
        ]
        assert tripped and all(abs(x) < 1e-3 for a in tripped for x in a.applied_torque_nm)
    wait_for(lambda: p.returncode is not None, 5, "the launcher to exit")


def test_status_shows_every_service_of_a_running_stack(hand_id, port, tmp_path):
    p = start_run(
        hand_id, port, tmp_path, "--clock", "realtime", "--set", "duration_s=30", "--no-record"
    )
    try:
        status = qddhand(
            "status", "--once", "--hand-id", hand_id, "--connect", f"tcp/127.0.0.1:{port}"
        )
        out, _ = status.communicate(timeout=30)
    finally:
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=20)
    assert status.returncode == 0, out
    lines = out.splitlines()
    assert lines[0].startswith("SERVICE")
    rows = {ln.split()[0]: ln.split() for ln in lines[1:]}
    for service in ("router", "physics", "foc0", "foc1", "coordinator"):
        assert service in rows, out
        assert rows[service][2] == "yes"  # alive
    assert rows["physics"][1] == "running"
    assert float(rows["foc0"][3]) > 100  # loop Hz


# ------------------------------------------------------------- SIGKILL during a ball grasp

BALL = "hold_ball"
SAFE_NS = 100_000_000  # the bound: the others in the safe state within 100 ms
FOCS = keys.foc_services(2)
CURRENT_SETTLE_NS = 5_000_000  # the current loop takes a few ticks to reach zero torque


def wait_exited(hand_id: str, services, timeout_s: float = 10) -> None:
    for n in services:
        f = keys.foc_finger(n)
        needle = f"service {n}" if f is None else f"service foc --finger {f}"
        wait_for(lambda x=needle: service_pid(hand_id, x) is None, timeout_s, f"{n} to exit")


def log_wall_s(line: str) -> float:
    """Seconds of the day of a service log line (``HH:MM:SS.mmm ...``, local time)."""
    h, mi, s = line.split(maxsplit=1)[0].split(":")
    return int(h) * 3600 + int(mi) * 60 + float(s)


@dataclasses.dataclass(frozen=True)
class Kill:
    victim: str
    t_ns: int  # monotonic: the clock the services stamp t_ns with
    wall_s: float  # wall clock: the one in log lines

    @property
    def finger(self) -> int:
        return int(self.victim[-1])


def day_s(wall_s: float) -> float:
    t = time.localtime(wall_s)
    return t.tm_hour * 3600 + t.tm_min * 60 + t.tm_sec + wall_s % 1


def applied_after(r, hand_id: str, f: int, t_ns: int) -> list:
    """Finger f's board reports (with the applied torque) after t_ns."""
    return [a for _, _, a in r.decoded([keys.encoder(hand_id, f)]) if a.t_ns > t_ns]


def safe_after_coordinator(r, hand_id, kill: Kill, logs: Path) -> dict[str, float]:
    """Commands stop: each foc's watchdog trips (an event) and its motors apply zero."""
    events = [e for _, _, e in r.decoded([keys.event(hand_id, n) for n in FOCS])]
    out = {}
    for f, n in enumerate(FOCS):
        trip = first_event(events, n, m.EventKind.WATCHDOG, after_ns=kill.t_ns)
        assert trip is not None, events
        out[f"{n} watchdog"] = trip.t_ns - kill.t_ns
        late = [
            abs(x)
            for a in applied_after(r, hand_id, f, trip.t_ns + CURRENT_SETTLE_NS)
            for x in a.applied_torque_nm
        ]
        # the current loop holds i_q at 0; a falling zero-torque finger that hits the stand
        # jolts its rotors, and the back-EMF step shows as a few mN m for a tick or two
        assert late and statistics.median(late) < 1e-3 and max(late) < 0.01, max(late)
    return out


def safe_after_foc(r, hand_id, kill: Kill, logs: Path) -> dict[str, float]:
    """The coordinator sees the foc vanish: task stopped (event), zero torque commanded to
    the other finger; physics stops applying the dead board's torque (event)."""
    f, other = kill.finger, 1 - kill.finger
    events = [
        e for _, _, e in r.decoded([keys.event(hand_id, n) for n in ("coordinator", "physics")])
    ]
    fault = first_event(events, "coordinator", m.EventKind.FAULT, after_ns=kill.t_ns)
    assert fault is not None and keys.foc_service(f) in fault.detail, events
    zero = [c for _, _, c in r.decoded([keys.command(hand_id, other)]) if c.t_ns > fault.t_ns]
    assert zero and all(c.torque_nm == (0.0, 0.0) for c in zero)
    expiry = first_event(events, "physics", m.EventKind.WATCHDOG, finger=f, after_ns=kill.t_ns)
    assert expiry is not None, events
    return {"coordinator fault": fault.t_ns - kill.t_ns, "physics zero": expiry.t_ns - kill.t_ns}


def safe_after_physics(r, hand_id, kill: Kill, logs: Path) -> dict[str, float]:
    """The mechanics are gone: the coordinator ends with zero torque on every finger and a
    ``stop`` event (it sees physics' token go, or the launcher's SIGTERM comes first); it
    and the foc boards end, as at the end of a session."""
    events = [e for _, _, e in r.decoded([keys.event(hand_id, "coordinator")])]
    stop = first_event(events, "coordinator", m.EventKind.STOP, after_ns=kill.t_ns)
    assert stop is not None, events
    for f in range(2):
        last = [c for _, _, c in r.decoded([keys.command(hand_id, f)])][-1]
        assert last.torque_nm == (0.0, 0.0) and last.t_ns >= stop.t_ns
    assert r.outcome is None  # no verdict: physics never finished
    return {"coordinator zero": stop.t_ns - kill.t_ns}


def safe_after_router(r, hand_id, kill: Kill, logs: Path) -> dict[str, float]:
    """Client mode (the secure profile's; run here with ``QDD_MODE=client``): nothing
    crosses the bus any more, so nothing after the kill can be recorded: each
    foc and the coordinator see the session end (physics' token goes) and end; physics sees
    the boards vanish and zeroes their torques, measured from physics' log (wall clock, ms);
    the recorder still finishes its file (without a verdict)."""
    kill_s = day_s(kill.wall_s) - 0.001  # (log lines have ms)
    lines = [
        ln
        for ln in (logs / "physics.log").read_text().splitlines()
        if f"kind={m.EventKind.WATCHDOG}" in ln and log_wall_s(ln) >= kill_s
    ]
    firsts = {f: next((ln for ln in lines if f"finger {f} " in ln), None) for f in range(2)}
    assert None not in firsts.values(), lines
    assert r.outcome is None
    return {f"physics zero {f}": (log_wall_s(ln) - kill_s) * 1e9 for f, ln in firsts.items()}


SAFE_STATE = {
    "coordinator": safe_after_coordinator,
    "foc --finger 0": safe_after_foc,
    "foc --finger 1": safe_after_foc,
    "physics": safe_after_physics,
    "router": safe_after_router,
}


def safe_live(live: Live, kill: Kill) -> bool:
    """The safe state as seen live (the recording is checked afterwards)."""
    if kill.victim == "coordinator":
        return all(live.event(n, m.EventKind.WATCHDOG, after_ns=kill.t_ns) for n in FOCS)
    if kill.victim.startswith("foc"):
        return bool(
            live.event("coordinator", m.EventKind.FAULT, after_ns=kill.t_ns)
            and live.event("physics", m.EventKind.WATCHDOG, finger=kill.finger, after_ns=kill.t_ns)
        )
    return bool(live.event("coordinator", m.EventKind.STOP, after_ns=kill.t_ns))  # physics


def sigkill(hand_id: str, victim: str) -> Kill:
    pid = service_pid(hand_id, f"service {victim}")
    kill = Kill(victim, time.monotonic_ns(), time.time())
    os.kill(pid, signal.SIGKILL)
    return kill


@pytest.mark.parametrize("victim", [*SAFE_STATE, "recorder"])
def test_sigkill_during_a_ball_grasp_leaves_the_safe_state_within_100ms(
    hand_id, port, tmp_path, victim
):
    """Realtime, the hand holding a ball: SIGKILL one service. The others reach the safe
    state (SAFE_STATE's docstrings) within 100 ms of the kill, on the senders' monotonic
    clocks as recorded; nobody hangs. A killed recorder changes nothing but the file:
    recover salvages it, grasp included."""
    env = {"QDD_MODE": "client"} if victim == "router" else None
    with realtime_run(hand_id, port, tmp_path, 60, "kill.mcap", scenario=BALL, env=env) as (
        p,
        rec,
    ):
        with client_when_up(port) as s:
            live = Live(s, hand_id)
            restarts = hold_the_ball(live, s, hand_id)
            if victim == "recorder":  # a flush (every 0.5 s) writes the grasp to the file
                live.wait_truth_s(1.0, "a second of grasp")
            kill = sigkill(hand_id, victim)
            if victim == "recorder":  # the grasp goes on, untouched
                live.wait_truth_s(0.5, "half a second more")
                assert live.grasped() and not live.event(
                    "coordinator", m.EventKind.FAULT, after_ns=kill.t_ns
                )
            elif victim != "router":  # (the router's kill cuts this session off too)
                wait_for(lambda: safe_live(live, kill), 10, "the safe state")
        if victim in ("physics", "router"):  # the session is over for them: they end
            wait_exited(hand_id, ["coordinator", *FOCS, *(["recorder"] * (victim == "router"))])
        stop_run(p)
    if victim == "recorder":
        ok = tmp_path / "recovered.mcap"
        assert run_cli(["recover", rec, "-o", ok]) == 0
        truth = [t for _, _, t in open_recording(ok).decoded([keys.truth(hand_id)])]
        assert truth and holds_ball(truth[-1])
        assert kill.t_ns - truth[-1].t_ns < 1.5e9  # flushed every 0.5 s
        return
    delays = SAFE_STATE[victim](open_recording(rec), hand_id, kill, tmp_path)
    print(victim, {k: f"{v / 1e6:.1f} ms" for k, v in delays.items()}, f"{restarts=}")
    assert all(0 < d < SAFE_NS for d in delays.values()), delays


def test_killed_router_leaves_the_peers_linked_and_the_grasp_untouched(hand_id, port, tmp_path):
    """Open profile, realtime, the hand holding a ball: the loop services are peers with
    direct links, so a SIGKILL of the router cuts off the tools only. The grasp goes on and
    is recorded (the recorder is a peer too) with no fault or watchdog after the kill."""
    with realtime_run(hand_id, port, tmp_path, 60, "router.mcap", scenario=BALL) as (p, rec):
        with client_when_up(port) as s:
            live = Live(s, hand_id)
            hold_the_ball(live, s, hand_id)
            kill = sigkill(hand_id, "router")
        time.sleep(1.5)  # the run goes on without the router
        stop_run(p)
    r = open_recording(rec)
    truth = [t for _, _, t in r.decoded([keys.truth(hand_id)]) if t.t_ns > kill.t_ns]
    assert truth and truth[-1].t_ns - kill.t_ns > 1e9, "recorded well past the kill"
    assert all(holds_ball(t) for t in truth[::50])
    events = [e for _, _, e in r.decoded([k for k in r.channels if "/event/" in k])]
    trips = (m.EventKind.FAULT, m.EventKind.WATCHDOG)
    assert not [e for e in events if e.kind in trips and e.t_ns > kill.t_ns], events


def test_a_restarted_foc_rejoins_and_the_ball_is_grasped_again(hand_id, port, tmp_path):
    """As compose's restart policy would: the new foc0 rejoins, the coordinator sees it, the
    operator's set_task restarts the scenario's task and the ball is grasped again."""
    env = {
        "QDD_HAND_ID": hand_id,
        "QDD_CONNECT": f"tcp/127.0.0.1:{port}",
        "QDD_CLOCK": "realtime",
        "QDD_SCENARIO": BALL,
    }
    run = realtime_run(hand_id, port, tmp_path, 60, "rejoin.mcap", scenario=BALL)
    with run as (p, rec), client_when_up(port) as s:
        live = Live(s, hand_id)
        hold_the_ball(live, s, hand_id)
        kill = sigkill(hand_id, "foc --finger 0")
        wait_for(
            lambda: live.event("coordinator", m.EventKind.FAULT, after_ns=kill.t_ns), 10, "a stop"
        )
        wait_for(lambda: not live.grasped(), 10, "the ball released")
        again = qddhand("service", "foc", "--finger", "0", env=env)
        try:
            t_again = time.monotonic_ns()

            def coordinator_sees_both() -> bool:
                h = live.health.get("coordinator")
                return h is not None and h.t_ns > t_again and h.state == "running"

            wait_for(coordinator_sees_both, 30, "the coordinator to see foc0 again")
            resumed = time.monotonic_ns()
            set_task(s, hand_id)
            hold_the_ball(live, s, hand_id, since_ns=resumed)
        finally:
            stop_run(p)
            again.wait(timeout=20)
    r = open_recording(rec)
    events = [e for _, _, e in r.decoded([keys.event(hand_id, "coordinator")])]
    kinds = [e.kind for e in events if e.t_ns > kill.t_ns]
    assert m.EventKind.FAULT in kinds
    assert kinds.index(m.EventKind.FAULT) < kinds.index(m.EventKind.CONTROL)
    resumed = first_event(events, "coordinator", m.EventKind.CONTROL, after_ns=kill.t_ns).t_ns
    truth = [t for _, _, t in r.decoded([keys.truth(hand_id)])]
    assert not any(holds_ball(t) for t in truth if kill.t_ns + SAFE_NS < t.t_ns < resumed)
    assert holds_ball(truth[-1])


def test_a_stall_of_every_service_trips_nothing_and_the_ball_stays_held(hand_id, port, tmp_path):
    """The whole machine stalls: SIGSTOP every process of a realtime ball grasp at once for
    100 ms, then SIGCONT. No loop reads the gap as a silent peer (each times out on its own
    running time): no watchdog, no fault, and the ball is still held a second later."""
    with realtime_run(hand_id, port, tmp_path, 60, "stall.mcap", scenario=BALL) as (p, _):
        with client_when_up(port) as s:
            live = Live(s, hand_id)
            hold_the_ball(live, s, hand_id)
            names = ("router", "physics", "coordinator", "recorder", "foc --finger 0")
            pids = [service_pid(hand_id, f"service {n}") for n in (*names, "foc --finger 1")]
            stalled_ns = time.monotonic_ns()
            for pid in pids:
                os.kill(pid, signal.SIGSTOP)
            time.sleep(0.1)
            for pid in pids:
                os.kill(pid, signal.SIGCONT)
            live.wait_truth_s(1.0, "a second after the stall")
            trips = (m.EventKind.FAULT, m.EventKind.WATCHDOG)
            assert not [e for e in live.events if e.kind in trips and e.t_ns > stalled_ns]
            assert live.grasped()
        stop_run(p)


@pytest.mark.parametrize("victim", ["foc --finger 1", "physics", "recorder"])
def test_a_service_stopped_for_2s_leaves_a_defined_state(hand_id, port, tmp_path, victim):
    """SIGSTOP for 2 s, then SIGCONT: nothing crashes, the safety chain ends in a defined
    state: a stalled foc stops the task (the verdict fails: the press was let go); physics
    and the recorder just catch up, and the press passes."""
    with realtime_run(hand_id, port, tmp_path, 7, "stop.mcap") as (p, rec):
        time.sleep(1.5)
        pid = service_pid(hand_id, f"service {victim}")
        before_kib = rss_kib(pid)
        os.kill(pid, signal.SIGSTOP)
        time.sleep(2.0)
        os.kill(pid, signal.SIGCONT)
        if victim == "recorder":
            # the 2 s of messages arrive at once and queue; once drained (well within
            # 2.5 s), the recorder gives their buffers back (malloc_trim): without, its RSS
            # stayed about 110 MiB up for the rest of the session
            time.sleep(2.5)
            grown_mib = (rss_kib(pid) - before_kib) / 1024
            assert grown_mib < 40, f"the recorder kept {grown_mib:.0f} MiB after its backlog"
        out, _ = p.communicate(timeout=90)
    assert p.returncode == (1 if victim.startswith("foc") else 0), out
    r = open_recording(rec)
    faults = [
        e
        for _, _, e in r.decoded([keys.event(hand_id, "coordinator")])
        if e.kind == m.EventKind.FAULT
    ]
    if victim.startswith("foc"):
        assert faults and "foc1" in faults[0].detail  # stale readings stopped the task
        last = [s for _, _, s in r.decoded([keys.state(hand_id)])][-1]
        assert last.phase == "stopped"  # and it stays stopped until an operator set_task
    else:
        assert not faults
    limit = 0.1151
    for f in range(2):
        assert all(
            abs(x) <= limit
            for _, _, a in r.decoded([keys.encoder(hand_id, f)])
            for x in a.applied_torque_nm
        )


def test_hostile_publisher_in_realtime_changes_nothing(hand_id, port, tmp_path):
    """Garbage at high rate on every subscribed key during a press: all of it refused and
    counted, no service dies, no motor exceeds its limit, the press passes (1 N within the
    scenario's own 5%)."""
    keys_in = [keys.rotor(hand_id)]
    keys_in += [k(hand_id, f) for f in range(2) for k in (keys.command, keys.encoder)]
    sent = 0
    with realtime_run(hand_id, port, tmp_path, 4, "hostile.mcap") as (p, rec):
        with client_when_up(port) as s:
            pubs = [s.declare_publisher(k) for k in keys_in]
            end = time.monotonic() + 2.0
            while time.monotonic() < end:
                for i, pub in enumerate(pubs):
                    pub.put(MALFORMED[(sent + i) % len(MALFORMED)])
                sent += len(pubs)
                time.sleep(0.002)
        out, _ = p.communicate(timeout=60)
    assert p.returncode == 0, out  # the scenario's own verdict: passed
    assert sent > 1000
    r = open_recording(rec)
    assert r.outcome["passed"], r.outcome
    last = {}
    for _, _, h in r.decoded(
        [keys.health(hand_id, n) for n in ("physics", "foc0", "foc1", "coordinator")]
    ):
        last[h.service] = h
    assert all(h.rejected > 0 for h in last.values()), {n: h.rejected for n, h in last.items()}
    for f in range(2):
        assert all(
            abs(x) <= 0.1151
            for _, _, a in r.decoded([keys.encoder(hand_id, f)])
            for x in a.applied_torque_nm
        )


def forged(key: str, hand_id: str, t_ns: int):
    """A well-formed, plausible message for ``key`` stamped ``t_ns`` (the forger's choice)."""
    if key == keys.rotor(hand_id):
        return m.RotorState(
            tick=1, t_ns=t_ns, angle_rad=((3.0, -3.0),) * 2, velocity_rad_s=((0, 0),) * 2
        )
    f = int(key.split("/")[-2])
    if key == keys.command(hand_id, f):
        return m.TorqueCommand(tick=1, t_ns=t_ns, finger=f, torque_nm=(0.1, -0.1), arm=True)
    if key == keys.encoder(hand_id, f):
        return board_reading(f, t_ns, tick=1, counts=(9000, -9000), applied_torque_nm=(0.1, -0.1))
    raise AssertionError(f"no forgery for {key}")


def test_well_formed_stale_or_future_messages_are_refused_and_counted(hand_id, port, tmp_path):
    """During a ball grasp, a forger publishes well-formed, plausible commands, encoder
    readings (with applied torques) and rotor states stamped 1 s in the past or 1 h in the future:
    every loop refuses them (counted in health as rejected_stale) and the grasp holds.
    (Ones stamped *now* cannot be told apart: that is what authentication is for.)"""
    targets = [keys.rotor(hand_id)]
    targets += [k(hand_id, f) for f in range(2) for k in (keys.command, keys.encoder)]
    with realtime_run(hand_id, port, tmp_path, 60, "stale.mcap", scenario=BALL) as (p, rec):
        with client_when_up(port) as s:
            live = Live(s, hand_id)
            hold_the_ball(live, s, hand_id)
            start = time.monotonic_ns()
            pubs = [(k, s.declare_publisher(k)) for k in targets]
            sent = 0
            # 200 rounds (about 1 s), counted, not timed: this process runs at normal
            # priority beside the FIFO loops, and its own sleeps may stretch
            while sent < 200 and time.monotonic_ns() < start + 10_000_000_000:
                now = time.monotonic_ns()
                for k, pub in pubs:
                    pub.put(
                        forged(
                            k, hand_id, now - 1_000_000_000 if sent % 2 else now + 3600 * 10**9
                        ).encode()
                    )
                sent += 1
                time.sleep(0.002)
            live.wait_truth_s(0.2, "the loops to drain the forgeries")
            assert live.grasped()
        stop_run(p)
    assert sent == 200
    r = open_recording(rec)
    assert not [
        e
        for _, _, e in r.decoded([keys.event(hand_id, "coordinator")])
        if e.kind == m.EventKind.FAULT and e.t_ns > start
    ]
    last = {}
    for _, _, h in r.decoded([keys.health(hand_id, n) for n in ("physics", *FOCS, "coordinator")]):
        last[h.service] = h
    print({n: h.rejected_stale for n, h in last.items()})
    for n, h in last.items():
        assert h.rejected_stale > 0 and h.rejected >= h.rejected_stale, (n, h)
    truth = [t for _, _, t in r.decoded([keys.truth(hand_id)]) if t.t_ns > start]
    assert truth and all(holds_ball(t) for t in truth)
