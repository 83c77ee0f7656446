"""qddhand.gym.HandEnv on the real multi-process stack: Gymnasium's checker passes, a reset
is a fresh deterministic episode in the same processes, a bad action raises and sends
nothing, a killed service makes the next step fail fast, and no process outlives the env
(closed, an exception in the loop, or its Python process killed)."""

from __future__ import annotations

import functools
import os
import signal
import subprocess
import sys
import textwrap
import time

import gymnasium as gym
import numpy as np
import pytest
import zenoh
from gymnasium.utils.env_checker import check_env
from helpers import REPO, cmdline, processes_with_env, wait_for

from qddhand.gym import HandEnv, StackError
from qddhand.recorder.reader import open_recording

SHORT = {"duration_s": 0.3}  # 59 steps at 200 Hz


def make(hand_id, tmp_path, scenario="press", **kw):
    return HandEnv(scenario, hand_id=hand_id, log_dir=str(tmp_path / "logs"), **kw)


def episode(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    seen = [obs]
    for a in actions:
        obs, _, terminated, truncated, _ = env.step(a)
        seen.append(obs)
        if terminated or truncated:
            break
    return seen


def same(a, b):
    return len(a) == len(b) and all(
        x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x)
        for x, y in zip(a, b, strict=True)
    )


@pytest.mark.stack
@pytest.mark.parametrize(
    "env_id, kw",
    [("qddhand/Press-v0", {}), ("qddhand/HoldBall-v0", {"privileged": True, "action": "torque"})],
)
def test_the_registered_envs_pass_gymnasiums_checker(hand_id, tmp_path, env_id, kw):
    with gym.make(env_id, hand_id=hand_id, log_dir=str(tmp_path), **kw) as env:
        check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.stack
def test_reset_is_a_deterministic_episode_in_the_same_processes(hand_id, tmp_path):
    with make(hand_id, tmp_path, "hold_ball", privileged=True) as env:
        rng = np.random.default_rng(3)
        box = env.action_space
        actions = [rng.uniform(box.low, box.high).astype(np.float32) for _ in range(30)]
        env.reset(seed=1)
        pids = sorted(processes_with_env("QDD_HAND_ID", hand_id))
        first = episode(env, 7, actions)  # the reset aborts the episode seed 1 started
        env.step(actions[0])
        again = episode(env, 7, actions)
        assert same(first, again) and len(first) == 31
        assert sorted(processes_with_env("QDD_HAND_ID", hand_id)) == pids  # none relaunched
        assert not same(first[:2], [first[0], first[0]])  # the hand moved


@pytest.mark.stack
def test_an_episode_runs_to_its_verdict_and_is_recorded_when_asked(hand_id, tmp_path):
    with make(hand_id, tmp_path, overrides=SHORT, record=tmp_path / "eps") as env:
        kept = tmp_path / "kept.mcap"
        obs, info = env.reset(seed=0, options={"record": kept})
        assert info["record"] == str(kept) and info["phase"] == "approach"
        steps, done = 0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(obs["task_target_m"])
            steps, done = steps + 1, terminated or truncated
        assert truncated and not terminated and steps == env.max_steps == 59
        assert info["verdict"].scenario == "press" and reward <= 0.0  # a failed 0.3 s press
        env.reset(seed=0, options={"record": False})
        env.reset(seed=0)  # the env's own directory
        wait_for((tmp_path / "eps" / "press_e0002.mcap").exists, 10, "episode 2's file")
    counts = wait_for(functools.partial(_counts, kept), 10, "the kept episode's recording")
    assert counts["finger/0/command"] == counts["finger/1/command"] == 60  # every control tick
    assert counts["verdict"] == 1
    assert sorted(p.name for p in (tmp_path / "eps").iterdir()) == ["press_e0002.mcap"]


def _counts(path):
    try:
        return {k.split("/", 2)[2]: n for k, n in open_recording(path).counts.items()}
    except Exception:  # not finished yet
        return None


