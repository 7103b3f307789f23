"""The simulator and the gymnasium env: behaviour on hand-made layouts and fixed seeds."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from lerobot_env_ldp import GYM_IDS, SCENARIOS, LDPNavEnv, SimParams
from lerobot_env_ldp.sim.sensors import FREE, OBSTACLE, ROBOT, UNKNOWN
from lerobot_env_ldp.sim.world import Rect

RES = 12.0 / 84


def layout_env(obstacles, start, goal, **options):
    env = LDPNavEnv("static", **options)
    obs, info = env.reset(options={"layout": {"obstacles": obstacles, "start": start, "goal": goal}})
    return env, obs, info


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_check_env(scenario):
    env = gym.make(GYM_IDS[scenario], render_mode="rgb_array").unwrapped
    check_env(env, skip_render_check=False)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_reset_and_step_are_deterministic(scenario):
    def rollout(seed):
        env = gym.make(GYM_IDS[scenario])
        obs, _ = env.reset(seed=seed)
        frames = [obs]
        rng = np.random.default_rng(0)
        for _ in range(15):
            obs, reward, term, trunc, info = env.step(env.action_space.sample() * 0 + rng.uniform(-1, 1, 2) * [0.6, 0.78])
            frames.append((obs, reward, info["path_length"]))
            if term or trunc:
                break
        return frames

    a, b = rollout(7), rollout(7)
    assert len(a) == len(b)
    for fa, fb in zip(a, b):
        np.testing.assert_equal(fa, fb)
    c = rollout(8)
    assert not np.array_equal(a[0]["pixels"]["costmap"], c[0]["pixels"]["costmap"])


def test_train_and_test_splits_differ():
    train = gym.make(GYM_IDS["static"], split="train").unwrapped
    test = gym.make(GYM_IDS["static"], split="test").unwrapped
    train.reset(seed=3)
    test.reset(seed=3)
    assert not np.allclose(train.episode.start, test.episode.start)


def test_driving_straight_at_a_wall_collides_at_the_expected_step():
    # Front bumper at x = 5.55; wall face at x = 7.9: 2.35 m at 0.24 m per step -> step 10.
    wall = Rect(8.0, 8.0, 0.2, 6.0)
    env, _, _ = layout_env([wall], (5.05, 8.0, 0.0), (2.0, 2.0))
    for step in range(1, 20):
        _, reward, term, trunc, info = env.step(np.array([0.6, 0.0]))
        if term:
            break
    assert step == 10 and info["is_collision"] and not info["is_success"]
    # Sub-stepping stops the robot at the first colliding sub-step, not beyond it.
    assert env.robot.pose[0] + 0.5 <= 7.9 + 0.06 + 1e-9
    assert reward < -400


def test_one_substep_is_the_original_euler_step_and_more_substeps_refine_it():
    from lerobot_env_ldp.sim.robot import bicycle_step

    poses = {}
    for substeps in (1, 4):
        env, _, _ = layout_env([], (8.0, 8.0, 0.3), (2.0, 2.0), n_substeps=substeps)
        env.step(np.array([0.6, 0.5]))
        poses[substeps] = env.robot.pose
    np.testing.assert_allclose(poses[1], bicycle_step(np.array([8.0, 8.0, 0.3]), 0.6, 0.5, 0.4, 1.0))
    assert not np.allclose(poses[1], poses[4])
    assert np.hypot(*(poses[1][:2] - poses[4][:2])) < 0.02


def test_goal_just_ahead_gives_success_and_the_arrival_reward():
    env, _, _ = layout_env([], (8.0, 8.0, 0.0), (8.5, 8.0))
    _, reward, term, trunc, info = env.step(np.array([0.6, 0.0]))
    assert term and not trunc and info["is_success"]
    assert reward == pytest.approx(500 + 200 * 0.24 - 5)
    assert info["elapsed_time"] == pytest.approx(0.4)
    assert info["path_length"] == pytest.approx(0.24)


def test_standing_still_until_the_limit_is_stuck():
    env = gym.make(GYM_IDS["static"])
    env.reset(seed=1)
    for step in range(1, 300):
        _, reward, term, trunc, info = env.step(np.zeros(2))
        if term or trunc:
            break
    assert step == 200 and trunc and not term
    assert info["is_stuck"] and not info["is_success"] and not info["is_collision"]
    assert info["elapsed_time"] == pytest.approx(80.0)
    assert reward == pytest.approx(-5.0)


def test_reward_of_hand_made_transitions():
    env, _, _ = layout_env([], (8.0, 8.0, 0.0), (12.0, 8.0))
    _, reward, *_ = env.step(np.array([-0.3, 0.0]))  # backing away from the goal
    assert reward == pytest.approx(200 * -0.12 - 5 - 10)
    _, reward, *_ = env.step(np.array([0.6, 0.0]))
    assert reward == pytest.approx(200 * 0.24 - 5)
    custom = LDPNavEnv("static", reward={"progress_gain": 100.0, "step_penalty": 1.0})
    custom.reset(options={"layout": {"obstacles": [], "start": (8.0, 8.0, 0.0), "goal": (12.0, 8.0)}})
    _, reward, *_ = custom.step(np.array([0.6, 0.0]))
    assert reward == pytest.approx(100 * 0.24 - 1)


def test_a_box_lights_the_expected_costmap_pixels_and_hides_what_is_behind():
    # Box whose front face is 2.75 m ahead, spanning y in [-0.5, 0.5].
    box = Rect(11.0, 8.0, 0.5, 1.0)
    _, obs, _ = layout_env([box], (8.0, 8.0, 0.0), (2.0, 2.0))
    levels = obs["pixels"]["costmap"][..., 0]
    assert obs["pixels"]["costmap"].shape == (84, 84, 3) and obs["pixels"]["costmap"].dtype == np.uint8
    assert (obs["pixels"]["costmap"] == levels[..., None]).all()  # the level in all channels
    row = int(np.floor(42 - 2.75 / RES))  # 22
    assert (levels[row, 39:45] == OBSTACLE).all()
    assert (levels[row + 2, 39:45] == FREE).all()  # between robot and box
    assert (levels[:row - 1, 40:44] == UNKNOWN).all()  # occluded behind the box
    assert levels[row, 25] == FREE and levels[10, 20] == FREE  # beside it, seen
    assert (levels[40:44, 40:44] == ROBOT).all()
    assert set(np.unique(levels)) <= {OBSTACLE, ROBOT, UNKNOWN, FREE}


def test_costmap_is_heading_up_and_left_is_left():
    box = Rect(8.0, 11.0, 1.0, 0.5)  # 3 m to the robot's left when it faces +x
    _, obs, _ = layout_env([box], (8.0, 8.0, 0.0), (2.0, 2.0))
    levels = obs["pixels"]["costmap"][..., 0]
    assert (levels[40:44, : 42 - 18] == OBSTACLE).any()  # left half of the image
    assert not (levels[40:44, 42:] == OBSTACLE).any()
    _, obs, _ = layout_env([box], (8.0, 8.0, np.pi / 2), (2.0, 2.0))  # now facing the box
    levels = obs["pixels"]["costmap"][..., 0]
    assert (levels[:42, 40:44] == OBSTACLE).any()


@pytest.mark.parametrize("scenario", ["static", "maze"])
def test_global_path_keeps_the_inflation_margin(scenario):
    env = gym.make(GYM_IDS[scenario]).unwrapped
    for seed in range(5):
        env.reset(seed=seed)
        path = env._path_world
        assert path is not None and path.shape == (100, 2)
        clearance = env.episode.world.clearance(path)
        # String pulling and the 0.1 m grid cost at most one cell of the 0.5 m margin.
        assert clearance.min() >= env.params.inflation - env.params.grid_resolution * 1.5
        np.testing.assert_allclose(path[-1], env.episode.goal)
        obs, info = env.reset(seed=seed)
        kept = obs["environment_state"].reshape(4, 2)
        np.testing.assert_allclose(kept, info["global_path"][[20, 40, 60, 80]], atol=1e-5)


def test_no_path_repeats_the_goal():
    # The goal is sealed inside a box of walls: A* finds no path.
    walls = [Rect(12, 10.5, 3, 0.2), Rect(12, 5.5, 3, 0.2), Rect(10.5, 8, 0.2, 5), Rect(13.5, 8, 0.2, 5)]
    _, obs, _ = layout_env(walls, (4.0, 8.0, 0.0), (12.0, 8.0))
    kept = obs["environment_state"].reshape(4, 2)
    np.testing.assert_allclose(kept, np.repeat(obs["agent_pos"][None, :2], 4, axis=0))


def test_episode_info_carries_the_metrics():
    env = gym.make(GYM_IDS["dynamic"])
    _, info = env.reset(seed=2)
    for key in ("is_success", "is_collision", "is_stuck", "elapsed_time", "path_length", "shortest_path_length"):
        assert key in info
    ep = env.unwrapped.episode
    straight = np.hypot(*(ep.goal - ep.start[:2]))
    assert straight - 1e-6 <= info["shortest_path_length"] <= 2.5 * straight


@pytest.mark.parametrize(
    "scenario, n_static, n_peds",
    [("static", 4 + 28, 0), ("dynamic", 4, 4), ("maze", 4 + 6 + 6, 0), ("zigzag", 4 + 2 + 8, 2)],
)
def test_scenarios_match_the_original_layouts(scenario, n_static, n_peds):
    env = gym.make(GYM_IDS[scenario]).unwrapped
    p = env.params
    for seed in range(3):
        env.reset(seed=seed)
        ep = env.episode
        assert len(ep.world.obstacles) == n_static and len(ep.pedestrians) == n_peds
        assert ep.world.clearance(ep.start[:2]) >= p.spawn_clearance
        assert ep.world.clearance(ep.goal) >= p.spawn_clearance
        assert not env.robot.in_collision()


def test_render_is_rgb_at_the_control_rate():
    env = gym.make(GYM_IDS["dynamic"], render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.array([0.5, 0.2]))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert env.unwrapped.metadata["render_fps"] == pytest.approx(2.5)
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 5


@pytest.mark.parametrize("vector_cls", [gym.vector.SyncVectorEnv, gym.vector.AsyncVectorEnv])
def test_vector_envs(vector_cls):
    vec = vector_cls([lambda: gym.make(GYM_IDS["maze"]) for _ in range(2)])
    try:
        obs, info = vec.reset(seed=[4, 5])
        assert obs["pixels"]["costmap"].shape == (2, 84, 84, 3)
        assert obs["agent_pos"].shape == (2, 5) and obs["environment_state"].shape == (2, 8)
        single = gym.make(GYM_IDS["maze"])
        ref, _ = single.reset(seed=5)
        np.testing.assert_array_equal(obs["agent_pos"][1], ref["agent_pos"])
        obs, reward, term, trunc, info = vec.step(np.array([[0.3, 0.0], [0.3, 0.1]], dtype=np.float32))
        assert reward.shape == (2,) and "is_success" in info
    finally:
        vec.close()


def test_bad_actions_raise_or_are_clipped():
    env, _, _ = layout_env([], (8.0, 8.0, 0.0), (12.0, 12.0))
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(np.array([0.1, np.inf]))
    with pytest.raises(ValueError, match=r"shape \(2,\).*\(3,\)"):
        env.step(np.zeros(3))
    obs, *_ = env.step(np.array([5.0, -3.0]))  # clipped to the limits
    assert obs["agent_pos"][3] == pytest.approx(0.6) and obs["agent_pos"][4] == pytest.approx(-0.785)


def test_bad_configuration_lists_the_valid_choices():
    with pytest.raises(ValueError, match="unknown scenario 'forest'.*static.*zigzag"):
        LDPNavEnv("forest")
    with pytest.raises(ValueError, match="unknown split"):
        LDPNavEnv("static", split="val")
    with pytest.raises(ValueError, match="unknown simulator option.*'n_lasers'.*valid options:.*n_beams"):
        LDPNavEnv("static", n_lasers=10)
    with pytest.raises(ValueError, match="n_beams"):
        LDPNavEnv("static", n_beams=0)
    with pytest.raises(ValueError, match=r"invalid simulator option value\(s\) in \{'max_steps': 'long'\}"):
        LDPNavEnv("static", max_steps="long")
    with pytest.raises(ValueError, match="invalid simulator option value.*'reward'"):
        LDPNavEnv("static", reward={"bonus": 1.0})
    env = LDPNavEnv("static")
    with pytest.raises(ValueError, match="unknown reset option.*'episode'.*episode_index"):
        env.reset(options={"episode": 3})
    with pytest.raises(RuntimeError, match="reset"):
        LDPNavEnv("static").step(np.zeros(2))


def test_original_settings_are_reachable():
    env = LDPNavEnv("dynamic", n_beams=2000, blind_pedestrians=True, replan_every=5, n_substeps=1, ped_neighbor_dist=0.5)
    obs, _ = env.reset(seed=0)
    assert env.sensor.n_beams == 2000 and env.crowd.blind
    start = env.crowd.sim.get_agent_position(env.crowd.robot_agent).to_tuple()
    for _ in range(3):
        env.step(np.array([0.6, 0.0]))
    # Blind pedestrians: ORCA still sees the robot where it started.
    assert env.crowd.sim.get_agent_position(env.crowd.robot_agent).to_tuple() == pytest.approx(start)
    assert SimParams().dt == 0.4 and SimParams().max_steps == 200


@pytest.mark.parametrize("scenario", ["static", "maze"])
@pytest.mark.parametrize("resolution, offset", [(0.1, 0.5), (0.05, 0.0)])
def test_clearance_grid_equals_the_capped_clearance(scenario, resolution, offset):
    env = gym.make(GYM_IDS[scenario]).unwrapped
    env.reset(seed=2)
    world = env.episode.world
    n = int(round(world.size / resolution)) + (1 if offset == 0 else 0)
    c = (np.arange(n) + offset) * resolution
    points = np.stack(np.meshgrid(c, c, indexing="ij"), axis=-1)
    np.testing.assert_array_equal(world.clearance_grid(resolution, offset, 1.0), np.minimum(world.clearance(points), 1.0))


def test_the_max_steps_option_sets_the_episode_limit():
    """gym.make(id, max_steps=N) ends an episode at step N, above the default 200 too, and the
    env reports N where LeRobot's rollout reads its limit."""
    env = gym.make("lerobot_env_ldp/Static-v0", max_steps=230)
    assert env.get_wrapper_attr("_max_episode_steps") == 230
    env.reset(seed=0)
    for step in range(1, 231):
        _, _, terminated, truncated, _ = env.step(np.zeros(2, dtype=np.float32))  # stands still
        if terminated or truncated:
            break
    assert (step, terminated, truncated) == (230, False, True)
