"""The hand as a Gymnasium environment on the real multi-process stack (extra ``[gym]``;
docs/how-to/train-a-policy.md)::

    import gymnasium as gym
    import qddhand.gym  # registers qddhand/Press-v0 and qddhand/HoldBall-v0

    with gym.make("qddhand/Press-v0") as env:
        obs, info = env.reset(seed=0)
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
"""

from __future__ import annotations

try:
    import gymnasium
except ModuleNotFoundError:  # pragma: no cover - the extra is not installed
    raise ModuleNotFoundError(
        "qddhand.gym needs gymnasium: pip install 'qddhand[gym]'", name="gymnasium"
    ) from None

from qddhand.gym.env import HandEnv, StackError

__all__ = ["IDS", "HandEnv", "StackError"]

#: The registered ids and their scenarios.
IDS = {"qddhand/Press-v0": "press", "qddhand/HoldBall-v0": "hold_ball"}

for _id, _scenario in IDS.items():
    if _id not in gymnasium.registry:
        gymnasium.register(_id, entry_point=HandEnv, kwargs={"scenario": _scenario})
