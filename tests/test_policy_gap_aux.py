"""The auxiliary gap loss of LDP (gap_aux_weight): its targets, its loss, its gradient, its config
checks, and a warm start into it."""

from __future__ import annotations

import math
import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pytest
import torch

from lerobot_policy_ldp.gap_targets import GAP_SIDES, CostmapGaps
from lerobot_policy_ldp.modeling_ldp import LdpPolicy
from test_policy_ldp import COSTMAP_KEY, make_config, make_policy, obs_batch, train_batch

RES = 12.0 / 84  # the sensor's metres per pixel
FREE = 1.0  # the free level in [0, 1]
DDIM = dict(sampler="DDIM", num_inference_steps=2)  # deterministic given the initial noise


def free_costmap() -> torch.Tensor:
    return torch.full((1, 3, 84, 84), FREE)


def pixel(x: float, y: float) -> tuple[int, int]:
    """The (row, col) whose centre is robot-frame (x forward, y left), as the sensor lays it out."""
    row, col = 42 - 0.5 - x / RES, 42 - 0.5 - y / RES
    assert abs(row - round(row)) < 1e-6 and abs(col - round(col)) < 1e-6, (x, y)
    return round(row), round(col)


def test_each_side_measures_from_its_bumper_to_the_nearest_obstacle_pixel_in_its_swath():
    gaps = CostmapGaps(84, 12.0, robot_length=1.0, robot_width=0.7)
    assert GAP_SIDES == ("behind", "ahead", "left", "right")
    costmap = free_costmap()
    torch.testing.assert_close(gaps(costmap), torch.ones(1, 4))  # nothing seen: every gap capped
    obstacles = {  # robot-frame centres of obstacle pixels: (x, y)
        "behind": (-6.5 * RES, 0.5 * RES),  # 0.929 m behind the centre, on the axis
        "ahead": (4.5 * RES, -1.5 * RES),  # 0.643 m ahead
        "left": (0.5 * RES, 5.5 * RES),  # 0.786 m to the left
        "far behind, off the swath": (-4.5 * RES, 4.5 * RES),  # 0.64 m left of the axis: not behind
    }
    for x, y in obstacles.values():
        costmap[0, :, *pixel(x, y)] = 0.0
    got = gaps(costmap)[0]
    want = [-0.5 + 6.5 * RES, 4.5 * RES - 0.5, 5.5 * RES - 0.35, 1.0]
    torch.testing.assert_close(got, torch.tensor(want), atol=1e-5, rtol=0)
    # a nearer obstacle behind, in the swath's 0.1 m margin (0.36 m right of the axis), wins
    costmap[0, :, *pixel(-4.5 * RES, -2.5 * RES)] = 0.0
    assert gaps(costmap)[0, 0] == pytest.approx(4.5 * RES - 0.5, abs=1e-5)
    # footprint (100) and unknown (200) pixels are not obstacles
    costmap = free_costmap()
    costmap[0, :, 60:, :] = 200 / 255
    costmap[0, :, 38:46, 39:45] = 100 / 255
    torch.testing.assert_close(gaps(costmap), torch.ones(1, 4))


def test_the_costmap_gaps_agree_with_the_simulators_laser_gaps():
    from ldp_hub.recorder import make_env

    env = make_env("static", split="train").unwrapped
    images, laser = [], []
    for seed in range(300000, 300060):
        obs, _ = env.reset(seed=seed)
        images.append(obs["pixels"]["costmap"])
        laser.append(env.bumper_gaps())
    env.close()
    x = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float() / 255.0  # as LeRobot feeds images
    got = CostmapGaps(84, 12.0, 1.0, 0.7)(x)[:, :2].numpy()
    laser = np.array(laser)
    assert ((got < 1.0) | (laser < 1.0)).sum() >= 10  # the seeds have obstacles near a bumper
    assert np.abs(got - laser).max() <= 2 * RES  # pixel centres against laser hits


def test_without_the_weight_the_loss_is_the_denoising_loss_alone():
    policy = make_policy()
    assert policy.config.gap_aux_weight == 0.0 and not hasattr(policy.model, "gap_head")
    policy.train()
    torch.manual_seed(3)
    loss, out = policy.forward(train_batch())
    assert out is None
    torch.manual_seed(3)
    torch.testing.assert_close(loss, policy.model.losses(train_batch())["denoise"])


