"""The one observation builder shared by the env, the dataset recorder and the benchmark.

Keys and layout (DESIGN.md):
    pixels.costmap     uint8 (84, 84, 3)   egocentric costmap (see sim/sensors.py)
    agent_pos          float32 (5,)        STATE_NAMES
    environment_state  float32 (8,)        PATH_NAMES: global path points 20, 40, 60, 80
All positions are in the robot frame (x forward, y left), metres; angles in radians.
"""

from __future__ import annotations

import math

import numpy as np

STATE_NAMES = ("goal_x", "goal_y", "goal_bearing", "speed", "steering")
GOAL_DIM = 3  # goal_x, goal_y, goal_bearing: the original's 3-d goal vector


def path_names(keep: tuple[int, ...]) -> tuple[str, ...]:
    return tuple(f"path{k}_{axis}" for k in keep for axis in ("x", "y"))


def to_robot_frame(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    d = np.asarray(points, dtype=np.float64) - pose[:2]
    return np.stack([d[..., 0] * c + d[..., 1] * s, -d[..., 0] * s + d[..., 1] * c], axis=-1)


def agent_state(pose: np.ndarray, goal: np.ndarray, speed: float, steering: float) -> np.ndarray:
    g = to_robot_frame(goal, pose)
    return np.array([g[0], g[1], math.atan2(g[1], g[0]), speed, steering], dtype=np.float32)


def path_state(path_robot: np.ndarray | None, goal_robot: np.ndarray, keep: tuple[int, ...]) -> np.ndarray:
    """Kept points of the 100-point path, or the goal repeated when there is no path."""
    if path_robot is None:
        pts = np.repeat(goal_robot[None, :2], len(keep), axis=0)
    else:
        pts = path_robot[list(keep)]
    return pts.astype(np.float32).reshape(-1)


def build_observation(costmap: np.ndarray, state: np.ndarray, path: np.ndarray) -> dict:
    return {"pixels": {"costmap": costmap}, "agent_pos": state, "environment_state": path}
