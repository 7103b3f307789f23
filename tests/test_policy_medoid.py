"""The medoid option of LDP (consensus_samples): which plan it executes, its noise, its config checks."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest
import torch

from test_policy_ldp import make_config, make_policy, obs_batch

FAST = dict(sampler="DDIM", num_inference_steps=2, n_action_steps=2)


def test_the_medoid_is_the_plan_nearest_the_others_from_the_current_step_on(monkeypatch):
    n, b = 5, 2
    model = make_policy(consensus_samples=n, **FAST).sampling_model
    plans = torch.zeros(b * n, 8, 2)
    plans[0:5, :, 0] = torch.tensor([0.8, 0.9, -1.0, 1.0, 1.1])[:, None]  # env 0: 0.9, the median
    plans[1, 0] = -5.0  # but step 0 lies before the current step (n_obs_steps 2): it does not count
    plans[5:10] = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.3, 0.3], [1.0, 1.0]])[:, None]  # env 1: (0.3, 0.3)
    calls = []

    def scripted(cond, noise=None, generator=None, **kw):
        calls.append(cond.shape[0])
        return plans

    monkeypatch.setattr(model, "conditional_sample", scripted)
    chosen = model.generate_actions(obs_batch(b))
    assert calls == [b * n]  # all N samples of every env in one batch
    torch.testing.assert_close(chosen, torch.stack([plans[1, 1:3], plans[8, 1:3]]))


def test_an_envs_medoid_depends_on_its_own_generator_only():
    n = 3
    policy = make_policy(consensus_samples=n, **FAST)
    batch = obs_batch(2)
    gens = lambda seeds: [torch.Generator().manual_seed(s) for s in seeds]  # noqa: E731
    both = policy.predict_action_chunk(batch, generator=gens([5, 6]))
    alone = policy.predict_action_chunk({k: v[1:] for k, v in batch.items()}, generator=gens([6]))
    torch.testing.assert_close(both[1:], alone)
    # The same as sampling the N plans from explicit noise drawn in that order.
    noise = torch.randn(n, 8, 2, generator=torch.Generator().manual_seed(6))
    torch.testing.assert_close(alone, policy.predict_action_chunk({k: v[1:] for k, v in batch.items()}, noise=noise))


def test_one_sample_is_the_papers_single_draw():
    policy = make_policy(**FAST)
    assert policy.config.consensus_samples == 1
    batch, noise = obs_batch(2), torch.randn(2, 8, 2, generator=torch.Generator().manual_seed(0))
    plan = policy.sampling_model.conditional_sample(policy.sampling_model.global_conditioning(batch), noise=noise)
    torch.testing.assert_close(policy.predict_action_chunk(batch, noise=noise), plan[:, 1:3])


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"consensus_samples": 0}, "consensus_samples=0 must be >= 1"),
        ({"consensus_samples": 4, "num_candidates": 4}, "choose the plan by the medoid or by the footprint check"),
    ],
)
def test_medoid_config_refuses_bad_values(overrides, message):
    with pytest.raises(ValueError, match=message):
        make_config(**overrides)


def test_model_card_says_the_medoid_is_executed():
    from lerobot_policy_ldp.model_card import candidates_text

    assert candidates_text(make_config(consensus_samples=8)) == (
        "off: the medoid of 8 samples is executed (`consensus_samples`; the paper executes one)"
    )


def test_the_benchmark_records_the_medoid_setting():
    from ldp_hub.controllers import make_controller

    controller = make_controller("ldp_hub/pretrained/ldp@consensus_samples=3")
    assert controller.settings["consensus_samples"] == 3 and controller.policy.config.consensus_samples == 3
