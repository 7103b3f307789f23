"""The shipped pretrained LDP: loads from its folder and by Hub id, plans finite, in-limit actions
(test_policy_cli runs it under lerobot-eval)."""

from __future__ import annotations

import shutil

import gymnasium as gym
import lerobot_env_ldp  # noqa: F401  (registers the gym ids)
import numpy as np
import pytest
import torch

from ldp_hub.pretrained import HUB_ID, PRETRAINED_LDP

pytestmark = pytest.mark.skipif(not (PRETRAINED_LDP / "config.json").exists(), reason="no shipped checkpoint in this checkout")


def rollout_actions(policy, steps: int = 6) -> np.ndarray:
    from lerobot.envs.utils import preprocess_observation
    from lerobot.policies.factory import make_pre_post_processors

    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(PRETRAINED_LDP))
    vec = gym.vector.SyncVectorEnv([lambda: gym.make("lerobot_env_ldp/Dynamic-v0") for _ in range(2)])
    obs, _ = vec.reset(seed=[0, 1])
    policy.reset()
    actions = []
    for _ in range(steps):
        batch = preprocess_observation(obs)
        batch["task"] = list(vec.call("task_description"))
        with torch.inference_mode():
            action = post(policy.select_action(pre(batch))).numpy()
        actions.append(action)
        obs, *_ = vec.step(action)
    vec.close()
    return np.stack(actions)


def test_shipped_checkpoint_is_small_and_plans_in_limits():
    from lerobot_policy_ldp import LdpPolicy

    size = sum(f.stat().st_size for f in PRETRAINED_LDP.iterdir())
    assert size < 25 * 2**20
    assert "lerobot-train" in (PRETRAINED_LDP / "README.md").read_text()
    policy = LdpPolicy.from_pretrained(PRETRAINED_LDP)
    policy.config.sampler, policy.config.num_inference_steps = "DDIM", 2
    torch.manual_seed(0)
    actions = rollout_actions(policy)
    assert np.isfinite(actions).all()
    assert (np.abs(actions[..., 0]) <= 0.6 + 1e-5).all() and (np.abs(actions[..., 1]) <= 0.785 + 1e-5).all()


def test_loads_by_hub_id_from_the_hub_cache_offline(tmp_path, monkeypatch):
    from huggingface_hub import constants

    from lerobot_policy_ldp import LdpPolicy

    cache = tmp_path / "hub"
    repo = cache / ("models--" + HUB_ID.replace("/", "--"))
    revision = "0" * 40
    shutil.copytree(PRETRAINED_LDP, repo / "snapshots" / revision)
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text(revision)
    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(cache))
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)
    policy = LdpPolicy.from_pretrained(HUB_ID, cache_dir=str(cache))
    local = LdpPolicy.from_pretrained(PRETRAINED_LDP)
    for a, b in zip(policy.state_dict().values(), local.state_dict().values()):
        assert torch.equal(a, b)
