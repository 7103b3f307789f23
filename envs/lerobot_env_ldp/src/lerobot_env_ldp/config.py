"""The LeRobot env plugin: `--env.type=ldp --env.task=static|dynamic|maze|zigzag`.

features / features_map give exactly the dataset keys of the LDP dataset:
    pixels.costmap -> observation.images.costmap, agent_pos -> observation.state,
    environment_state -> observation.environment_state, action -> action.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

from .observation import STATE_NAMES
from .sim.params import SimParams
from .sim.scenarios import SCENARIOS, check_scenario, check_split

COSTMAP_KEY = f"{OBS_IMAGES}.costmap"


_P = SimParams()


@EnvConfig.register_subclass("ldp")
@dataclass
class LDPEnvConfig(EnvConfig):
    task: str | None = "static"  # one of SCENARIOS
    fps: float = 1.0 / _P.dt  # 2.5 Hz: one action per 0.4 s step
    episode_length: int = _P.max_steps
    split: str = "test"
    n_beams: int = _P.n_beams
    blind_pedestrians: bool = _P.blind_pedestrians
    replan_every: int = _P.replan_every
    n_substeps: int = _P.n_substeps
    render_mode: str = "rgb_array"
    features: dict[str, PolicyFeature] = field(
        default_factory=lambda: {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(2,)),
            "costmap": PolicyFeature(type=FeatureType.VISUAL, shape=(_P.costmap_size, _P.costmap_size, 3)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(len(STATE_NAMES),)),
            "environment_state": PolicyFeature(type=FeatureType.ENV, shape=(2 * len(_P.path_keep),)),
        }
    )
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            ACTION: ACTION,
            "costmap": COSTMAP_KEY,
            "agent_pos": OBS_STATE,
            "environment_state": OBS_ENV_STATE,
        }
    )

    def __post_init__(self):
        check_scenario(self.task)
        check_split(self.split)
        SimParams.from_options(**self._sim_options())  # validates the values

    def _sim_options(self) -> dict:
        return {
            "n_beams": self.n_beams,
            "blind_pedestrians": self.blind_pedestrians,
            "replan_every": self.replan_every,
            "n_substeps": self.n_substeps,
            "max_steps": self.episode_length,
        }

    @property
    def package_name(self) -> str:
        return "lerobot_env_ldp"

    @property
    def gym_id(self) -> str:
        return f"lerobot_env_ldp/{check_scenario(self.task).capitalize()}-v0"

    @property
    def gym_kwargs(self) -> dict:
        return {
            "split": self.split,
            "render_mode": self.render_mode,
            "max_episode_steps": self.episode_length,
            **self._sim_options(),
        }


__all__ = ["COSTMAP_KEY", "LDPEnvConfig", "SCENARIOS"]
