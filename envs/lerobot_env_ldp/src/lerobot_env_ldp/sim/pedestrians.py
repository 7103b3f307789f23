"""Pedestrians driven by ORCA through pyrvo (RVO2 bindings), with the original parameters.

Each pedestrian walks to its goal and, when `returns`, back to its start, then stands. The
robot is an ORCA agent too: by default its position and velocity are written into the
simulator every step, so pedestrians react to it as it moves. With `blind=True` the robot is
left at its initial pose with zero velocity, which is what the original did. ORCA assumes
reciprocity: pedestrians take half the avoidance effort and expect the robot to take the
other half.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymunk
import pyrvo

from .world import CAT_PEDESTRIAN, Circle, Rect


@dataclass(frozen=True)
class PedestrianSpec:
    start: tuple[float, float]
    goal: tuple[float, float]
    returns: bool


class Crowd:
    def __init__(
        self,
        specs: list[PedestrianSpec],
        obstacles: list[Rect | Circle],
        space: pymunk.Space,
        robot_pose: np.ndarray,
        robot_radius: float,
        robot_max_speed: float,
        *,
        dt: float,
        radius: float,
        max_speed: float,
        neighbor_dist: float,
        max_neighbors: int,
        time_horizon: float,
        time_horizon_obst: float,
        goal_radius: float,
        blind: bool,
    ):
        self.specs = list(specs)
        self.n = len(self.specs)
        self.radius, self.max_speed, self.goal_radius = radius, max_speed, goal_radius
        self.blind = blind
        self.sim = pyrvo.RVOSimulator(
            dt, neighbor_dist, max_neighbors, time_horizon, time_horizon_obst, radius, max_speed
        )
        for spec in self.specs:
            self.sim.add_agent(tuple(spec.start))
        self._robot_start = (float(robot_pose[0]), float(robot_pose[1]))
        self.robot_agent = self.sim.add_agent(self._robot_start)
        self.sim.set_agent_radius(self.robot_agent, robot_radius)
        self.sim.set_agent_max_speed(self.robot_agent, robot_max_speed)
        for ob in obstacles:
            self.sim.add_obstacle([tuple(map(float, p)) for p in _polygon(ob)])
        if obstacles:
            self.sim.process_obstacles()
        self.targets = np.array([s.goal for s in self.specs], dtype=np.float64).reshape(-1, 2)
        self.leg = np.zeros(self.n, dtype=int)  # 0: to goal, 1: back to start, 2: done
        self.positions = np.array([s.start for s in self.specs], dtype=np.float64).reshape(-1, 2)
        self.velocities = np.zeros_like(self.positions)
        self.bodies = []
        for p in self.positions:
            body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            body.position = tuple(p)
            shape = pymunk.Circle(body, radius)
            shape.filter = pymunk.ShapeFilter(categories=CAT_PEDESTRIAN)
            space.add(body, shape)
            self.bodies.append(body)
        self.space = space

    def step(self, robot_pose: np.ndarray, robot_velocity: np.ndarray) -> None:
        if self.n == 0:
            return
        if not self.blind:
            self.sim.set_agent_position(self.robot_agent, (float(robot_pose[0]), float(robot_pose[1])))
            self.sim.set_agent_velocity(
                self.robot_agent, (float(robot_velocity[0]), float(robot_velocity[1]))
            )
            self.sim.set_agent_pref_velocity(
                self.robot_agent, (float(robot_velocity[0]), float(robot_velocity[1]))
            )
        for i in range(self.n):
            to_target = self.targets[i] - self.positions[i]
            dist = float(np.hypot(*to_target))
            if self.leg[i] < 2 and dist < self.goal_radius:
                if self.leg[i] == 0 and self.specs[i].returns:
                    self.leg[i] = 1
                    self.targets[i] = self.specs[i].start
                else:
                    self.leg[i] = 2
                to_target = self.targets[i] - self.positions[i]
                dist = float(np.hypot(*to_target))
            if self.leg[i] == 2 or dist < 1e-9:
                pref = (0.0, 0.0)
            else:
                speed = min(self.max_speed, dist / self.sim.get_time_step())
                pref = tuple(map(float, to_target / dist * speed))
            self.sim.set_agent_pref_velocity(i, pref)
        self.sim.do_step()
        for i in range(self.n):
            self.positions[i] = self.sim.get_agent_position(i).to_tuple()
            self.velocities[i] = self.sim.get_agent_velocity(i).to_tuple()
            self.bodies[i].position = tuple(self.positions[i])
            self.space.reindex_shapes_for_body(self.bodies[i])
        if self.blind:
            # The original's robot agent never moves; keep ORCA from moving it either.
            self.sim.set_agent_position(self.robot_agent, self._robot_start)

    @property
    def circles(self) -> np.ndarray:
        """(n, 3) x y r, for the laser."""
        return np.concatenate([self.positions, np.full((self.n, 1), self.radius)], axis=1)


def _polygon(ob: Rect | Circle) -> np.ndarray:
    """Counter-clockwise vertices for ORCA; circles become 12-gons that enclose them."""
    if isinstance(ob, Rect):
        return ob.corners()
    k = 12
    a = np.arange(k) * 2 * np.pi / k
    r = ob.radius / np.cos(np.pi / k)
    return np.stack([ob.x + r * np.cos(a), ob.y + r * np.sin(a)], axis=1)