@pytest.mark.stack
def test_a_bad_action_raises_naming_the_space_and_sends_nothing(hand_id, tmp_path):
    with make(hand_id, tmp_path) as env:
        env.reset(seed=0)
        got = []
        conf = zenoh.Config()
        conf.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{env.port}"]')
        conf.insert_json5("scouting/multicast/enabled", "false")
        with zenoh.open(conf) as s:
            s.declare_subscriber(f"hand/{hand_id}-e0/finger/*/command", got.append)
            time.sleep(0.5)
            bad = [np.zeros((3, 2)), np.full((2, 2), np.nan), np.array([["a", "b"]] * 2), None]
            for action in bad:
                with pytest.raises(ValueError, match=r"a Box of shape \(2, 2\)"):
                    env.step(action)
            time.sleep(0.3)
            assert got == []  # nothing reached the boards
            env.step(np.zeros((2, 2)))
            wait_for(lambda: len(got) == 2, 5, "the good action's two commands")


@pytest.mark.stack
def test_a_killed_service_makes_the_next_step_raise_within_seconds(hand_id, tmp_path):
    with make(hand_id, tmp_path) as env:
        obs, _ = env.reset(seed=0)
        env.step(obs["task_target_m"])
        (foc,) = [
            p for p in processes_with_env("QDD_HAND_ID", hand_id) if "--finger 1" in cmdline(p)
        ]
        os.kill(foc, signal.SIGKILL)
        t0 = time.monotonic()
        with pytest.raises(StackError, match="foc1"):
            for _ in range(env.max_steps):
                env.step(obs["task_target_m"])
        assert time.monotonic() - t0 < 5.0
        with pytest.raises(StackError):
            env.reset(seed=0)  # the stack is gone: a clear error, not a hang


@pytest.mark.stack
def test_an_exception_in_the_users_loop_leaves_no_process(hand_id, tmp_path):
    with pytest.raises(RuntimeError), make(hand_id, tmp_path) as env:
        env.reset(seed=0)
        assert processes_with_env("QDD_HAND_ID", hand_id)
        raise RuntimeError("the user's loop failed")
    assert not processes_with_env("QDD_HAND_ID", hand_id)


@pytest.mark.stack
@pytest.mark.parametrize("end", ["sigkill", "exit"])
def test_a_killed_or_exited_script_leaves_no_process(hand_id, tmp_path, end):
    """SIGKILL: the services see their launcher gone; a plain exit with the env unclosed:
    the env's finalizer stops them."""
    last = "os.kill(os.getpid(), signal.SIGKILL)" if end == "sigkill" else "sys.exit(0)"
    script = textwrap.dedent(f"""
        import os, signal, sys
        from qddhand.gym import HandEnv
        env = HandEnv("press", hand_id={hand_id!r}, log_dir={str(tmp_path)!r})
        env.reset(seed=0)
        print("up", flush=True)
        {last}
    """)
    p = subprocess.run(
        [sys.executable, "-c", script],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
        timeout=120,
        check=False,
    )
    assert p.stdout.strip() == "up", p.stdout
    wait_for(lambda: not processes_with_env("QDD_HAND_ID", hand_id), 15, "the services to stop")


@pytest.mark.stack
def test_an_async_vector_env_runs_isolated_stacks(tmp_path):
    ids = [f"v{os.getpid()}x{i}" for i in range(2)]
    fns = [
        functools.partial(HandEnv, "press", hand_id=h, overrides=SHORT, log_dir=str(tmp_path / h))
        for h in ids
    ]
    envs = gym.vector.AsyncVectorEnv(fns, context="spawn")  # fresh workers, no forked threads
    try:
        obs, _ = envs.reset(seed=[4, 4])
        for _ in range(5):
            obs, *_ = envs.step(obs["task_target_m"])
        assert np.array_equal(obs["joint_angle_rad"][0], obs["joint_angle_rad"][1])
        assert all(processes_with_env("QDD_HAND_ID", h) for h in ids)  # a stack each
    finally:
        envs.close()
    wait_for(
        lambda: not any(processes_with_env("QDD_HAND_ID", h) for h in ids), 15, "no process left"
    )
