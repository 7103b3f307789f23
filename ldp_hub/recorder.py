"""Play one expert episode and keep exactly what the env returned, frame by frame.

The recorder never builds an observation itself: it stores the env's own observation
(lerobot_env_ldp/observation.py), so the dataset and the env cannot disagree. Frame t holds
the observation before step t, the action taken, and next.reward / next.done / next.success
of that step (LeRobot's convention), so an episode of n steps has n frames.

With a driver (a LeRobot checkpoint, see PolicyDriver) the driver's action is the one executed
and the expert's action in the same state is the one recorded: the relabelling step of DAgger
(Ross et al. 2011), which puts the states a trained policy reaches, with the expert's
correction in each, into the data. The executed action is the last action of the next frame's
observation.state.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

import lerobot_env_ldp  # noqa: F401  (registers the gym ids)
from lerobot_env_ldp import GYM_IDS, SimParams


OUTCOMES = ("success", "collision", "stuck")


@dataclass
class EpisodeRecord:
    scenario: str
    preference: str
    episode_index: int  # train-split episode index (the env seed)
    outcome: str
    elapsed_time: float
    path_length: float
    shortest_path_length: float
    frames: dict[str, np.ndarray] = field(default_factory=dict)  # None when not recorded

    @property
    def length(self) -> int:
        return int(round(self.elapsed_time / 0.4))

    @property
    def spl(self) -> float:
        ok = self.outcome == "success"
        return float(ok) * self.shortest_path_length / max(self.path_length, self.shortest_path_length, 1e-9)


def make_env(scenario: str, split: str = "train", render_mode: str | None = None, **sim_options) -> gym.Env:
    if scenario not in GYM_IDS:
        raise ValueError(f"unknown scenario {scenario!r}; valid scenarios: {sorted(GYM_IDS)}")
    return gym.make(GYM_IDS[scenario], split=split, render_mode=render_mode, disable_env_checker=True, **sim_options)


def check_sim_options(options: dict) -> None:
    """Refuse unknown or wrongly typed simulator options, naming the --sim_options flag that
    the benchmark and the generator share."""
    try:
        SimParams.from_options(**options)
    except ValueError as err:
        raise ValueError(f"--sim_options: {err}") from None


class PolicyDriver:
    """A LeRobot checkpoint (a benchmark policy spec: folder or Hub id, optional
    `@key=value;...` overrides) that drives one env, planned as the benchmark plans it."""

    def __init__(self, spec: str):
        import torch

        from .controllers import LeRobotController, make_controller

        # One thread, whatever the worker count: float sums in other thread counts round
        # differently, and an episode's actions (so its states) would depend on --workers.
        torch.set_num_threads(1)
        self.controller = make_controller(spec)
        if not isinstance(self.controller, LeRobotController):
            raise ValueError(f"a driver must be a LeRobot checkpoint folder or Hub id, got {spec!r}")

    def reset(self, seed: int) -> None:
        self.controller.policy.reset()
        if self.controller.streams:
            self.controller.start_episode(0, seed)  # LDP: sampling noise seeded by the episode

    def act(self, obs: dict, task: str) -> np.ndarray:
        batch = {"pixels": {"costmap": obs["pixels"]["costmap"][None]}, "agent_pos": obs["agent_pos"][None],
                 "environment_state": obs["environment_state"][None]}
        if self.controller.streams:
            return self.controller.act_slots([0], batch, [task])[0]
        from lerobot.envs.utils import preprocess_observation

        c = self.controller
        with c.torch.inference_mode():
            action = c.policy.select_action(c.pre({**preprocess_observation(batch), "task": [task]}))
        return c.post(action).cpu().numpy()[0]


def run_episode(env: gym.Env, expert, scenario: str, preference: str, episode_index: int,
                record: bool = True, driver: PolicyDriver | None = None,
                start: tuple | None = None) -> EpisodeRecord:
    """Play episode `episode_index` of the env's split with the expert (seeded by it), or with
    the driver executing while the expert's action is recorded. `start` is the (obs, info) of
    a reset to that episode the caller has just made; without it the env is reset here."""
    obs, info = start if start is not None else env.reset(seed=int(episode_index))
    base = env.unwrapped
    expert.reset(base.privileged(), seed=int(episode_index))
    if driver is not None:
        driver.reset(int(episode_index))
    costmaps, states, paths, actions, rewards, dones, successes = [], [], [], [], [], [], []
    while True:
        action = np.asarray(expert.act(obs, info, base.privileged()), dtype=np.float32)
        if record:
            costmaps.append(obs["pixels"]["costmap"])
            states.append(obs["agent_pos"])
            paths.append(obs["environment_state"])
            actions.append(action)
        if driver is not None:
            action = np.asarray(driver.act(obs, base.task_description), dtype=np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        if record:
            rewards.append(reward)
            dones.append(done)
            successes.append(bool(info["is_success"]))
        if done:
            break
    outcome = "success" if info["is_success"] else "collision" if info["is_collision"] else "stuck"
    frames = {}
    if record:
        frames = {
            "costmap": np.stack(costmaps).astype(np.uint8),
            "state": np.stack(states).astype(np.float32),
            "path": np.stack(paths).astype(np.float32),
            "action": np.stack(actions).astype(np.float32),
            "reward": np.asarray(rewards, dtype=np.float32),
            "done": np.asarray(dones, dtype=bool),
            "success": np.asarray(successes, dtype=bool),
        }
    return EpisodeRecord(scenario, preference, int(episode_index), outcome, float(info["elapsed_time"]),
                         float(info["path_length"]), float(info["shortest_path_length"]), frames)
