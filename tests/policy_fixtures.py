"""Test fixtures of the LDP policy: a small LDP dataset rolled out in the env, and feature specs.

`build_ldp_dataset` writes a LeRobotDataset v3 at fps 2.5 with the LDP keys (costmap as a lossless
RGB uint8 image, state, environment_state, action), from a few short episodes driven by a simple
goal-seeking controller. It is small so that tests build it in seconds.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

FPS = 2.5
COSTMAP_KEY = "observation.images.costmap"
STATE_KEY = "observation.state"
PATH_KEY = "observation.environment_state"


def ldp_features(costmap_size: int = 84) -> dict:
    from lerobot_env_ldp import STATE_NAMES

    path_names = [f"path{k}_{a}" for k in (20, 40, 60, 80) for a in ("x", "y")]
    return {
        COSTMAP_KEY: {
            "dtype": "image",
            "shape": (costmap_size, costmap_size, 3),
            "names": ["height", "width", "channels"],
        },
        STATE_KEY: {"dtype": "float32", "shape": (len(STATE_NAMES),), "names": list(STATE_NAMES)},
        PATH_KEY: {"dtype": "float32", "shape": (len(path_names),), "names": path_names},
        "action": {"dtype": "float32", "shape": (2,), "names": ["speed", "steering"]},
    }


def simple_action(state: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Steer towards the goal bearing at a moderate speed, with a little noise (within the limits)."""
    bearing = float(state[2])
    steer = float(np.clip(1.2 * bearing + 0.05 * rng.standard_normal(), -0.785, 0.785))
    speed = float(np.clip(0.45 * math.cos(min(abs(bearing), math.pi / 2)) + 0.1, -0.6, 0.6))
    return np.array([speed, steer], dtype=np.float32)


def policy_features_for_env():
    """PolicyFeature dicts (inputs, outputs) with the env's shapes, for building policies directly."""
    from lerobot.configs import FeatureType, PolicyFeature

    inputs = {
        COSTMAP_KEY: PolicyFeature(type=FeatureType.VISUAL, shape=(3, 84, 84)),
        STATE_KEY: PolicyFeature(type=FeatureType.STATE, shape=(5,)),
        PATH_KEY: PolicyFeature(type=FeatureType.ENV, shape=(8,)),
    }
    outputs = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(2,))}
    return inputs, outputs


def build_ldp_dataset(
    root: Path,
    repo_id: str = "local/ldp_policy_test",
    n_episodes: int = 3,
    steps: int = 14,
    scenario: str = "static",
    seed: int = 0,
):
    """Roll out `n_episodes` episodes of at most `steps` steps and write them as a LeRobotDataset.

    Returns the LeRobotDataset (root must not exist yet: LeRobotDataset.create refuses it).
    """
    from lerobot.datasets import LeRobotDataset
    from lerobot_env_ldp import LDPNavEnv

    rng = np.random.default_rng(seed)
    ds = LeRobotDataset.create(repo_id=repo_id, fps=FPS, features=ldp_features(), root=root, use_videos=False)
    env = LDPNavEnv(scenario=scenario, split="train", max_steps=steps)
    task = f"navigate to the goal ({scenario} scenario)"
    for ep in range(n_episodes):
        obs, _ = env.reset(seed=seed + ep)
        for _ in range(steps):
            action = simple_action(obs["agent_pos"], rng)
            ds.add_frame(
                {
                    COSTMAP_KEY: obs["pixels"]["costmap"],
                    STATE_KEY: obs["agent_pos"].astype(np.float32),
                    PATH_KEY: obs["environment_state"].astype(np.float32),
                    "action": action,
                    "task": task,
                }
            )
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
        ds.save_episode()
    env.close()
    ds.finalize()
    return ds


def build_ldp_dataset_in_subprocess(root: Path, env: dict[str, str], timeout: int = 180, **kwargs) -> None:
    """build_ldp_dataset in a fresh interpreter, so that HF_HOME (read by `datasets` at import)
    really is the caller's one and no cache lands in the user's home."""
    import json
    import subprocess
    import sys

    code = (
        "import json, sys; from pathlib import Path; sys.path.insert(0, sys.argv[1]);"
        "from policy_fixtures import build_ldp_dataset;"
        "build_ldp_dataset(Path(sys.argv[2]), **json.loads(sys.argv[3]))"
    )
    args = [sys.executable, "-c", code, str(Path(__file__).parent), str(root), json.dumps(kwargs)]
    proc = subprocess.run(args, env=env, capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"building the test dataset failed ({proc.returncode}):\n{proc.stderr[-4000:]}")
