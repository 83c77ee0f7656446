"""A random policy on the hand's Gymnasium env: the press, on the real multi-process stack.

Each action is the press task's own fingertip target plus uniform noise (m); the episode
ends at its time limit with physics' verdict. Prints each episode's return and verdict.

    python examples/random_policy.py --episodes 3 --noise-m 0.005
"""

import argparse

import gymnasium as gym
import numpy as np

import qddhand.gym  # noqa: F401 (registers qddhand/Press-v0 and qddhand/HoldBall-v0)

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--episodes", type=int, default=3)
ap.add_argument("--noise-m", type=float, default=0.005, help="action noise, m")
ap.add_argument("--duration-s", type=float, default=2.5, help="episode length, s")
a = ap.parse_args()

rng = np.random.default_rng(0)
with gym.make("qddhand/Press-v0", overrides={"duration_s": a.duration_s}) as env:
    for episode in range(a.episodes):
        obs, info = env.reset(seed=episode)
        total, done = 0.0, False
        while not done:
            noise = rng.uniform(-a.noise_m, a.noise_m, size=env.action_space.shape)
            action = (obs["task_target_m"] + noise).astype(np.float32)
            obs, reward, terminated, truncated, info = env.step(action)
            total, done = total + reward, terminated or truncated
        verdict = info.get("verdict")
        print(
            f"episode {episode}: return {total:.2f}, {verdict.reason if verdict else 'no verdict'}"
        )
