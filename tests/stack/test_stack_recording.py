"""Every session recorded, nothing lost, and a killed recorder's file salvageable (issue 4)."""

from __future__ import annotations

import json
import os
import signal
import time

import jsonschema
import pytest
import zenoh
from helpers import client_when_up, qddhand, run_and_act, run_scenario, service_pid, wait_for
from mcap.reader import make_reader

from qddhand.launcher import RECORDER_NOTICE_S, RecorderWait
from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.recorder.reader import open_recording
from qddhand.recorder.replay import replay
from qddhand.recorder.tools import recover, sent_per_channel

pytestmark = pytest.mark.stack
SERVICES = ("physics", "foc0", "foc1", "coordinator", "router")


def test_every_published_message_is_recorded_and_validates(hand_id, tmp_path):
    res = run_scenario("press", hand_id, tmp_path)
    rec = open_recording(res.record_path)
    seen = {h.service for _, _, h in rec.decoded([keys.health(hand_id, s) for s in SERVICES])}
    assert seen == set(SERVICES)
    published = sent_per_channel(rec)  # per recorded channel (encoder/between on encoder)
    for key, sent in published.items():
        assert rec.counts.get(key, 0) == sent, f"{sent} published on {key}"
    assert len(published) >= 9 and keys.encoder_between(hand_id, 0) not in rec.counts
    # an independent read with the mcap library's own reader: schema per channel, every
    # message validates against its JSON Schema and decodes with the proto declaration
    with open(res.record_path, "rb") as f:
        n = 0
        validators = {}
        for schema, channel, message in make_reader(f).iter_messages():
            assert schema is not None and schema.encoding == "jsonschema"
            assert channel.message_encoding == "msgpack"
            if channel.id not in validators:
                validators[channel.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
            msg = keys.message_type(channel.topic).decode(message.data)
            validators[channel.id].validate(
                json.loads(json.dumps({**msg.to_dict(), "v": msg.VERSION}))
            )
            n += 1
    assert n == sum(rec.counts.values())
    assert rec.outcome["passed"] is True


def test_killed_recorder_file_is_recovered_minus_at_most_a_second(hand_id, port, tmp_path):
    path = tmp_path / "killed.mcap"
    p = qddhand(
        "run",
        "press",
        "--set",
        "duration_s=30",
        "--hand-id",
        hand_id,
        "--port",
        str(port),
        "--record-path",
        str(path),
        "--log-dir",
        str(tmp_path),
    )
    latest = [0]

    def on_truth(s: zenoh.Sample) -> None:
        latest[0] = max(latest[0], m.GroundTruth.decode(s.payload.to_bytes()).tick)

    try:
        session = client_when_up(port)
        try:
            session.declare_subscriber(keys.truth(hand_id), on_truth)
            wait_for(lambda: latest[0] > 2500, 60, "2.5 s of simulated time")
            pid = service_pid(hand_id, "service recorder")
            kill_tick = latest[0]
            os.kill(pid, signal.SIGKILL)
        finally:
            session.close()
        p.communicate(timeout=20)
    finally:
        p.kill()
        p.wait()
    assert p.returncode == 2  # the launcher reports the recorder's death
    out = tmp_path / "recovered.mcap"
    n_messages, n_chunks = recover(path, out)
    rec = open_recording(out)
    assert n_chunks >= 1 and n_messages == sum(rec.counts.values())
    ticks = [t.tick for _, _, t in rec.decoded([keys.truth(hand_id)])]
    assert ticks == list(range(len(ticks)))  # nothing missing before the end
    assert ticks[-1] >= kill_tick - 1000, (ticks[-1], kill_tick)  # at most ~1 s lost


def test_a_recording_that_missed_the_end_fails_the_run_loudly(hand_id, port, tmp_path):
    """A recorder stopped at tick 0 (SIGTERM: it closes its file cleanly, without the
    session's end) leaves the loops running to a passing verdict; the run then says the
    recording lacks the end and its verdict and exits 2 instead of passing. The same check
    catches a recorder that lost its links (one that read nothing for 5 s: docs/design.md
    §9)."""
    rec = tmp_path / "r.mcap"
    code, out = signal_recorder_at_tick_0(
        hand_id, port, tmp_path, signal.SIGTERM, "--set", "duration_s=3", "--record-path", str(rec)
    )
    assert code == 2, out
    assert "verdict: PASS" in out and "lacks the session's end and its verdict" in out, out
    assert open_recording(rec).outcome is None  # a complete file, without the end


def test_a_recorder_that_does_not_finish_is_stopped_and_fails_the_run(hand_id, port, tmp_path):
    """A recorder frozen at tick 0 (SIGSTOP) never ends: once the loops have, the run waits
    --recorder-timeout-s for it, then stops it (SIGKILL reaches a stopped process) and exits
    2 saying why, instead of waiting for good."""
    args = ("--set", "duration_s=0.5", "--recorder-timeout-s", "1")
    code, out = signal_recorder_at_tick_0(hand_id, port, tmp_path, signal.SIGSTOP, *args)
    assert code == 2, out
    assert "error: recorder had not finished 1 s after the other services ended" in out, out
    assert service_pid(hand_id, "service recorder") is None


def test_the_recorder_is_waited_for_only_once_the_others_ended_and_said_once():
    """RecorderWait: no clock while a loop still runs; the recorder named when the bound
    is reached; the waiting said once, after RECORDER_NOTICE_S."""
    said: list[str] = []
    w = RecorderWait(["recorder"])
    running = {"physics": None, "coordinator": 0, "recorder": None}
    assert w.late(running, 0.0, 10.0, said.append) == ""
    assert w.late(running, 100.0, 10.0, said.append) == ""  # a loop still runs: no clock
    ended = {**running, "physics": 0}
    assert w.late(ended, 100.0, 10.0, said.append) == ""
    for t in (100.0 + RECORDER_NOTICE_S, 107.0, 109.9):
        assert w.late(ended, t, 10.0, said.append) == ""
    assert said == ["  waiting for recorder to finish writing (up to 10 s)"]
    assert w.late(ended, 110.0, 10.0, said.append) == "recorder"
    assert w.late({**ended, "recorder": 0}, 200.0, 10.0, said.append) == ""  # it finished


def signal_recorder_at_tick_0(
    hand_id: str, port: int, d, sig: signal.Signals, *args: str
) -> tuple[int, str]:
    """``qddhand run press ARGS``, ``sig`` to its recorder once the task has started: (exit
    code, stdout)."""

    def act(lines: list[str]) -> None:
        wait_for(lambda: any("task_start" in ln for ln in lines), 60, "tick 0")
        os.kill(service_pid(hand_id, "service recorder"), sig)

    return run_and_act(hand_id, port, d, act, *args, timeout_s=60)


def test_replay_under_new_hand_id_records_the_same_messages(hand_id, port, tmp_path):
    """A second recorder sees a replay exactly as the first saw the live session."""
    res = run_scenario("press", hand_id, tmp_path, "duration_s=0.5", tag="live")
    new_id = hand_id + "r"  # its prefix is the test's hand id, so the leak check covers it
    second = tmp_path / "replayed.mcap"
    env = {"QDD_HAND_ID": hand_id, "QDD_CONNECT": f"tcp/127.0.0.1:{port}"}
    router = qddhand("service", "router", env=env)
    recorder = None
    try:
        client_when_up(port).close()
        recorder = qddhand(
            "service", "recorder", "--hand-id", new_id, "--record-path", str(second), env=env
        )
        with client_when_up(port) as s:
            wait_for(
                lambda: any(r.ok for r in s.liveliness().get(keys.alive(new_id, "recorder"))),
                20,
                "the second recorder",
            )
        result = replay(res.record_path, rate=None, hand_id=new_id, connect=env["QDD_CONNECT"])
        assert not result.interrupted
        time.sleep(1.0)
        recorder.send_signal(signal.SIGTERM)
        recorder.wait(timeout=10)
        assert recorder.returncode == 0
    finally:
        for p in (recorder, router):
            if p is not None:
                p.kill()
                p.wait()

    def streams(path, hid):
        skip = keys.health(hid, "recorder")  # the second file also has its own recorder's
        out = {}
        for key, log_ns, _, payload in open_recording(path).messages():
            if key != skip:
                out.setdefault(keys.split(key)[1], []).append((log_ns, payload))
        return out

    live, replayed = streams(res.record_path, hand_id), streams(second, new_id)
    assert set(live) == set(replayed)
    for suffix, msgs in live.items():
        assert replayed[suffix] == msgs, suffix
