"""The scripting API (qddhand.run_scenario, qddhand.Stack) on the real multi-process stack:
a run's Result is its recording's, bad input raises a typed error before anything starts,
and a Stack leaves no process behind on exit, on an exception, on KeyboardInterrupt and
when the script that made it is killed."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import textwrap

import pytest
from helpers import REPO, processes_with_env, wait_for

import qddhand
from qddhand.proto import messages as m
from qddhand.recorder.reader import open_recording
from qddhand.recorder.tools import digest


@pytest.mark.stack
def test_run_scenario_returns_the_verdict_and_the_recordings_counts(hand_id, tmp_path):
    rec = tmp_path / "press.mcap"
    lines: list[str] = []
    res = qddhand.run_scenario(
        "press",
        seed=0,
        overrides={"duration_s": 1.5},
        record=rec,
        hand_id=hand_id,
        log_dir=str(tmp_path / "logs"),
        on_line=lines.append,
    )
    assert res.code == 0 and res.passed and res.reason.startswith("scale force")
    assert math.isclose(res.metrics["force_mean_n"], 1.0, rel_tol=0.05)
    assert res.recording == rec and res.failed == ""
    r = open_recording(rec)
    assert res.counts == {k.split("/", 2)[2]: n for k, n in r.counts.items()}
    assert res.counts["finger/0/command"] == 1500 // 5
    assert any(line.startswith("stack up on") for line in lines)
    assert [e.kind for e in res.events][:1] == ["task_start"]
    # the same run through the CLI records the same streams (one code path)
    cli = tmp_path / "cli.mcap"
    p = subprocess.run(
        [sys.executable, "-m", "qddhand", "run", "press", "--set", "duration_s=1.5",
         "--hand-id", hand_id, "--record-path", str(cli), "--log-dir", str(tmp_path / "l2")],
        cwd=REPO, capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert p.returncode == 0, p.stdout + p.stderr
    assert digest(cli) == digest(rec)


BAD = [
    ({"name": "no_such_scenario"}, qddhand.ScenarioError, "unknown scenario 'no_such_scenario'"),
    ({"overrides": {"task.k_n_m": "abc"}}, qddhand.ScenarioError, "task.k_n_m must be an array"),
    ({"overrides": {"task.nope": 1}}, qddhand.ScenarioError, "task.nope"),
    ({"clock": "fast"}, qddhand.ConfigError, "clock 'fast': expected lockstep or realtime"),
    ({"seed": -1}, qddhand.ConfigError, "seed -1"),
    ({"graph": ["nope.yaml"]}, qddhand.ConfigError, "graph file nope.yaml: no such file"),
    ({"colour": "red"}, qddhand.ConfigError, "unknown option 'colour'"),
]


@pytest.mark.parametrize(("kwargs", "error", "words"), BAD)
def test_bad_input_raises_a_typed_error_before_anything_starts(
    hand_id, tmp_path, kwargs, error, words
):
    kwargs = {"name": "press", **kwargs}
    logs = tmp_path / "logs"
    with pytest.raises(error) as ei:
        qddhand.run_scenario(**kwargs, hand_id=hand_id, log_dir=str(logs))
    assert words in str(ei.value)
    assert not logs.exists() and not processes_with_env("QDD_HAND_ID", hand_id)
    with pytest.raises(error):  # the Stack checks the same way, before starting
        qddhand.Stack(kwargs.pop("name"), **kwargs, hand_id=hand_id, log_dir=str(logs))
    assert not logs.exists()


@pytest.mark.stack
def test_a_stack_is_steered_and_streams_decoded_messages(hand_id, tmp_path):
    with qddhand.Stack("hold_ball", duration_s=60, hand_id=hand_id, log_dir=str(tmp_path)) as s:
        assert s.alive
        reply = s.set_gains(k_x=250)
        assert reply.accepted, reply
        refused = s.set_gains(k_x=float("nan"))
        assert not refused.accepted and refused.reason
        truths = list(s.stream("truth", limit=20))
        assert len(truths) == 20 and all(isinstance(t, m.GroundTruth) for t in truths)
        assert [t.t_ns for t in truths] == sorted(t.t_ns for t in truths)
        reading = next(s.stream("finger/1/encoder"))
        assert isinstance(reading, m.EncoderReading) and reading.finger == 1
        assert s.stop().accepted
    assert not s.alive and s.result is not None and s.result.failed == "interrupted"
    assert not processes_with_env("QDD_HAND_ID", hand_id)
    with pytest.raises(qddhand.StackError, match="not running"):
        s.set_gains(k_x=100)


@pytest.mark.stack
@pytest.mark.parametrize("raised", [RuntimeError, KeyboardInterrupt])
def test_a_stack_is_torn_down_when_the_script_raises(hand_id, tmp_path, raised):
    stack = qddhand.Stack("hold_ball", duration_s=60, hand_id=hand_id, log_dir=str(tmp_path))
    with pytest.raises(raised), stack:
        assert processes_with_env("QDD_HAND_ID", hand_id)
        raise raised("the user's loop failed")
    assert not processes_with_env("QDD_HAND_ID", hand_id)


@pytest.mark.stack
def test_a_killed_script_leaves_no_process(hand_id, tmp_path):
    """The script that made the Stack is SIGKILLed (no __exit__ runs): every service sees
    its launcher gone (QDD_PARENT_PID) and stops by itself."""
    script = textwrap.dedent(f"""
        import os, signal, qddhand
        stack = qddhand.Stack(
            "hold_ball", duration_s=60, hand_id={hand_id!r}, log_dir={str(tmp_path)!r}
        )
        with stack:
            print("up", flush=True)
            os.kill(os.getpid(), signal.SIGKILL)
    """)
    p = subprocess.Popen(
        [sys.executable, "-c", script], cwd=REPO, stdout=subprocess.PIPE, text=True
    )
    out, _ = p.communicate(timeout=120)
    assert p.returncode == -signal.SIGKILL and out.strip() == "up", out
    wait_for(lambda: not processes_with_env("QDD_HAND_ID", hand_id), 15, "the services to stop")
