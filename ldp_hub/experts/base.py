"""The expert interface shared by every data-generating controller.

An expert drives one episode at a time: `reset(privileged, seed)` at the start of the
episode, then `act(obs, info, privileged)` once per 0.4 s step. `privileged` is the env's
`PrivilegedState` (true geometry, pedestrian states, the A* path), which a planner such as
MPPI uses; a learned expert (the paper's SAC, a later issue) reads `obs` (the dataset's
observation) and may ignore `privileged`. Experts must be deterministic given the seed.
"""

from __future__ import annotations

import abc

import numpy as np

PREFERENCES = ("local", "global")
GLOBAL_WAYPOINT = 20  # index into the 100-point A* path (the original's w = 20)
GLOBAL_SWITCH_DISTANCE = 4.0  # metres: closer than this, the global expert steers for the goal


def check_preference(name: str) -> str:
    if name not in PREFERENCES:
        raise ValueError(f"unknown preference {name!r}; valid preferences: {list(PREFERENCES)}")
    return name


def preference_target(preference: str, privileged, waypoint: int = GLOBAL_WAYPOINT,
                      switch_distance: float = GLOBAL_SWITCH_DISTANCE) -> np.ndarray:
    """The point (world frame) an expert of this preference steers for.

    local: the real goal. global: point `waypoint` of the 100-point A* path while the goal
    is farther than `switch_distance`, then the goal (also when no path exists). "Farther"
    is measured along the A* path (the distance left to drive), not in a straight line: an
    obstacle between the robot and a goal 3 m away would otherwise turn the global expert
    into the greedy one, exactly where the path matters."""
    goal = np.asarray(privileged.goal, dtype=np.float64)
    if check_preference(preference) == "local":
        return goal
    path = privileged.global_path
    if path is None:
        return goal
    remaining = float(np.hypot(*np.diff(path, axis=0).T).sum())
    if remaining > switch_distance:
        return np.asarray(path[waypoint], dtype=np.float64)
    return goal


class Expert(abc.ABC):
    """One controller of one preference. Subclasses implement reset and act."""

    name: str = "expert"

    def __init__(self, preference: str):
        self.preference = check_preference(preference)

    @abc.abstractmethod
    def reset(self, privileged, seed: int) -> None:
        """Start an episode; `seed` fixes every random choice of the expert."""

    @abc.abstractmethod
    def act(self, obs: dict, info: dict, privileged) -> np.ndarray:
        """float32 (2,) action = (speed m/s, steering rad) within the Ackermann limits."""
