"""Roll a controller out over fixed test episodes and collect the paper's metrics.

A controller is anything with `reset()` and `act(observation, info) -> action`: the
reference pure pursuit, an expert, or a LeRobot policy wrapped by the benchmark.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from lerobot_env_ldp import GYM_IDS

from .metrics import EpisodeResult, outcome_of


@dataclass
class Rollout:
    result: EpisodeResult
    frames: list[np.ndarray] | None


def run_episode(env: gym.Env, controller, scenario: str, seed: int, record: bool = False) -> Rollout:
    obs, info = env.reset(seed=seed)
    controller.reset()
    frames = [env.render()] if record else None
    while True:
        obs, _, term, trunc, info = env.step(controller.act(obs, info))
        if record:
            frames.append(env.render())
        if term or trunc:
            break
    result = EpisodeResult(
        scenario=scenario,
        seed=seed,
        outcome=outcome_of(info),
        time=float(info["elapsed_time"]),
        path_length=float(info["path_length"]),
        shortest_path_length=float(info["shortest_path_length"]),
    )
    return Rollout(result, frames)


def run_episodes(scenario: str, seeds, controller, split: str = "test", record_seeds=(), progress=None) -> list[Rollout]:
    env = gym.make(GYM_IDS[scenario], split=split, render_mode="rgb_array")
    out = []
    for seed in seeds:
        out.append(run_episode(env, controller, scenario, int(seed), record=seed in record_seeds))
        if progress is not None:
            progress.update(1)
    env.close()
    return out
