"""The secured profile with several hands on one router: identities per hand (NAME.ID), each
writing on its own hand only. One hand's coordinator cannot command another hand's boards;
the router's log says so, and the other hand's run and recording are as if it were alone."""

from __future__ import annotations

import threading
import uuid

import pytest
from helpers import acl_decisions, left_behind, qddhand, secure_client, wait_for

from qddhand import cli
from qddhand.certs import init_certs
from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.recorder.reader import open_recording
from qddhand.recorder.tools import canonical_payload
from qddhand.services.shell.security import acl
from qddhand.services.shell.topology import service_graph

pytestmark = pytest.mark.stack


@pytest.fixture
def hands():
    ids = tuple(f"t{uuid.uuid4().hex[:8]}{x}" for x in "ab")
    yield ids
    assert not (left := left_behind(ids)), f"processes left behind: {left}"


def _commands(path, hand_id: str) -> list:
    """Finger 0's commands as recorded: (log time, canonical payload)."""
    r = open_recording(path)
    key = keys.command(hand_id, 0)
    return [(t, canonical_payload(d)) for _, t, _, d in r.messages([key])]


def _command_other_hand(port: int, certs, ident: str, target: str, stop: threading.Event):
    """As ``ident``, publish full-scale torque commands to hand ``target``'s finger 0."""
    with secure_client(port, {"QDD_PROFILE": "secure", "QDD_CERTS": str(certs)}, ident) as s:
        tick = 0
        while not stop.wait(0.001):
            tick += 1
            cmd = m.TorqueCommand(tick, tick * 1000000, 0, (0.3, -0.3), True)
            s.put(keys.command(target, 0), cmd.encode())


def test_a_hands_coordinator_cannot_command_another_hands_boards(hands, port, tmp_path):
    a, b = hands
    certs = tmp_path / "certs"
    init_certs(certs, acl.identities(service_graph("", None, 2), hands))
    logs = tmp_path / "logs"
    run = qddhand(
        "run", "press", "--hand-id", f"{a},{b}", "--port", str(port), "--profile", "secure",
        "--certs", str(certs), "--record-path", str(tmp_path / "{hand}.mcap"),
        "--log-dir", str(logs),
    )  # fmt: skip
    stop = threading.Event()
    attacker = threading.Thread(
        target=_command_other_hand, args=(port, certs, acl.scoped("coordinator", a), b, stop)
    )
    try:
        log = logs / f"physics-{b}.log"
        wait_for(lambda: log.exists() and "running" in log.read_text(), 60, "hand b to run")
        attacker.start()
        out, _ = run.communicate(timeout=120)
    finally:
        stop.set()
        if attacker.is_alive():
            attacker.join(timeout=10)
        run.kill()
        run.wait()
    assert run.returncode == 0, out  # both hands pass
    router = (logs / "router.log").read_text()
    who = f"CertCommonName({acl.scoped('coordinator', a)})+Transport(Tls)"
    assert who in router  # a's coordinator identity was authenticated (the real one and ours)
    attack = (acl.scoped("coordinator", a), "unauthorized", "Put (ingress)", keys.command(b, 0))
    assert acl_decisions(logs / "router.log")[attack] > 0, "no denial"  # of messages sent
    # b's finger 0 heard its own coordinator only: the commands hand a's heard, tick by tick
    assert _commands(tmp_path / f"{b}.mcap", b) == _commands(tmp_path / f"{a}.mcap", a)
    health = open_recording(tmp_path / f"{b}.mcap").decoded([keys.health(b, "foc0")])
    assert all(h.rejected == 0 for _, _, h in health)


def test_missing_per_hand_credentials_are_one_error_before_anything_starts(
    credentials, tmp_path, capsys
):
    argv = ["run", "press", "--hand-id", "h0,h1", "--profile", "secure", "--certs"]
    code = cli.main([*argv, str(credentials), "--no-record", "--log-dir", str(tmp_path)])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        f"error: secure profile: {credentials}/physics.h0.key is missing; create the "
        f"credentials with `qddhand certs init {credentials} --hand-id h0,...` (or pass "
        "--certs DIR)"
    )
    assert not list(tmp_path.glob("*.log"))  # nothing was started


def test_certs_init_and_check_per_hand(tmp_path, capsys):
    from cryptography import x509

    d = str(tmp_path / "c")
    assert cli.main(["certs", "init", d, "--hand-id", "a,b"]) == 0
    cert = x509.load_pem_x509_certificate((tmp_path / "c" / "coordinator.b.crt").read_bytes())
    assert cert.subject.rfc4514_string() == "CN=coordinator.b"
    assert (tmp_path / "c" / "foc3.a.key").is_file() and (tmp_path / "c" / "foc3.key").is_file()
    assert not (tmp_path / "c" / "router.a.key").exists()  # one router for every hand
    assert cli.main(["certs", "check", d, "--hand-id", "a,b"]) == 0
    capsys.readouterr()
    assert cli.main(["certs", "check", d, "--hands", "3"]) == 1
    assert f"missing: {d}/physics.h0.crt" in capsys.readouterr().out
