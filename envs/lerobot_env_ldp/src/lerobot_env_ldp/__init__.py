"""LDP laser-navigation simulator: gymnasium ids and the LeRobot env plugin.

Importing the package registers one gymnasium id per scenario,
    lerobot_env_ldp/Static-v0, Dynamic-v0, Maze-v0, Zigzag-v0,
and, when LeRobot is installed, the LeRobot EnvConfig `ldp` (`--env.type=ldp`).
"""

from gymnasium.envs.registration import register, registry

from .env import LDPNavEnv
from .observation import GOAL_DIM, STATE_NAMES, build_observation
from .sim.params import RewardParams, SimParams
from .sim.scenarios import SCENARIOS, SPLITS

__version__ = "0.1.0"

GYM_IDS = {name: f"lerobot_env_ldp/{name.capitalize()}-v0" for name in SCENARIOS}

for _scenario, _gym_id in GYM_IDS.items():
    if _gym_id not in registry:
        register(
            id=_gym_id,
            entry_point="lerobot_env_ldp.env:LDPNavEnv",
            kwargs={"scenario": _scenario},
        )

try:  # the LeRobot plugin is optional: the simulator does not need lerobot
    from .config import LDPEnvConfig  # noqa: F401
except ImportError as _err:  # pragma: no cover - only without lerobot
    if "lerobot" not in str(_err):
        raise

__all__ = ["GOAL_DIM", "GYM_IDS", "LDPNavEnv", "RewardParams", "SCENARIOS", "SPLITS", "STATE_NAMES", "SimParams", "build_observation"]
