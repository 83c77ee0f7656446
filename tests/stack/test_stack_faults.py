"""Failure paths of the lockstep stack: killed services, malformed input, signals."""

from __future__ import annotations

import os
import random
import signal
import time

import pytest
import zenoh
from helpers import (
    client,
    client_when_up,
    processes_with_env,
    qddhand,
    service_pid,
    start_run,
    wait_for,
)

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.proto.malformed import MALFORMED
from qddhand.recorder.reader import is_complete, open_recording

pytestmark = pytest.mark.stack


def alive(session: zenoh.Session, hand_id: str, name: str) -> bool:
    return any(r.ok for r in session.liveliness().get(keys.alive(hand_id, name), timeout=1.0))


@pytest.mark.parametrize("victim", ["foc --finger 1", "coordinator", "physics"])
def test_killed_service_ends_run_with_clear_error(hand_id, port, tmp_path, victim):
    p = start_run(
        hand_id, port, tmp_path, "--set", "duration_s=60", "--no-record", "--timeout-s", "3"
    )
    try:
        time.sleep(0.5)
        pid = service_pid(hand_id, f"service {victim}")
        assert pid, f"no process for {victim}"
        t0 = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        out, _ = p.communicate(timeout=20)
        took = time.monotonic() - t0
    finally:
        p.kill()
        p.wait()
    assert p.returncode == 2, out
    assert "error: service" in out
    assert took < 10, f"took {took:.1f} s to end the run"


def test_malformed_messages_are_rejected_counted_and_the_run_continues(hand_id, port, tmp_path):
    rec = tmp_path / "hostile.mcap"
    p = start_run(hand_id, port, tmp_path, "--record-path", str(rec))
    subscribed = [keys.rotor(hand_id)]
    subscribed += [keys.command(hand_id, f) for f in range(2)]
    subscribed += [keys.encoder(hand_id, f) for f in range(2)]
    rng = random.Random(1)
    try:
        session = client_when_up(port)
        try:
            wait_for(lambda: alive(session, hand_id, "coordinator"), 20, "the coordinator")
            replies = []
            for _ in range(30):
                for key in subscribed:
                    session.put(key, rng.choice(MALFORMED))
                session.put(keys.rotor(hand_id), rng.randbytes(64))
                time.sleep(0.01)
            # the control queryable answers, accepted or with a reason
            for req, want in (
                (
                    m.ControlRequest(
                        tick=0, t_ns=0, op="set_gains", task="", finger=1, params={"k_x": 120.0}
                    ),
                    True,
                ),
                (
                    m.ControlRequest(
                        tick=0, t_ns=0, op="set_gains", task="", finger=0, params={"k_z": 1.0}
                    ),
                    False,
                ),
            ):
                for r in session.get(keys.control(hand_id), payload=req.encode(), timeout=5.0):
                    replies.append((m.ControlReply.decode(r.ok.payload.to_bytes()), want))
            for r in session.get(keys.control(hand_id), payload=b"\xc1", timeout=5.0):
                replies.append((m.ControlReply.decode(r.ok.payload.to_bytes()), False))
        finally:
            session.close()
        out, _ = p.communicate(timeout=60)
    finally:
        p.kill()
        p.wait()
    assert p.returncode == 0, out
    assert len(replies) == 3
    for reply, want in replies:
        assert reply.accepted is want, reply
    assert "k_z" in replies[1][0].reason
    health = {}
    for _, _, msg in open_recording(rec).decoded(
        [keys.health(hand_id, s) for s in ("physics", "foc0", "foc1", "coordinator")]
    ):
        health[msg.service] = msg
    for service in ("physics", "foc0", "foc1", "coordinator"):
        assert health[service].rejected > 0, service


@pytest.mark.parametrize("service", ["router", "physics", "foc", "coordinator", "recorder"])
def test_sigterm_exits_cleanly_within_one_second(hand_id, port, tmp_path, service):
    env = {
        "QDD_HAND_ID": hand_id,
        "QDD_CONNECT": f"tcp/127.0.0.1:{port}",
        "QDD_RECORD_PATH": str(tmp_path / "r.mcap"),
    }
    router = qddhand("service", "router", env=env)
    procs = [router]
    try:
        client_when_up(port).close()
        if service == "router":
            target = router
        else:
            extra = ["--finger", "0"] if service == "foc" else []
            target = qddhand("service", service, *extra, env=env)
            procs.append(target)
        with client(port) as s:
            name = "foc0" if service == "foc" else service
            wait_for(lambda: alive(s, hand_id, name), 20, f"{name} alive")
        t0 = time.monotonic()
        target.send_signal(signal.SIGTERM)
        target.wait(timeout=5)
        took = time.monotonic() - t0
        out = target.stdout.read()
    finally:
        for q in procs:
            q.kill()
            q.wait()
    assert target.returncode == 0, out
    assert "stopping" in out and "SIGTERM" in out
    assert took < 1.0, f"{service} took {took:.2f} s"
    if service == "recorder":  # the file was finished: summary and index written
        assert is_complete(tmp_path / "r.mcap")
        assert open_recording(tmp_path / "r.mcap").session["hand_id"] == hand_id


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_launcher_interrupt_stops_everything(hand_id, port, tmp_path, sig):
    p = start_run(hand_id, port, tmp_path, "--set", "duration_s=60", "--no-record")
    try:
        p.send_signal(sig)
        out, _ = p.communicate(timeout=10)
    finally:
        p.kill()
        p.wait()
    assert p.returncode == 2
    assert "interrupted" in out


def test_services_stop_by_themselves_when_the_launcher_is_killed(hand_id, port, tmp_path):
    p = start_run(hand_id, port, tmp_path, "--set", "duration_s=60", "--no-record")
    p.kill()  # SIGKILL: the launcher can clean nothing up
    p.wait()
    wait_for(lambda: not processes_with_env("QDD_HAND_ID", hand_id), 5, "the services to stop")
