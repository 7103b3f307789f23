"""The LeRobot env plugin: `--env.type=ldp` builds the vector env with the dataset's keys."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("lerobot")

from lerobot.envs.configs import EnvConfig  # noqa: E402
from lerobot.envs.factory import make_env  # noqa: E402
from lerobot.envs.utils import env_to_policy_features, preprocess_observation  # noqa: E402

import lerobot_env_ldp  # noqa: E402,F401  (registers the config)
from lerobot_env_ldp.config import LDPEnvConfig  # noqa: E402


def test_config_is_registered_under_ldp():
    assert EnvConfig.get_choice_class("ldp") is LDPEnvConfig
    cfg = LDPEnvConfig(task="maze")
    assert cfg.type == "ldp" and cfg.gym_id == "lerobot_env_ldp/Maze-v0" and cfg.fps == 2.5


@pytest.mark.parametrize("task", ["dynamic", "zigzag"])
def test_make_env_gives_the_dataset_keys_after_preprocess(task):
    cfg = LDPEnvConfig(task=task)
    envs = make_env(cfg, n_envs=2)
    vec = envs["ldp"][0]
    try:
        obs, info = vec.reset(seed=[0, 1])
        batch = preprocess_observation(obs)
        expected = {
            "observation.images.costmap": (2, 3, 84, 84),
            "observation.state": (2, 5),
            "observation.environment_state": (2, 8),
        }
        assert {k: tuple(v.shape) for k, v in batch.items()} == expected
        assert all(v.dtype == torch.float32 for v in batch.values())
        img = batch["observation.images.costmap"]
        assert 0.0 <= img.min() and img.max() <= 1.0
        features = env_to_policy_features(cfg)
        assert {k: tuple(f.shape) for k, f in features.items()} == {**{k: v[1:] for k, v in expected.items()}, "action": (2,)}
        obs, reward, term, trunc, info = vec.step(np.zeros((2, 2), dtype=np.float32))
        assert "is_success" in info and reward.shape == (2,)
        assert vec.envs[0].spec.max_episode_steps == 200
    finally:
        vec.close()


def test_lerobot_rollout_option_is_accepted():
    env = lerobot_env_ldp.LDPNavEnv("static")
    env.reset(seed=0, options={"lerobot_new_rollout": True})


def test_bad_task_lists_the_scenarios():
    with pytest.raises(ValueError, match="unknown scenario 'Static-v0'.*static"):
        LDPEnvConfig(task="Static-v0")
