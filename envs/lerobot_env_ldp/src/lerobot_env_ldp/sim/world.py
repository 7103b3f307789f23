"""Static geometry of a scenario: rectangles (any yaw) and circles in a 16 m x 16 m world.

World frame: x right, y up, metres, origin at the lower-left corner. pymunk holds the shapes
for collision queries; the same shapes are exported as numpy arrays (segments, circles) for
the vectorised laser and as a clearance field for the A* grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymunk

# Collision categories: what the robot's footprint can hit.
CAT_STATIC = 0b001
CAT_PEDESTRIAN = 0b010
CAT_ROBOT = 0b100


@dataclass(frozen=True)
class Rect:
    """Rectangle of size length (along its yaw) x width, centred at (x, y)."""

    x: float
    y: float
    length: float
    width: float
    yaw: float = 0.0

    def corners(self) -> np.ndarray:
        """(4, 2) corners, counter-clockwise."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        hl, hw = self.length / 2, self.width / 2
        local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
        rot = np.array([[c, -s], [s, c]])
        return local @ rot.T + np.array([self.x, self.y])

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Euclidean distance from (..., 2) points to the rectangle (0 inside)."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        d = points - np.array([self.x, self.y])
        local_x = np.abs(d[..., 0] * c + d[..., 1] * s) - self.length / 2
        local_y = np.abs(-d[..., 0] * s + d[..., 1] * c) - self.width / 2
        return np.hypot(np.maximum(local_x, 0.0), np.maximum(local_y, 0.0))


@dataclass(frozen=True)
class Circle:
    x: float
    y: float
    radius: float

    def distance(self, points: np.ndarray) -> np.ndarray:
        d = np.hypot(points[..., 0] - self.x, points[..., 1] - self.y) - self.radius
        return np.maximum(d, 0.0)


Obstacle = Rect | Circle


def outer_walls(size: float, thickness: float) -> list[Rect]:
    """Four walls whose inner faces are the world's border."""
    h = thickness
    return [
        Rect(size / 2, h / 2, size, h),
        Rect(size / 2, size - h / 2, size, h),
        Rect(h / 2, size / 2, h, size),
        Rect(size - h / 2, size / 2, h, size),
    ]


class World:
    """The static obstacles of one episode, in pymunk and as arrays."""

    def __init__(self, obstacles: list[Obstacle], size: float):
        self.size = float(size)
        self.obstacles = list(obstacles)
        self.space = pymunk.Space()
        static = self.space.static_body
        shape_filter = pymunk.ShapeFilter(categories=CAT_STATIC)
        for ob in self.obstacles:
            if isinstance(ob, Rect):
                shape = pymunk.Poly(static, [tuple(p) for p in ob.corners()])
            else:
                shape = pymunk.Circle(static, ob.radius, (ob.x, ob.y))
            shape.filter = shape_filter
            self.space.add(shape)
        rects = [ob for ob in self.obstacles if isinstance(ob, Rect)]
        segs = []
        for r in rects:
            c = r.corners()
            segs.extend(np.concatenate([c, np.roll(c, -1, axis=0)], axis=1))
        self.segments = np.array(segs, dtype=np.float64).reshape(-1, 4)
        self.circles = np.array(
            [[ob.x, ob.y, ob.radius] for ob in self.obstacles if isinstance(ob, Circle)],
            dtype=np.float64,
        ).reshape(-1, 3)

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Distance from (..., 2) points to the nearest obstacle surface (inf if none)."""
        out = np.full(points.shape[:-1], np.inf)
        for ob in self.obstacles:
            np.minimum(out, ob.distance(points), out=out)
        return out

    def clearance_grid(self, resolution: float, offset: float = 0.5, cutoff: float = 1.0) -> np.ndarray:
        """clearance() at the points ((i + offset) * res, (j + offset) * res) of a grid over the
        world, indexed [i, j], capped at `cutoff`: min(clearance, cutoff).

        Each obstacle is evaluated only inside its bounding box grown by `cutoff`, which is
        what makes a 0.05 m grid cheap (the full evaluation costs every obstacle x every cell).
        """
        n = int(round(self.size / resolution)) + (1 if offset == 0 else 0)
        out = np.full((n, n), float(cutoff))
        for ob in self.obstacles:
            if isinstance(ob, Rect):
                c = ob.corners()
                lo, hi = c.min(axis=0) - cutoff, c.max(axis=0) + cutoff
            else:
                lo = np.array([ob.x, ob.y]) - ob.radius - cutoff
                hi = np.array([ob.x, ob.y]) + ob.radius + cutoff
            i0, j0 = np.maximum(np.floor(lo / resolution - offset).astype(int), 0)
            i1, j1 = np.minimum(np.ceil(hi / resolution - offset).astype(int) + 1, n)
            if i0 >= i1 or j0 >= j1:
                continue
            xs = (np.arange(i0, i1) + offset) * resolution
            ys = (np.arange(j0, j1) + offset) * resolution
            pts = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)
            np.minimum(out[i0:i1, j0:j1], ob.distance(pts), out=out[i0:i1, j0:j1])
        return out

    def inside(self, points: np.ndarray) -> np.ndarray:
        return (
            (points[..., 0] >= 0)
            & (points[..., 0] <= self.size)
            & (points[..., 1] >= 0)
            & (points[..., 1] <= self.size)
        )