def test_the_loss_adds_the_weighted_gap_error_and_logs_both_parts():
    weight = 0.5
    policy = make_policy(gap_aux_weight=weight)
    policy.train()
    batch = train_batch(b=3)
    torch.manual_seed(3)
    loss, out = policy.forward(batch)
    assert set(out) == {"denoise", "gap_mse"}
    assert loss.item() == pytest.approx(out["denoise"] + weight * out["gap_mse"], rel=1e-5)
    img = batch[COSTMAP_KEY]
    target = CostmapGaps(84, 12.0, 1.0, 0.7)(img.flatten(0, 1))
    feature = policy.model.costmap_encoder(img.flatten(0, 1))
    want = ((policy.model.gap_head(feature) - target) ** 2).mean()
    assert out["gap_mse"] == pytest.approx(want.item(), rel=1e-5)
    torch.manual_seed(3)
    per_sample, _ = policy.forward(batch, reduction="none")
    assert per_sample.shape == (3,) and per_sample.mean().item() == pytest.approx(loss.item(), rel=1e-5)


def test_the_gap_error_trains_the_costmap_encoder_and_head_but_not_the_unet():
    policy = make_policy(gap_aux_weight=1.0)
    policy.train()
    batch = train_batch()
    feature = policy.model._conditioning(batch)[1]
    policy.model.gap_loss(batch, feature).mean().backward()
    grads = {name: p.grad for name, p in policy.model.named_parameters()}
    assert all(grads[n] is not None and grads[n].abs().sum() > 0 for n in grads if n.startswith(("gap_head", "costmap_encoder.out")))
    assert all(grads[n] is None for n in grads if n.startswith("unet."))


def test_sampling_does_not_use_the_head():
    plain, aux = make_policy(seed=1, **DDIM), make_policy(seed=1, gap_aux_weight=1.0, **DDIM)
    aux.load_state_dict({**aux.state_dict(), **plain.state_dict()})  # the same weights, plus a head
    noise = torch.randn(2, 8, 2, generator=torch.Generator().manual_seed(0))
    batch = obs_batch(2)
    torch.testing.assert_close(aux.predict_action_chunk(batch, noise=noise), plain.predict_action_chunk(batch, noise=noise))


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"gap_aux_weight": -0.1}, "gap_aux_weight=-0.1 must be a finite number >= 0"),
        ({"gap_aux_weight": math.nan}, "gap_aux_weight=nan must be a finite number >= 0"),
        ({"gap_aux_weight": 1.0, "use_costmap": False}, "gap_aux_weight=1.0 needs use_costmap=true"),
    ],
)
def test_bad_weights_are_refused(overrides, message):
    with pytest.raises(ValueError, match=message):
        make_config(**overrides)


def test_a_warm_start_into_the_gap_loss_adds_only_the_head_and_round_trips(tmp_path):
    from ldp_hub.pretrained.warm_start import WarmStartConfig, warm_start

    old = make_policy(seed=2, **DDIM)
    old.save_pretrained(tmp_path / "old")
    report = warm_start(WarmStartConfig(checkpoint=tmp_path / "old", output=tmp_path / "new",
                                        overrides={"gap_aux_weight": 1.0}))
    assert report["fresh"] and all(".gap_head." in k for k in report["fresh"])
    new = LdpPolicy.from_pretrained(tmp_path / "new")
    assert new.config.gap_aux_weight == 1.0
    noise = torch.randn(2, 8, 2, generator=torch.Generator().manual_seed(0))
    batch = obs_batch(2)
    torch.testing.assert_close(new.predict_action_chunk(batch, noise=noise), old.predict_action_chunk(batch, noise=noise))
    new.save_pretrained(tmp_path / "again")
    again = LdpPolicy.from_pretrained(tmp_path / "again")
    torch.testing.assert_close(again.model.gap_head.weight, new.model.gap_head.weight)


def test_the_model_card_says_the_encoder_was_trained_with_the_gap_loss():
    from lerobot_policy_ldp.model_card import make_model_card

    def card(**overrides) -> str:
        return str(make_model_card(make_policy(**overrides), "ldp-hub/ldp_nav", None, None))

    assert "`gap_aux_weight` 0.5, a linear head used in training only" in card(gap_aux_weight=0.5)
    assert "gap_aux_weight" not in card()
