"""Realtime clock mode and the safety chain (DESIGN.md sections 3 and 8)."""

from __future__ import annotations

import os
import signal
import time

import pytest
from conftest import (
    client_when_up,
    qddhand,
    realtime_run,
    run_scenario,
    service_pid,
    start_run,
    wait_for,
)

from proto import keys
from proto import messages as m
from recorder.reader import open_recording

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
    events = [
        (e.source, e.kind, t)
        for _, t, e in r.decoded([keys.event(hand_id, n) for n in ("foc0", "foc1")])
    ]
    trips = [t for src, kind, t in events if kind == "watchdog"]
    rearms = [t for src, kind, t in events if kind == "rearmed"]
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
            for _, t, a in r.decoded([keys.applied(hand_id, f)])
            if max(trips) + 5e6 < t < min(rearms)
        ]
        assert tripped and all(abs(x) < 1e-3 for a in tripped for x in a.torque_nm)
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


def test_status_without_a_stack_says_so(port):
    p = qddhand("status", "--once", "--connect", f"tcp/127.0.0.1:{port}")
    out, _ = p.communicate(timeout=30)
    assert p.returncode == 2
    assert out.startswith("error:") and "Traceback" not in out


@pytest.mark.parametrize("victim", ["foc --finger 0", "coordinator"])
def test_sigkilled_service_brings_the_others_to_the_safe_state_within_100ms(
    hand_id, port, tmp_path, victim
):
    """Holding a pose in realtime, SIGKILL one service: zero torque within 100 ms, as an
    event in the recording (times are the senders' monotonic clocks on this host)."""
    with realtime_run(hand_id, port, tmp_path, 6, "kill.mcap") as (p, rec):
        time.sleep(2.0)
        os.kill(service_pid(hand_id, f"service {victim}"), signal.SIGKILL)
        p.communicate(timeout=60)  # the run goes on to its end (or stops on the failure)
    r = open_recording(rec)
    if victim == "coordinator":
        last_cmd = max(c.t_ns for _, _, c in r.decoded([keys.command(hand_id, 0)]))
        trips = [
            e.t_ns
            for _, _, e in r.decoded([keys.event(hand_id, n) for n in ("foc0", "foc1")])
            if e.kind == "watchdog" and e.t_ns > last_cmd
        ]
        assert len(trips) == 2
        assert max(trips) - last_cmd < 100e6, (max(trips) - last_cmd) / 1e6
    else:
        last_enc = max(e.t_ns for _, _, e in r.decoded([keys.encoder(hand_id, 0)]))
        faults = [
            e for _, _, e in r.decoded([keys.event(hand_id, "coordinator")]) if e.kind == "fault"
        ]
        assert faults and "foc0" in faults[0].detail
        assert faults[0].t_ns - last_enc < 100e6, (faults[0].t_ns - last_enc) / 1e6
        zero = [c for _, _, c in r.decoded([keys.command(hand_id, 1)]) if c.t_ns > faults[0].t_ns]
        assert zero and all(c.torque_nm == (0.0, 0.0) for c in zero)
        late = [a for _, _, a in r.decoded([keys.applied(hand_id, 1)]) if a.t_ns > last_enc + 100e6]
        assert late and all(abs(x) < 1e-3 for a in late for x in a.torque_nm)


