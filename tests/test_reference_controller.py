"""The pure-pursuit reference controller: Ackermann limits, and behaviour on fixed seeds."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from ldp_hub.experts.pure_pursuit import PurePursuit
from lerobot_env_ldp import GYM_IDS


def run(scenario: str, seeds) -> dict:
    env = gym.make(GYM_IDS[scenario], split="test")
    controller = PurePursuit()
    outcomes = {"success": 0, "collision": 0, "stuck": 0}
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        controller.reset()
        while True:
            action = controller.act(obs, info)
            assert abs(action[0]) <= 0.6 + 1e-6 and abs(action[1]) <= 0.785 + 1e-6
            obs, _, term, trunc, info = env.step(action)
            if term or trunc:
                break
        outcomes["success" if info["is_success"] else "collision" if info["is_collision"] else "stuck"] += 1
    return outcomes


def test_batched_and_single_actions_agree():
    vec = gym.vector.SyncVectorEnv([lambda: gym.make(GYM_IDS["static"]) for _ in range(3)])
    obs, info = vec.reset(seed=[0, 1, 2])
    batched = PurePursuit().act(obs, info)
    assert batched.shape == (3, 2)
    for i in range(3):
        one = PurePursuit().act(
            {"agent_pos": obs["agent_pos"][i], "pixels": {"costmap": obs["pixels"]["costmap"][i]}},
            {"global_path": info["global_path"][i]},
        )
        np.testing.assert_allclose(one, batched[i])
    vec.close()


def test_goal_straight_ahead_is_driven_at_full_speed_without_steering():
    path = np.stack([np.linspace(0, 5, 100), np.zeros(100)], axis=1)
    costmap = np.full((84, 84, 3), 255, np.uint8)
    action = PurePursuit().act({"agent_pos": np.array([5, 0, 0, 0, 0]), "pixels": {"costmap": costmap}}, {"global_path": path})
    np.testing.assert_allclose(action, [0.6, 0.0], atol=1e-6)


@pytest.mark.slow
def test_reaches_the_goal_in_80_of_100_dynamic_episodes():
    outcomes = run("dynamic", range(100))
    assert outcomes["success"] >= 80, outcomes
