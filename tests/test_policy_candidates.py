"""The candidate-plan option of LDP: kinematic roll-out, footprint test, choice, config checks."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import math

import numpy as np
import pytest
import torch

from lerobot_policy_ldp.candidates import FootprintChecker, choose_candidates
from test_policy_ldp import make_config, make_policy, obs_batch
from policy_fixtures import COSTMAP_KEY

RES = 12.0 / 84


def checker(margin: float = 0.1) -> FootprintChecker:
    return FootprintChecker(84, 12.0, 1.0, 0.7, 1.0, 0.4, 2, margin)


def free_costmap(b: int = 1) -> torch.Tensor:
    return torch.ones(b, 3, 84, 84)


def wall_ahead(costmap: torch.Tensor, x: float) -> torch.Tensor:
    """Obstacle pixels (level 0) across the window at robot-frame x metres ahead."""
    row = math.floor(42 - x / RES)
    costmap[:, :, row, 20:64] = 0.0
    return costmap


def constant(v: float, steer: float, steps: int = 7) -> torch.Tensor:
    return torch.tensor([[v, steer]] * steps).unsqueeze(0)


def test_rollout_follows_the_bicycle_model():
    poses = checker().poses(torch.cat([constant(0.5, 0.0), constant(0.5, 0.5), constant(-0.5, 0.0)]))
    assert poses.shape == (3, 7, 3)
    torch.testing.assert_close(poses[0, :, 0], 0.2 * torch.arange(1, 8, dtype=torch.float32))
    assert torch.all(poses[0, :, 1:] == 0)
    assert poses[1, -1, 1] > 0 and poses[1, -1, 2] > 0  # positive steering turns left
    torch.testing.assert_close(poses[1, -1, 2], torch.tensor(0.5 * 2.8 * math.tan(0.5)))  # yaw = v t tan(d) / L
    assert poses[2, -1, 0] < 0


def test_footprint_hits_a_wall_ahead_not_behind_and_matches_the_sensor_layout():
    c = checker(margin=0.0)
    costmap = wall_ahead(free_costmap(), 1.05)  # pixel row 34: x in (1.0, 1.143] m
    occ = c.obstacle_map(costmap)
    poses = c.poses(torch.cat([constant(0.6, 0.0), constant(-0.6, 0.0)])).unsqueeze(0)
    hits = c.hits(occ, poses)[0]
    # 0.24 m per step: the front edge (0.5 m ahead of the centre) is past x = 1.0 from step 3,
    # and after step 7 the rear edge (1.68 - 0.5 m) is past the wall.
    assert hits[0].tolist() == [False, False, True, True, True, True, False]
    assert not hits[1].any()
    # The robot's own pixels and unknown space are not obstacles.
    robot = free_costmap()
    robot[:, :, 38:46, 39:45] = 100 / 255
    robot[:, :, :10] = 200 / 255
    assert not c.obstacle_map(robot).any()


def test_margin_dilates_the_obstacles():
    costmap = wall_ahead(free_costmap(), 1.05)
    assert checker(0.0).obstacle_map(costmap).sum() == 44
    assert checker(0.1).obstacle_map(costmap).sum() == 3 * 46  # one pixel around
    with pytest.raises(ValueError, match=r"expected \(\.\.\., 84, 84\)"):
        checker().obstacle_map(torch.ones(1, 3, 64, 64))


def test_a_wall_to_the_left_is_seen_on_the_left():
    costmap = free_costmap()
    col = math.floor(42 - 1.05 / RES)  # y = +1.05 m (left)
    costmap[:, :, 20:64, col] = 0.0
    c = checker(margin=0.0)
    poses = c.poses(torch.cat([constant(0.6, 0.785), constant(0.6, -0.785)])).unsqueeze(0)
    hits = c.hits(c.obstacle_map(costmap), poses)[0]
    assert hits[0].any() and not hits[1].any()


def test_choice_takes_the_first_clear_candidate_else_the_latest_first_hit():
    t, f = True, False
    hits = torch.tensor(
        [
            [[t, t, t], [f, f, f], [f, f, f]],  # first clear: 1
            [[f, t, t], [f, f, t], [t, f, f]],  # none clear, latest first hit: 1 (step 2)
            [[f, f, t], [f, f, t], [t, t, t]],  # tie on the latest hit: the lowest index
        ]
    )
    assert choose_candidates(hits).tolist() == [1, 1, 0]


def test_progress_choice_takes_the_clear_candidate_that_drives_furthest():
    t, f = True, False
    hits = torch.tensor(
        [
            [[t, t, t], [f, f, f], [f, f, f]],  # two clear: the further one, 2
            [[f, t, t], [f, f, t], [t, f, f]],  # none clear: the latest first hit, 1, however slow
            [[f, f, t], [f, f, t], [t, t, t]],  # tie on the latest hit: the further, 1
            [[f, f, f], [f, f, f], [t, t, t]],  # equal progress: the lowest index
        ]
    )
    progress = torch.tensor([[3.0, 0.5, 1.0], [2.0, -1.0, 2.5], [0.2, 0.4, 9.0], [1.0, 1.0, 2.0]])
    assert choose_candidates(hits, progress).tolist() == [2, 1, 1, 0]


def test_policy_executes_the_plan_that_avoids_the_wall():
    policy = make_policy(num_candidates=2, n_action_steps=2)
    model = policy.sampling_model
    straight = torch.zeros(1, 8, 2)
    straight[..., 0] = 1.0  # normalised speed 1 = 0.6 m/s, steering 0
    backwards = torch.zeros(1, 8, 2)
    backwards[..., 0] = -1.0
    plans = torch.stack([straight, backwards], dim=1)  # (B=1, K=2, T, A)
    checker = model.candidate_checker()

    def chosen(costmap):
        return choose_candidates(model.plan_hits(plans, checker.obstacle_map(costmap), checker)).item()

    assert chosen(wall_ahead(free_costmap(), 1.05)) == 1  # the wall ahead: backwards
    assert chosen(free_costmap()) == 0


def test_progress_is_the_signed_distance_the_checked_steps_drive():
    policy = make_policy(num_candidates=3, candidate_choice="progress")
    model = policy.sampling_model
    plans = torch.zeros(1, 3, 8, 2)
    plans[0, 0, :, 0] = 1.0  # 0.6 m/s
    plans[0, 1, :, 0] = -1.0  # -0.6 m/s
    plans[0, 2, 0, 0] = 1.0  # then normalised 0 = 0 m/s; step 0 (before the current one) is not checked
    # 7 checked steps of 0.4 s from the current one (n_obs_steps - 1 = 1).
    torch.testing.assert_close(model.plan_progress(plans), torch.tensor([[1.68, -1.68, 0.0]]))


def test_check_reads_the_env_sensors_costmap_layout():
    """A wall 1.05 m ahead, drawn by lerobot_env_ldp's own sensor from a scan, is where the check
    looks for it (the two packages share no code, so this ties their conventions together)."""
    from lerobot_env_ldp.sim.params import SimParams
    from lerobot_env_ldp.sim.sensors import CostmapSensor

    p = SimParams()
    sensor = CostmapSensor(p.n_beams, p.laser_range, p.costmap_size, p.costmap_extent, p.robot_length, p.robot_width)
    cos = np.cos(sensor.beam_angles)
    ranges = np.where(cos > 0.2, 1.05 / np.maximum(cos, 1e-6), p.laser_range)  # a wall across x = 1.05 m
    costmap = torch.from_numpy(sensor.costmap(ranges)).permute(2, 0, 1)[None].float() / 255
    c = checker(margin=0.0)
    poses = c.poses(torch.cat([constant(0.6, 0.0), constant(-0.6, 0.0), constant(0.6, 0.785)])).unsqueeze(0)
    hits = c.hits(c.obstacle_map(costmap), poses)[0]
    assert hits[0, 2] and not hits[0, :2].any()  # straight on: the front edge passes x = 1.0 at step 3
    assert not hits[1].any()  # backwards: clear
    assert hits[2].any()  # a full left turn (1 m radius) sweeps its front corner past x = 1.05


def test_policy_robot_and_costmap_fields_match_the_envs_defaults():
    """The check's robot and window fields repeat lerobot_env_ldp's defaults (the policy package
    does not depend on the env package); this keeps the two copies equal."""
    from lerobot_env_ldp.sim.params import SimParams

    p, c = SimParams(), make_config(num_candidates=4)
    assert (c.robot_length, c.robot_width, c.wheelbase) == (p.robot_length, p.robot_width, p.wheelbase)
    assert (c.control_period, c.costmap_extent) == (p.dt, p.costmap_extent)
    assert tuple(c.action_low) == (-p.max_speed, -p.max_steering)
    assert tuple(c.action_high) == (p.max_speed, p.max_steering)


def plan_counting_unet_calls(policy, batch, noise):
    """The chosen action chunk and the batch size of every U-Net call that planned it."""
    calls = []
    hook = policy.sampling_model.unet.register_forward_hook(lambda m, i, o: calls.append(i[0].shape[0]))
    try:
        return policy.predict_action_chunk(batch, noise=noise), calls
    finally:
        hook.remove()


@pytest.mark.parametrize("choice", ["first", "progress"])
def test_candidates_are_sampled_only_where_the_first_plan_fails(choice):
    k, b = 4, 3
    policy = make_policy(
        num_candidates=k, candidate_choice=choice, sampler="DDIM", num_inference_steps=2, n_action_steps=2
    )
    model = policy.sampling_model
    batch = obs_batch(b)  # random levels: a quarter of the pixels are obstacles, every plan fails
    batch[COSTMAP_KEY][0] = 1.0  # env 0 sees free space: its first plan passes
    noise = torch.randn(b * k, 8, 2, generator=torch.Generator().manual_seed(1))
    chosen, calls = plan_counting_unet_calls(policy, batch, noise)
    assert chosen.shape == (b, 2, 2) and torch.isfinite(chosen).all() and chosen.abs().max() <= 1.0
    # Both guidance branches per step: first B plans, then K - 1 more for envs 1 and 2 only.
    assert calls == [2 * b] * 2 + [2 * 2 * (k - 1)] * 2
    # The same choice as sampling all K candidates at once and choosing among them, except that
    # a first plan that passes is kept (env 0) whichever the rule.
    cond = model.global_conditioning(batch).repeat_interleave(k, dim=0)
    every = model.conditional_sample(cond, noise=noise).unflatten(0, (b, k))
    checker = model.candidate_checker()
    hits = model.plan_hits(every, checker.obstacle_map(batch[COSTMAP_KEY][:, -1]), checker)
    progress = model.plan_progress(every) if choice == "progress" else None
    index = torch.where(hits[:, 0].any(dim=-1), choose_candidates(hits, progress), 0)
    if choice == "progress":  # the rule matters here: it picks other candidates than the first rule
        assert (index[1:] != choose_candidates(hits)[1:]).any()
    expected = every[torch.arange(b), index][:, 1:3]
    torch.testing.assert_close(chosen, expected)
    assert not hits[0, 0].any()


def test_retry_rounds_stop_for_the_envs_that_found_a_clear_plan(monkeypatch):
    k, b = 4, 3
    policy = make_policy(
        num_candidates=k, candidate_rounds=[2, k], sampler="DDIM", num_inference_steps=2, n_action_steps=2
    )
    model = policy.sampling_model
    batch = obs_batch(b)
    noise = torch.randn(b * k, 8, 2, generator=torch.Generator().manual_seed(2))
    t, f = True, False
    # Per call of the check: env 0's first plan passes; env 1's second plan passes (round 1);
    # env 2 finds none in either round, its first contact latest on its third plan.
    scripted = iter([
        torch.tensor([[[f, f]], [[t, t]], [[t, t]]]),
        torch.tensor([[[f, f]], [[t, t]]]),
        torch.tensor([[[f, t], [t, t]]]),
    ])
    monkeypatch.setattr(model, "plan_hits", lambda plans, obstacles, checker: next(scripted))
    chosen, calls = plan_counting_unet_calls(policy, batch, noise)
    # Both guidance branches per step: 3 first plans, 1 more for envs 1 and 2, 2 more for env 2.
    assert calls == [2 * 3] * 2 + [2 * 2] * 2 + [2 * 2] * 2
    cond = model.global_conditioning(batch).repeat_interleave(k, dim=0)
    every = model.conditional_sample(cond, noise=noise).unflatten(0, (b, k))
    expected = every[torch.arange(b), torch.tensor([0, 1, 2])][:, 1:3]
    torch.testing.assert_close(chosen, expected)


def test_min_progress_resamples_a_clear_first_plan_that_barely_moves():
    k, b = 4, 2
    kwargs = dict(num_candidates=k, candidate_choice="progress", sampler="DDIM", num_inference_steps=2, n_action_steps=2)
    model = make_policy(**kwargs).sampling_model
    batch = obs_batch(b)
    batch[COSTMAP_KEY][:] = 1.0  # free space: every plan passes the footprint check
    noise = torch.randn(b * k, 8, 2, generator=torch.Generator().manual_seed(3))
    cond = model.global_conditioning(batch).repeat_interleave(k, dim=0)
    every = model.conditional_sample(cond, noise=noise).unflatten(0, (b, k))
    progress = model.plan_progress(every)  # (B, K) metres
    slow = int(progress[:, 0].argmin())
    assert progress[slow, 0] < progress[1 - slow, 0]
    # A threshold between the two first plans: only the slower one is resampled.
    threshold = float(progress[:, 0].mean())
    policy = make_policy(**kwargs, candidate_min_progress=threshold)
    policy.sampling_model.load_state_dict(model.state_dict())
    chosen, calls = plan_counting_unet_calls(policy, batch, noise)
    assert calls == [2 * b] * 2 + [2 * (k - 1)] * 2
    index = torch.zeros(b, dtype=torch.long)
    index[slow] = progress[slow].argmax()  # the clear candidate that drives furthest, maybe the first
    torch.testing.assert_close(chosen, every[torch.arange(b), index][:, 1:3])


def test_one_round_is_the_default():
    assert make_config(num_candidates=16).candidate_totals == [16]
    assert make_config(num_candidates=16, candidate_rounds=[4, 16]).candidate_totals == [4, 16]


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"num_candidates": 0}, "num_candidates=0 must be >= 1"),
        ({"num_candidates": 4, "candidate_check_steps": 8}, "candidate_check_steps=8 must be in [1, "),
        ({"num_candidates": 4, "wheelbase": 0.0}, "wheelbase=0.0 must be > 0"),
        ({"num_candidates": 4, "action_low": (0.6, 0.785)}, "must be (speed, steering) pairs with low < high"),
        ({"num_candidates": 4, "use_costmap": False}, "it needs use_costmap=true"),
        ({"num_candidates": 4, "candidate_choice": "best"}, "candidate_choice='best' is not one of ['first', 'progress']"),
        ({"num_candidates": 4, "candidate_rounds": [2, 3]}, "candidate_rounds=[2, 3] must be increasing plan counts"),
        ({"num_candidates": 4, "candidate_rounds": [3, 2, 4]}, "up to num_candidates=4"),
        ({"num_candidates": 4, "candidate_rounds": [1, 4]}, "from >= 2"),
        ({"candidate_rounds": [4]}, "candidate_rounds=[4] must be"),
        ({"num_candidates": 4, "candidate_min_progress": 0.3}, "needs candidate_choice='progress' (got 'first')"),
        (
            {"num_candidates": 4, "candidate_choice": "progress", "candidate_min_progress": float("nan")},
            "candidate_min_progress=nan must be a finite number of metres",
        ),
    ],
)
def test_candidate_config_refuses_bad_values(overrides, message):
    with pytest.raises(ValueError) as err:
        make_config(**overrides)
    assert message in str(err.value)


def test_default_is_the_papers_single_sample():
    c = make_config()
    assert c.num_candidates == 1 and c.candidate_choice == "first"
    assert c.candidate_steps == 7
    assert np.allclose(c.action_low, (-0.6, -0.785)) and np.allclose(c.action_high, (0.6, 0.785))
    assert COSTMAP_KEY in c.required_inputs()


def test_model_card_says_which_candidate_is_executed():
    from lerobot_policy_ldp.model_card import candidates_text

    assert candidates_text(make_config()).startswith("off: the one sample is executed")
    first = candidates_text(make_config(num_candidates=8))
    assert first == "8 sampled per plan; the first whose footprint roll-out stays off the costmap's obstacles for 7 steps is executed"
    progress = candidates_text(make_config(num_candidates=16, candidate_choice="progress"))
    assert progress.startswith("16 sampled per plan; the first plan is executed if its footprint")
    assert progress.endswith("else the clear candidate that drives furthest")
    rounds = candidates_text(make_config(num_candidates=16, candidate_rounds=[4, 16], candidate_choice="progress"))
    assert rounds.startswith("16 sampled per plan (in rounds, up to 4, 16 plans in all, until a round brings a clear one);")
    slow = candidates_text(make_config(num_candidates=16, candidate_choice="progress", candidate_min_progress=0.3))
    assert "stays off the costmap's obstacles for 7 steps and it drives at least 0.3 m, else the clear" in slow
    slow_rounds = candidates_text(make_config(num_candidates=16, candidate_rounds=[4, 16], candidate_choice="progress",
                                              candidate_min_progress=0.3))
    assert "until a round brings a clear one that drives that far);" in slow_rounds
