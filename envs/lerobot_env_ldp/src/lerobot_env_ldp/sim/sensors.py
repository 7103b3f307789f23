"""360-degree laser and the egocentric costmap built from it.

Costmap convention (the dataset card repeats it): an 84 x 84 image of a 12 m x 12 m window
centred on the robot, heading up: row 0 is the far front, column 0 is the robot's left.
Pixel (row, col) has its centre at robot-frame
    x (forward) = (size / 2 - row - 0.5) * res,   y (left) = (size / 2 - col - 0.5) * res,
res = 12 / 84 = 0.143 m. Values are the original's four levels:
    0 obstacle (first cell hit by a beam), 100 robot footprint,
    200 unknown (never seen, or occluded behind a hit), 255 free (seen along a beam).
The image stores the level in all three channels (uint8 (84, 84, 3)): lossless, and
loadable as an RGB image by LeRobot; `costmap_levels` recovers the single channel.
Obstacles, walls and pedestrians look alike; the goal is not drawn.
"""

from __future__ import annotations

import functools

import numpy as np

OBSTACLE, ROBOT, UNKNOWN, FREE = 0, 100, 200, 255


def _ragged(first: np.ndarray, count: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(owner, beam) for every (shape, beam) pair: shape i owns beams
    first[i], first[i] + 1, ..., first[i] + count[i] - 1."""
    owner = np.repeat(np.arange(len(count)), count)
    ends = np.cumsum(count)
    offset = np.arange(ends[-1] if len(ends) else 0) - np.repeat(ends - count, count)
    return owner, first[owner] + offset


def cast_rays(
    origin: np.ndarray, heading: float, n_beams: int, segments: np.ndarray, circles: np.ndarray, max_range: float
) -> np.ndarray:
    """Range of the first hit along each of n_beams equally spaced beams (beam k points at
    heading + 2 pi k / n_beams), capped at max_range.

    segments: (M, 4) x1 y1 x2 y2, edges of counter-clockwise polygons; circles: (K, 3) x y r.
    Each shape is intersected only with the beams inside its angular extent, so the work
    grows with what is seen rather than with beams x shapes (pymunk's per-ray query costs
    about 2.7 us a ray: too slow for hundreds of beams).
    """
    step = 2 * np.pi / n_beams
    a = segments[:, :2] - origin
    b = segments[:, 2:] - origin
    # Back faces of the polygons are hidden behind their front faces.
    front = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0] < 0
    a, b = a[front], b[front]
    ang_b = np.arctan2(b[:, 1], b[:, 0]) - heading
    span = (np.arctan2(a[:, 1], a[:, 0]) - heading - ang_b) % (2 * np.pi)  # b to a, counter-clockwise
    oc = circles[:, :2] - origin
    dist = np.hypot(oc[:, 0], oc[:, 1])
    r = circles[:, 2]
    if (dist <= r).any():  # the laser origin is inside a circle: every beam is blocked
        return np.zeros(n_beams)
    half = np.arcsin(r / dist)
    lo = np.concatenate([ang_b, np.arctan2(oc[:, 1], oc[:, 0]) - heading - half])
    hi = lo + np.concatenate([span, 2 * half])
    first = np.ceil(lo / step).astype(np.int64)
    count = np.maximum(np.floor(hi / step).astype(np.int64) - first + 1, 0)
    owner, beam = _ragged(first, count)
    beam %= n_beams
    th = heading + np.arange(n_beams) * step
    dx, dy = np.cos(th)[beam], np.sin(th)[beam]
    n_seg = len(a)
    is_seg = owner < n_seg
    t = np.empty(len(owner))
    # Segments: origin + t d = a + u e  =>  t = cross(a, e) / cross(d, e).
    so = owner[is_seg]
    e = b - a
    cross_ae = a[:, 0] * e[:, 1] - a[:, 1] * e[:, 0]
    denom = dx[is_seg] * e[so, 1] - dy[is_seg] * e[so, 0]
    t[is_seg] = cross_ae[so] / np.where(denom == 0, 1e-12, denom)
    # Circles: the nearer root of |t d - oc| = r.
    co = owner[~is_seg] - n_seg
    proj = oc[co, 0] * dx[~is_seg] + oc[co, 1] * dy[~is_seg]
    disc = proj**2 - dist[co] ** 2 + r[co] ** 2
    t[~is_seg] = proj - np.sqrt(np.maximum(disc, 0.0))
    t[~(t > 0)] = np.inf
    ranges = np.full(n_beams, float(max_range))
    np.minimum.at(ranges, beam, t)
    return ranges


class CostmapSensor:
    """Laser + costmap. The robot-frame geometry of every pixel is precomputed once."""

    def __init__(
        self,
        n_beams: int,
        max_range: float,
        size: int,
        extent: float,
        robot_length: float,
        robot_width: float,
    ):
        self.n_beams = int(n_beams)
        self.max_range = float(max_range)
        self.size = int(size)
        self.res = extent / size
        self.beam_angles = np.arange(self.n_beams) * (2 * np.pi / self.n_beams)
        centre = (size / 2 - np.arange(size) - 0.5) * self.res
        px, py = np.meshgrid(centre, centre, indexing="ij")  # px by row, py by column
        self._pixel_range = np.hypot(px, py)
        ang = np.mod(np.arctan2(py, px), 2 * np.pi)
        self._pixel_beam = np.rint(ang / (2 * np.pi / self.n_beams)).astype(int) % self.n_beams
        self._robot_mask = (np.abs(px) <= robot_length / 2) & (np.abs(py) <= robot_width / 2)
        self._cos = np.cos(self.beam_angles)
        self._sin = np.sin(self.beam_angles)

    def scan(self, pose: np.ndarray, segments: np.ndarray, circles: np.ndarray) -> np.ndarray:
        return cast_rays(pose[:2], float(pose[2]), self.n_beams, segments, circles, self.max_range)

    def costmap(self, ranges: np.ndarray) -> np.ndarray:
        """uint8 (size, size, 3) costmap from one scan (robot-frame beams)."""
        levels = np.where(self._pixel_range < ranges[self._pixel_beam], FREE, UNKNOWN).astype(np.uint8)
        hit = ranges < self.max_range
        r = ranges[hit]
        row = np.floor(self.size / 2 - r * self._cos[hit] / self.res).astype(int)
        col = np.floor(self.size / 2 - r * self._sin[hit] / self.res).astype(int)
        ok = (row >= 0) & (row < self.size) & (col >= 0) & (col < self.size)
        levels[row[ok], col[ok]] = OBSTACLE
        levels[self._robot_mask] = ROBOT
        return np.repeat(levels[:, :, None], 3, axis=2)


GAP_CAP = 1.0  # m: bumper gaps beyond this count as 1 m
SWATH_MARGIN = 0.1  # m beyond the footprint's half-width


@functools.lru_cache(maxsize=8)
def _beam_directions(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(cos, sin) of the n beams' angles, 2 pi k / n from the heading; computed once per n."""
    angles = np.arange(n) * (2 * np.pi / n)
    return np.cos(angles), np.sin(angles)


def bumper_gaps(ranges: np.ndarray, length: float, width: float) -> tuple[float, float]:
    """(behind, ahead): metres from the rear / front bumper to the nearest laser hit inside the
    footprint's swath (its half-width plus SWATH_MARGIN), capped at GAP_CAP. `ranges` is a scan
    from the robot's centre, beam k at 2 pi k / n from the heading."""
    cos, sin = _beam_directions(len(ranges))
    x, y = ranges * cos, ranges * sin
    swath = np.abs(y) <= width / 2 + SWATH_MARGIN
    behind = -length / 2 - x[swath & (x < -length / 2)]
    ahead = x[swath & (x > length / 2)] - length / 2
    return tuple(min(GAP_CAP, float(g.min())) if g.size else GAP_CAP for g in (behind, ahead))


def costmap_levels(image: np.ndarray) -> np.ndarray:
    """The single-channel level image of an (..., H, W, 3) costmap."""
    return np.asarray(image)[..., 0]
