"""The secured stack end to end: it runs and records like the open one, only the operator
steers it, and identities without the right publish nothing that reaches a service."""

from __future__ import annotations

import threading
import uuid

import pytest
from helpers import qddhand, run_scenario, secure_client, start_run

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.recorder.reader import open_recording

# every stream but health (wall-clock by nature); key suffixes under hand/{id}/
STREAMS = (
    "truth",
    "verdict",
    "coordinator/state",
    "rotor",
    *(f"finger/{f}/{s}" for f in (0, 1) for s in ("encoder", "command")),
)


def secure_args(certs, auth: str = "mtls") -> tuple[str, ...]:
    return ("--profile", "secure", "--certs", str(certs), "--auth", auth)


def streams(path, hand_id: str) -> dict[str, list]:
    r = open_recording(path)
    return {s: [msg for _, _, msg in r.decoded([f"hand/{hand_id}/{s}"])] for s in STREAMS}


def final_health(path, hand_id: str) -> dict[str, m.Health]:
    r = open_recording(path)
    names = ("physics", "foc0", "foc1", "coordinator", "recorder")
    return {h.service: h for _, _, h in r.decoded([keys.health(hand_id, n) for n in names])}


@pytest.fixture(scope="module")
def secured_press(credentials, tmp_path_factory):
    """One secured (mutual TLS) lockstep press, recorded: (hand id, run result)."""
    hid = "ts" + uuid.uuid4().hex[:8]
    d = tmp_path_factory.mktemp("secured-press")
    return hid, run_scenario("press", hid, d, profile="secure", certs=str(credentials))


def test_the_secured_stack_passes_the_press_recorded(secured_press):
    hid, res = secured_press
    assert res.code == 0 and res.verdict.passed, res.verdict
    assert res.verdict.metrics["error_frac"] < 0.05
    rec = streams(res.record_path, hid)
    assert all(rec[s] for s in STREAMS), {s: len(v) for s, v in rec.items()}
    cfg = open_recording(res.record_path).session["config"]
    assert cfg["profile"] == "secure" and cfg["auth"] == "mtls"
    assert set(final_health(res.record_path, hid)) >= {"physics", "foc0", "foc1", "coordinator"}


def _attack(port: int, certs, hand_id: str, ident: str, stop: threading.Event) -> None:
    """Publish full-scale torque commands and fake rotor states as ``ident`` until ``stop``."""
    with secure_client(port, {"QDD_PROFILE": "secure", "QDD_CERTS": str(certs)}, ident) as s:
        tick = 0
        while not stop.wait(0.001):
            tick += 1
            for f in (0, 1):
                cmd = m.TorqueCommand(tick, tick * 1000000, f, (0.3, -0.3), True)
                s.put(keys.command(hand_id, f), cmd.encode())
            rot = m.RotorState(tick, tick * 1000000, ((1.0, 1.0),) * 2, ((0.0, 0.0),) * 2)
            s.put(keys.rotor(hand_id), rot.encode())
            if tick % 200 == 0:  # and ask the coordinator to stop: no queryable answers
                req = m.ControlRequest(0, 0, "stop", "", -1, {})
                assert not list(s.get(keys.control(hand_id), payload=req.encode(), timeout=0.2))


def test_unauthorised_publishers_change_nothing(
    secured_press, hand_id, port, tmp_path, credentials
):
    rec = tmp_path / "attacked.mcap"
    run = start_run(hand_id, port, tmp_path, *secure_args(credentials), "--record-path", str(rec))
    stop = threading.Event()
    attackers = [
        threading.Thread(target=_attack, args=(port, credentials, hand_id, ident, stop))
        # known identities without the right (the viewer may only read), and a stranger
        for ident in ("recorder", "viewer", "guest")
    ]
    for t in attackers:
        t.start()
    try:
        out, _ = run.communicate(timeout=120)
    finally:
        stop.set()
        for t in attackers:
            t.join(timeout=10)
    assert run.returncode == 0, out
    clean_hid, clean = secured_press
    assert streams(rec, hand_id) == streams(clean.record_path, clean_hid)  # identical run
    for name, h in final_health(rec, hand_id).items():
        assert h.rejected == 0, (name, h)  # nothing even reached a service to be refused
    log = (tmp_path / "router.log").read_text()
    assert "CertCommonName(recorder)+Transport(Tls)" in log
    assert "CertCommonName(viewer)+Transport(Tls)" in log
    assert f"is unauthorized to Put (ingress) on hand/{hand_id}/finger/0/command" in log
    assert "did not match any configured ACL subject" in log  # the guest


def test_userpass_stack_obeys_only_the_operator(hand_id, port, tmp_path, credentials):
    run = start_run(
        hand_id,
        port,
        tmp_path,
        *secure_args(credentials, "userpass"),
        "--set",
        "duration_s=8",
        "--no-record",
    )
    try:
        common = ("--hand-id", hand_id, "--connect", f"tcp/127.0.0.1:{port}")
        common += secure_args(credentials, "userpass")
        ctl = qddhand("control", "set-gains", "k_y=100", *common)
        out, _ = ctl.communicate(timeout=30)
        assert ctl.returncode == 0 and out.startswith("accepted: gains"), out
        ctl = qddhand("control", "stop", "--identity", "recorder", "--timeout", "1", *common)
        out, _ = ctl.communicate(timeout=30)
        assert ctl.returncode == 2 and "no coordinator" in out, out
        out, _ = run.communicate(timeout=120)
        assert run.returncode == 0, out  # the press still passes: the stop never arrived
    finally:
        run.kill()
        run.wait()