def test_a_restarted_foc_rejoins_and_the_task_resumes(hand_id, port, tmp_path):
    """As compose's restart policy would: the new foc0 rejoins, the coordinator sees it, and
    after the operator's set_task the finger is torque-controlled again."""
    env = {
        "QDD_HAND_ID": hand_id,
        "QDD_CONNECT": f"tcp/127.0.0.1:{port}",
        "QDD_CLOCK": "realtime",
        "QDD_SCENARIO": "press",
    }
    with realtime_run(hand_id, port, tmp_path, 10, "rejoin.mcap") as (p, rec):
        time.sleep(2.0)
        os.kill(service_pid(hand_id, "service foc --finger 0"), signal.SIGKILL)
        time.sleep(0.5)
        again = qddhand("service", "foc", "--finger", "0", env=env)
        with client_when_up(port) as s:
            wait_for(
                lambda: any(r.ok for r in s.liveliness().get(keys.alive(hand_id, "foc0"))),
                20,
                "foc0 back",
            )
            time.sleep(0.5)
            req = m.ControlRequest(tick=0, t_ns=0, op="set_task", task="hold", finger=-1, params={})
            reply = [
                m.ControlReply.decode(r.ok.payload.to_bytes())
                for r in s.get(keys.control(hand_id), payload=req.encode(), timeout=5)
            ]
        assert reply and reply[0].accepted, reply
        p.communicate(timeout=60)
        again.wait(timeout=20)
    r = open_recording(rec)
    events = [e for _, _, e in r.decoded([keys.event(hand_id, "coordinator")])]
    kinds = [e.kind for e in events]
    assert "fault" in kinds and kinds.index("fault") < kinds.index("control")
    resumed = next(e.t_ns for e in events if e.kind == "control")
    states = [s for _, _, s in r.decoded([keys.state(hand_id)]) if s.t_ns > resumed + 100e6]
    assert states and all(s.phase != "stopped" and s.task == "hold" for s in states)
    torques = [a for _, _, a in r.decoded([keys.applied(hand_id, 0)]) if a.t_ns > resumed + 100e6]
    assert torques and max(abs(x) for a in torques for x in a.torque_nm) > 1e-3  # controlled


@pytest.mark.parametrize("victim", ["foc --finger 1", "physics", "recorder"])
def test_a_service_stopped_for_2s_leaves_a_defined_state(hand_id, port, tmp_path, victim):
    """SIGSTOP for 2 s, then SIGCONT: nothing crashes, the safety chain ends in a defined
    state (a stalled foc stops the task; physics and the recorder just catch up)."""
    with realtime_run(hand_id, port, tmp_path, 7, "stop.mcap") as (p, rec):
        time.sleep(1.5)
        pid = service_pid(hand_id, f"service {victim}")
        os.kill(pid, signal.SIGSTOP)
        time.sleep(2.0)
        os.kill(pid, signal.SIGCONT)
        out, _ = p.communicate(timeout=90)
    assert p.returncode in (0, 1), out  # a verdict, no crash (the task may have been stopped)
    r = open_recording(rec)
    faults = [e for _, _, e in r.decoded([keys.event(hand_id, "coordinator")]) if e.kind == "fault"]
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
            for _, _, a in r.decoded([keys.applied(hand_id, f)])
            for x in a.torque_nm
        )


def test_hostile_publisher_in_realtime_changes_nothing(hand_id, port, tmp_path):
    """Garbage at high rate on every subscribed key during a press: all of it refused and
    counted, no service dies, no motor exceeds its limit, the press still gives 1 N."""
    from test_stack_faults import GARBAGE

    keys_in = [
        k(hand_id, f)
        for f in range(2)
        for k in (keys.rotor, keys.command, keys.applied, keys.encoder)
    ]
    sent = 0
    with realtime_run(hand_id, port, tmp_path, 4, "hostile.mcap") as (p, rec):
        with client_when_up(port) as s:
            pubs = [s.declare_publisher(k) for k in keys_in]
            end = time.monotonic() + 2.0
            while time.monotonic() < end:
                for i, pub in enumerate(pubs):
                    pub.put(GARBAGE[(sent + i) % len(GARBAGE)])
                sent += len(pubs)
                time.sleep(0.002)
        out, _ = p.communicate(timeout=60)
    assert p.returncode == 0, out
    assert sent > 1000
    r = open_recording(rec)
    assert r.outcome["passed"]
    last = {}
    for _, _, h in r.decoded(
        [keys.health(hand_id, n) for n in ("physics", "foc0", "foc1", "coordinator")]
    ):
        last[h.service] = h
    assert all(h.rejected > 0 for h in last.values()), {n: h.rejected for n, h in last.items()}
    for f in range(2):
        assert all(
            abs(x) <= 0.1151
            for _, _, a in r.decoded([keys.applied(hand_id, f)])
            for x in a.torque_nm
        )
