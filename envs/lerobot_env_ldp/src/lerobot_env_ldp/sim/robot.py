"""Ackermann robot: bicycle kinematics and a rectangular pymunk footprint.

Pose (x, y, yaw) is the centre of the footprint in the world frame. Kinematics are the
original's: x += v dt cos(yaw); y += v dt sin(yaw); yaw += v dt tan(delta) / L, applied in
`n_substeps` equal sub-steps of one control period.
"""

from __future__ import annotations

import math

import numpy as np
import pymunk

from .world import CAT_PEDESTRIAN, CAT_ROBOT, CAT_STATIC


def bicycle_step(pose: np.ndarray, v: float, steer: float, dt: float, wheelbase: float) -> np.ndarray:
    x, y, yaw = pose
    return np.array(
        [
            x + v * dt * math.cos(yaw),
            y + v * dt * math.sin(yaw),
            wrap_angle(yaw + v * dt * math.tan(steer) / wheelbase),
        ]
    )


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class Robot:
    def __init__(self, space: pymunk.Space, length: float, width: float):
        self.length, self.width = length, width
        self.body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        hl, hw = length / 2, width / 2
        self.shape = pymunk.Poly(self.body, [(hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)])
        self.shape.filter = pymunk.ShapeFilter(
            categories=CAT_ROBOT, mask=CAT_STATIC | CAT_PEDESTRIAN
        )
        self.space = space
        space.add(self.body, self.shape)
        self.pose = np.zeros(3)

    def set_pose(self, pose: np.ndarray) -> None:
        self.pose = np.asarray(pose, dtype=np.float64).copy()
        self.body.position = (float(pose[0]), float(pose[1]))
        self.body.angle = float(pose[2])
        self.space.reindex_shapes_for_body(self.body)

    def in_collision(self) -> bool:
        """Any overlap of the footprint with an obstacle, a wall or a pedestrian."""
        return any(info.contact_point_set.points for info in self.space.shape_query(self.shape))

    def corners(self, pose: np.ndarray | None = None) -> np.ndarray:
        x, y, yaw = self.pose if pose is None else pose
        c, s = math.cos(yaw), math.sin(yaw)
        hl, hw = self.length / 2, self.width / 2
        local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
        return local @ np.array([[c, s], [-s, c]]) + np.array([x, y])
