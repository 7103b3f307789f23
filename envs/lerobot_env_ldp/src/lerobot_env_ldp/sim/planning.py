"""Global path: A* on an inflated occupancy grid, then line-of-sight string pulling.

The grid covers the world at `resolution` (0.1 m: 160 x 160 cells), indexed [ix, iy] with
cell centres ((ix + 0.5) * res, (iy + 0.5) * res). A cell is blocked when it lies within
`inflation` of an obstacle surface, or within radius + inflation of a pedestrian.

The search is pyastar2d (a maintained C++ A*, 8-connected). Its diagonal moves cost the same
as straight ones, so among equally cheap paths it may zig-zag; string pulling (keep the
farthest waypoint in line of sight, repeatedly) turns the cell path into the taut path in
the inflated free space, which is also the shortest feasible path used for SPL. The
original smoothed its A* path with a spline instead.
"""

from __future__ import annotations

import numpy as np
import pyastar2d

from .world import World

_STRIDE = 4  # string pulling looks at every 4th A* cell (0.4 m apart)...
_WINDOW = 30  # ...at most 30 of them ahead (12 m) per straight segment,
_LOS_SAMPLES = 40  # sampling each line of sight at least every 0.3 m.
_LOS_T = np.linspace(0.0, 1.0, _LOS_SAMPLES)[None, :, None]


class GlobalPlanner:
    def __init__(self, world: World, resolution: float, inflation: float, ped_radius: float):
        self.res = float(resolution)
        self.n = int(round(world.size / self.res))
        clearance = world.clearance_grid(self.res, offset=0.5, cutoff=inflation + self.res)
        # Cells that are truly occupied (not just inflated): never carved free.
        self.core_blocked = clearance < self.res
        self.inflation = float(inflation)
        r = ped_radius + inflation
        k = int(np.ceil(r / self.res))
        ox, oy = np.meshgrid(np.arange(-k, k + 1), np.arange(-k, k + 1), indexing="ij")
        keep = np.hypot(ox, oy) * self.res <= r
        self._ped_offsets = np.stack([ox[keep], oy[keep]], axis=1)
        kc = int(np.ceil(inflation / self.res))
        cx, cy = np.meshgrid(np.arange(-kc, kc + 1), np.arange(-kc, kc + 1), indexing="ij")
        keep = np.hypot(cx, cy) * self.res <= inflation
        self._carve_offsets = np.stack([cx[keep], cy[keep]], axis=1)
        self.static_weights = np.where(clearance < inflation, np.inf, 1.0).astype(np.float32)
        self.weights = self.static_weights

    def cell(self, p: np.ndarray) -> tuple[int, int]:
        return (min(max(int(p[0] / self.res), 0), self.n - 1), min(max(int(p[1] / self.res), 0), self.n - 1))

    def update_pedestrians(self, ped_positions: np.ndarray) -> None:
        """A* weights = static obstacles + inflated pedestrian discs (inf = blocked)."""
        if len(ped_positions) == 0:
            self.weights = self.static_weights
            return
        weights = self.static_weights.copy()
        centres = (np.asarray(ped_positions) / self.res).astype(int)
        cells = (centres[:, None, :] + self._ped_offsets[None]).reshape(-1, 2)
        ok = (cells >= 0).all(axis=1) & (cells < self.n).all(axis=1)
        weights[cells[ok, 0], cells[ok, 1]] = np.inf
        self.weights = weights

    def _carve(self, weights: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Free the inflated (not core) cells around p, so a robot standing close to an
        obstacle can still plan out of the inflation zone."""
        c = np.array(self.cell(p))
        if weights[c[0], c[1]] == 1.0:
            return weights
        cells = c + self._carve_offsets
        ok = (cells >= 0).all(axis=1) & (cells < self.n).all(axis=1)
        cells = cells[ok]
        weights = weights.copy()
        free = ~self.core_blocked[cells[:, 0], cells[:, 1]]
        weights[cells[free, 0], cells[free, 1]] = 1.0
        return weights

    def plan(self, start: np.ndarray, goal: np.ndarray, weights: np.ndarray | None = None):
        """Taut path from start to goal as (m, 2) world points, or None if none exists."""
        weights = self.weights if weights is None else weights
        weights = self._carve(self._carve(weights, start), goal)
        cells = pyastar2d.astar_path(weights, self.cell(start), self.cell(goal), allow_diagonal=True)
        if cells is None:
            return None
        cells = np.concatenate([cells[:-1:_STRIDE], cells[-1:]])
        points = (cells + 0.5) * self.res
        points[0] = start
        points[-1] = goal
        return self._string_pull(points, weights)

    def _visible(self, a: np.ndarray, targets: np.ndarray, weights: np.ndarray) -> np.ndarray:
        samples = a + _LOS_T * (targets[:, None, :] - a)  # (k, samples, 2), inside the grid
        idx = (samples * (1.0 / self.res)).astype(np.intp)
        flat = np.minimum(idx[..., 0], self.n - 1) * self.n + np.minimum(idx[..., 1], self.n - 1)
        return ~np.isinf(weights.ravel()[flat]).any(axis=1)

    def _string_pull(self, points: np.ndarray, weights: np.ndarray) -> np.ndarray:
        out = [points[0]]
        i = 0
        last = len(points) - 1
        while i < last:
            visible = self._visible(points[i], points[i + 1 : i + 1 + _WINDOW], weights)
            # Farthest visible waypoint; the next cell is always reachable.
            j = i + 1 + (int(np.flatnonzero(visible)[-1]) if visible.any() else 0)
            out.append(points[j])
            i = j
        return np.array(out)


def path_length(points: np.ndarray | None) -> float:
    if points is None or len(points) < 2:
        return 0.0
    return float(np.hypot(*np.diff(points, axis=0).T).sum())


def resample(points: np.ndarray, n: int) -> np.ndarray:
    """n points equally spaced by arc length along a polyline (first and last kept)."""
    if len(points) == 1:
        return np.repeat(points, n, axis=0)
    seg = np.hypot(*np.diff(points, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(points[:1], n, axis=0)
    q = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(q, s, points[:, 0]), np.interp(q, s, points[:, 1])], axis=1)
