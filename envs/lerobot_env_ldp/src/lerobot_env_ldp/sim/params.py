"""Every constant of the simulator in one dataclass.

The defaults are the original LDP implementation's (see the package README); each departure
is a field whose docstring names the original setting, so that it stays reachable.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class RewardParams:
    """The paper's reward, eq. (1): r_goal + r_safe + r_shaping + r_back."""

    arrival: float = 500.0  # r_arr
    collision: float = -500.0  # r_col
    progress_gain: float = 200.0  # epsilon: per metre of progress toward the goal
    step_penalty: float = 5.0  # r_step, subtracted every step
    reverse: float = -10.0  # r_reverse, added when v < 0


@dataclass(frozen=True)
class SimParams:
    # World and timing.
    world_size: float = 16.0
    wall_thickness: float = 0.2
    dt: float = 0.4  # control period (s): one action per env step
    max_steps: int = 200  # 80 s; reaching it is "stuck" (truncation)
    n_substeps: int = 4
    """Kinematic sub-steps per control period; collision is checked after each. The
    original made one Euler step and checked only the final pose (n_substeps=1)."""

    # Robot (Ackermann / bicycle model, reference point at the centre of the footprint).
    robot_length: float = 1.0
    robot_width: float = 0.7
    wheelbase: float = 1.0
    max_speed: float = 0.6
    max_steering: float = 0.785
    goal_tolerance: float = 0.3

    # Laser and costmap.
    n_beams: int = 720
    """Beams of the 360-degree laser. The original used 2000; 720 already gives more than
    one beam per costmap pixel at the window's corner (see sensors.py)."""
    laser_range: float = 8.5  # covers the costmap window's corners (6 * sqrt(2) = 8.49 m)
    costmap_size: int = 84
    costmap_extent: float = 12.0  # metres covered by the egocentric window

    # Global path (A*).
    grid_resolution: float = 0.1
    inflation: float = 0.5
    path_points: int = 100
    path_keep: tuple[int, ...] = (20, 40, 60, 80)
    replan_every: int = 1  # steps between A* replans (original: every step)

    # Pedestrians (ORCA).
    ped_radius: float = 0.5
    ped_max_speed: float = 0.4
    ped_neighbor_dist: float = 3.0
    """ORCA neighbour distance. The original's 0.5 m is less than the sum of two radii, so
    its pedestrians never saw each other or the robot; 0.5 (with blind_pedestrians=True)
    reproduces it. 3.0 m lets them react."""
    ped_max_neighbors: int = 10
    ped_time_horizon: float = 5.0
    ped_time_horizon_obst: float = 5.0
    ped_goal_radius: float = 0.2
    ped_return_prob: float = 0.5  # chance that a pedestrian walks back to its start
    ped_robot_clearance: float = 0.3
    """Extra radius ORCA gives the robot beyond its footprint's circumcircle (0.61 m): the
    room pedestrians leave it. 0.0 with blind_pedestrians=True is the original."""
    blind_pedestrians: bool = False
    """True reproduces the original: ORCA sees the robot only at its initial pose."""

    # Spawning.
    spawn_clearance: float = 0.65
    """Free distance from start/goal to any obstacle surface. The original used about
    0.6 m; 0.65 m exceeds the footprint's half-diagonal (0.61 m) so any heading is free."""

    reward: RewardParams = field(default_factory=RewardParams)

    def __post_init__(self) -> None:
        checks = {
            "dt": self.dt > 0,
            "max_steps": self.max_steps > 0,
            "n_substeps": self.n_substeps >= 1,
            "n_beams": self.n_beams >= 8,
            "laser_range": self.laser_range > 0,
            "costmap_size": self.costmap_size >= 8,
            "replan_every": self.replan_every >= 1,
            "max_speed": self.max_speed > 0,
            "max_steering": 0 < self.max_steering < math.pi / 2,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"invalid simulator option {name}={getattr(self, name)!r}")
        if any(not 0 <= k < self.path_points for k in self.path_keep):
            raise ValueError(
                f"path_keep={self.path_keep!r} must index the {self.path_points}-point path"
            )

    @property
    def costmap_resolution(self) -> float:
        return self.costmap_extent / self.costmap_size

    @classmethod
    def option_names(cls) -> list[str]:
        return sorted(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_options(cls, **options) -> "SimParams":
        """Build from keyword options, naming any unknown one and listing the valid ones; a value
        of the wrong type (e.g. max_steps='long') is a ValueError too, naming the options."""
        valid = cls.option_names()
        unknown = sorted(set(options) - set(valid))
        if unknown:
            raise ValueError(f"unknown simulator option(s) {unknown}; valid options: {valid}")
        given = dict(options)
        try:
            if isinstance(options.get("reward"), dict):
                options["reward"] = RewardParams(**options["reward"])
            if "path_keep" in options:
                options["path_keep"] = tuple(options["path_keep"])
            return cls(**options)
        except TypeError as err:
            raise ValueError(f"invalid simulator option value(s) in {given}: {err}") from None
