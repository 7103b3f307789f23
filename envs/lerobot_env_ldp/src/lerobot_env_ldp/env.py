"""The gymnasium env: an Ackermann robot with a 360-degree laser navigating to a goal.

Action: float (2,) = (speed v in m/s, steering angle delta in rad). Values beyond the limits
(|v| <= 0.6, |delta| <= 0.785 by default) are clipped to them; NaN/inf or a wrong shape
raise ValueError. One step lasts dt = 0.4 s.

reset(seed=k) plays episode k of the env's split (the seed is the episode index), so a
seed always gives the same episode; options={"episode_index": k} does the same explicitly.
options={"layout": {"obstacles": [...], "start": (x, y, yaw), "goal": (x, y),
"pedestrians": [...], "walled": bool}} plays a hand-made layout (see sim/scenarios.py).
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass
from fractions import Fraction

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .observation import STATE_NAMES, agent_state, build_observation, path_names, path_state, to_robot_frame
from .render import render_frame
from .sim.params import SimParams
from .sim.pedestrians import Crowd
from .sim.planning import resample
from .sim.robot import Robot, bicycle_step
from .sim.scenarios import check_scenario, check_split, custom_episode, make_episode
from .sim.sensors import CostmapSensor, bumper_gaps
from .sim.world import World

class FrameRate(np.float64):
    """A float frame rate (a numpy float, as gymnasium's checker asks) that video writers
    taking a Fraction (PyAV, through LeRobot's eval videos) also accept: 2.5 Hz is not an int."""

    @property
    def numerator(self) -> int:
        return Fraction(float(self)).limit_denominator(1000).numerator

    @property
    def denominator(self) -> int:
        return Fraction(float(self)).limit_denominator(1000).denominator


RESET_OPTIONS = ("episode_index", "layout")
# Options that wrappers of other libraries pass through and that mean nothing here.
FOREIGN_RESET_OPTIONS = ("lerobot_new_rollout",)


class LDPNavEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 2.5}

    def __init__(self, scenario: str = "static", split: str = "test", render_mode: str | None = None, **options):
        self.scenario = check_scenario(scenario)
        self.split = check_split(split)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unknown render_mode {render_mode!r}; valid: [None, 'rgb_array']")
        self.render_mode = render_mode
        self.params = p = SimParams.from_options(**options)
        # The env truncates at p.max_steps itself (no TimeLimit in the registration, so that
        # gym.make(id, max_steps=N) means N); LeRobot's rollout reads the limit from here.
        self._max_episode_steps = p.max_steps
        self.metadata = {**self.metadata, "render_fps": FrameRate(1.0 / p.dt)}
        self.task = self.task_description = f"navigate to the goal ({scenario} scenario)"
        self.sensor = CostmapSensor(p.n_beams, p.laser_range, p.costmap_size, p.costmap_extent, p.robot_length, p.robot_width)
        self.state_names = STATE_NAMES
        self.path_names = path_names(p.path_keep)
        n = p.costmap_size
        big = np.float32(np.finfo(np.float32).max)
        self.observation_space = spaces.Dict(
            {
                "pixels": spaces.Dict({"costmap": spaces.Box(0, 255, (n, n, 3), np.uint8)}),
                "agent_pos": spaces.Box(-big, big, (len(STATE_NAMES),), np.float32),
                "environment_state": spaces.Box(-big, big, (len(self.path_names),), np.float32),
            }
        )
        lim = np.array([p.max_speed, p.max_steering], dtype=np.float32)
        self.action_space = spaces.Box(-lim, lim, dtype=np.float32)
        self.episode = None
        self.last_step_timings: dict[str, float] = {}

    # ------------------------------------------------------------------ episode
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(RESET_OPTIONS) - set(FOREIGN_RESET_OPTIONS))
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; valid options: {list(RESET_OPTIONS)}")
        if "episode_index" in options:
            index = int(options["episode_index"])
        elif seed is not None:
            index = int(seed)
        else:
            index = int(self.np_random.integers(0, 2**31 - 1))
        p = self.params
        if "layout" in options:
            ep = custom_episode(p, **options["layout"])
        else:
            ep = make_episode(self.scenario, self.split, index, p)
        self.episode = ep
        self.robot = Robot(ep.world.space, p.robot_length, p.robot_width)
        self.robot.set_pose(ep.start)
        self.crowd = Crowd(
            ep.pedestrians, ep.world.obstacles, ep.world.space, ep.start,
            robot_radius=math.hypot(p.robot_length, p.robot_width) / 2 + p.ped_robot_clearance, robot_max_speed=p.max_speed,
            dt=p.dt, radius=p.ped_radius, max_speed=p.ped_max_speed, neighbor_dist=p.ped_neighbor_dist,
            max_neighbors=p.ped_max_neighbors, time_horizon=p.ped_time_horizon,
            time_horizon_obst=p.ped_time_horizon_obst, goal_radius=p.ped_goal_radius, blind=p.blind_pedestrians,
        )
        self.speed = self.steering = 0.0
        self.steps = 0
        self.travelled = 0.0
        self.goal_distance = float(np.hypot(*(ep.goal - ep.start[:2])))
        self.outcome = None
        self.trails = [deque([tuple(q)], maxlen=8) for q in self.crowd.positions]
        self.trajectory = [ep.start[:2].copy()]
        self._path_world = None
        self._since_replan = 0
        obs = self._observe()
        return obs, self._info()

    def step(self, action):
        if self.episode is None:
            raise RuntimeError("call reset() before step()")
        if self.outcome is not None:
            raise RuntimeError(f"the episode has ended ({self.outcome}); call reset()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,) = (speed m/s, steering rad), got shape {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"action must be finite, got {a.tolist()} (NaN or inf)")
        p = self.params
        v = min(max(float(a[0]), -p.max_speed), p.max_speed)
        steer = min(max(float(a[1]), -p.max_steering), p.max_steering)
        t0 = time.perf_counter()
        collided = self._drive(v, steer)
        t1 = time.perf_counter()
        heading = self.robot.pose[2]
        self.crowd.step(self.robot.pose, np.array([v * math.cos(heading), v * math.sin(heading)]))
        collided = collided or (self.crowd.n > 0 and self.robot.in_collision())
        for trail, q in zip(self.trails, self.crowd.positions):
            trail.append(tuple(q))
        t2 = time.perf_counter()
        self.speed, self.steering = v, steer
        self.steps += 1
        self.trajectory.append(self.robot.pose[:2].copy())
        obs = self._observe(timings=(t0, t1, t2))

        prev_distance = self.goal_distance
        self.goal_distance = float(np.hypot(*(self.episode.goal - self.robot.pose[:2])))
        success = not collided and self.goal_distance <= p.goal_tolerance
        r = p.reward
        reward = r.progress_gain * (prev_distance - self.goal_distance) - r.step_penalty
        if v < 0:
            reward += r.reverse
        if success:
            reward += r.arrival
        if collided:
            reward += r.collision
        terminated = success or collided
        truncated = not terminated and self.steps >= p.max_steps
        if terminated or truncated:
            self.outcome = "success" if success else "collision" if collided else "stuck"
        return obs, float(reward), terminated, truncated, self._info()

    def _drive(self, v: float, steer: float) -> bool:
        """Integrate the control period in sub-steps; stop at the first colliding pose."""
        p = self.params
        h = p.dt / p.n_substeps
        pose = self.robot.pose
        for _ in range(p.n_substeps):
            pose = bicycle_step(pose, v, steer, h, p.wheelbase)
            self.robot.set_pose(pose)
            self.travelled += abs(v) * h
            inside = 0 <= pose[0] <= p.world_size and 0 <= pose[1] <= p.world_size
            if not inside or self.robot.in_collision():
                return True
        return False

    # --------------------------------------------------------------- observation
    def _observe(self, timings=None) -> dict:
        p = self.params
        ep = self.episode
        t_sense = time.perf_counter()
        circles = np.concatenate([ep.world.circles, self.crowd.circles]) if self.crowd.n else ep.world.circles
        ranges = self.sensor.scan(self.robot.pose, ep.world.segments, circles)
        costmap = self.sensor.costmap(ranges)
        t_plan = time.perf_counter()
        if self._path_world is None or self._since_replan >= p.replan_every:
            ep.planner.update_pedestrians(self.crowd.positions)
            path = ep.planner.plan(self.robot.pose[:2], ep.goal)
            self._path_world = None if path is None else resample(path, p.path_points)
            self._since_replan = 0
        self._since_replan += 1
        pose = self.robot.pose
        self.path_robot = None if self._path_world is None else to_robot_frame(self._path_world, pose)
        state = agent_state(pose, ep.goal, self.speed, self.steering)
        env_state = path_state(self.path_robot, state[:2], p.path_keep)
        t_end = time.perf_counter()
        if timings is not None:
            t0, t1, t2 = timings
            self.last_step_timings = {
                "physics": t1 - t0,
                "pedestrians": t2 - t1,
                "costmap": t_plan - t_sense,
                "global_path": t_end - t_plan,
                "total": t_end - t0,
            }
        self.last_ranges = ranges
        return build_observation(costmap, state, env_state)

    def _dense_path(self) -> np.ndarray:
        if self.path_robot is not None:
            return self.path_robot
        goal = to_robot_frame(self.episode.goal, self.robot.pose)
        return np.repeat(goal[None], self.params.path_points, axis=0)

    def _info(self) -> dict:
        ep = self.episode
        return {
            "is_success": self.outcome == "success",
            "is_collision": self.outcome == "collision",
            "is_stuck": self.outcome == "stuck",
            "elapsed_time": self.steps * self.params.dt,
            "path_length": self.travelled,
            "shortest_path_length": ep.shortest_path_length,
            "episode_index": ep.index,
            # The full 100-point global path in the robot frame (the goal repeated if none).
            "global_path": self._dense_path().astype(np.float32),
        }

    # ------------------------------------------------------------------- render
    def render(self):
        if self.episode is None:
            raise RuntimeError("call reset() before render()")
        return render_frame(self)

    def bumper_gaps(self) -> tuple[float, float]:
        """(behind, ahead) metres from the rear / front bumper to the nearest hit of the last scan
        inside the footprint's swath (sim.sensors.bumper_gaps), capped at sim.sensors.GAP_CAP."""
        if self.episode is None:
            raise RuntimeError("call reset() before bumper_gaps()")
        return bumper_gaps(self.last_ranges, self.params.robot_length, self.params.robot_width)

    def privileged(self) -> "PrivilegedState":
        """Ground truth for experts (never a policy input): the true geometry and the
        pedestrians' states, in the world frame."""
        return PrivilegedState(
            pose=self.robot.pose.copy(),
            speed=self.speed,
            steering=self.steering,
            goal=self.episode.goal.copy(),
            world=self.episode.world,
            ped_positions=self.crowd.positions.copy(),
            ped_velocities=self.crowd.velocities.copy(),
            ped_radius=self.params.ped_radius,
            global_path=None if self._path_world is None else self._path_world.copy(),
            params=self.params,
        )


@dataclass(frozen=True)
class PrivilegedState:
    pose: np.ndarray  # (x, y, yaw)
    speed: float
    steering: float
    goal: np.ndarray  # (x, y)
    world: World  # static obstacles: .obstacles, .segments, .circles, .clearance(points)
    ped_positions: np.ndarray  # (n, 2)
    ped_velocities: np.ndarray  # (n, 2)
    ped_radius: float
    global_path: np.ndarray | None  # (100, 2) A* path resampled, world frame
    params: SimParams
