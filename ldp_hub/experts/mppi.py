"""Privileged MPPI expert: sampling-based model-predictive control on the true geometry.

Each 0.4 s step it samples `n_samples` action sequences of `horizon` steps around the
previous plan (shifted by one step), rolls them out with the env's bicycle model within the
Ackermann limits, scores them, and moves the plan to the exponentially weighted mean (MPPI,
Williams et al. 2017). What it sees (never a policy input):
- static obstacles: a clearance grid (distance to the nearest obstacle surface or the world
  border) computed once per episode at `grid_resolution` from `world.clearance`. The
  footprint (1.0 x 0.7 m) is checked on a 5 x 3 lattice of points, each owning the small
  disc of its lattice cell: if every point's clearance exceeds its disc radius plus the
  margin, the whole rectangle is free (only poses whose centre is near an obstacle are
  checked point by point);
- pedestrians: true positions and velocities, predicted at constant velocity, against
  five discs covering the footprint;
- the target of its preference (`preference_target`): the goal ("local") or point 20 of the
  A* path while the goal is farther than 4 m along the path ("global"). The local expert
  measures the distance to its target in a straight line (greedy: it can be trapped, which
  is the point of the preference); the global expert, once it steers for the goal, measures
  it along a geodesic field of the static map (Dijkstra on a 0.1 m grid, computed once per
  episode), so the last 4 m do not undo what following the path gained.
The random stream is seeded from the episode seed, so an episode is reproducible bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from ..flags import decode_options
from .base import GLOBAL_SWITCH_DISTANCE, GLOBAL_WAYPOINT, Expert, preference_target

COLLISION_COST = 1e4


def _index(i: np.ndarray, n: int) -> np.ndarray:
    """Clamp integer grid indices to [0, n) in place (np.clip's Python wrapper costs more
    than the lookup on these small arrays)."""
    np.maximum(i, 0, out=i)
    return np.minimum(i, n - 1, out=i)


@dataclass(frozen=True)
class MPPIConfig:
    n_samples: int = 128
    horizon: int = 10  # steps of 0.4 s: 4 s look-ahead
    iterations: int = 1  # MPPI updates per control step (2 did not raise success, see the issue note)
    temperature: float = 0.5
    noise_speed: float = 0.3  # m/s
    noise_steering: float = 0.4  # rad
    grid_resolution: float = 0.05  # m, clearance grid
    safety_margin: float = 0.04  # m beyond the footprint discs counted as collision
    obstacle_soft: float = 0.3  # m: clearance below which a smooth penalty starts
    pedestrian_soft: float = 0.4  # m
    w_goal_terminal: float = 4.0
    w_goal_running: float = 1.0
    w_heading: float = 1.0
    w_obstacle: float = 40.0
    w_pedestrian: float = 20.0
    w_smooth: float = 0.2
    w_reverse: float = 0.5
    noise_correlation: float = 0.7  # share of the noise that is constant along a sequence
    waypoint: int = GLOBAL_WAYPOINT
    switch_distance: float = GLOBAL_SWITCH_DISTANCE
    # > 0: a rollout's cost-to-go ends (is 0) from the step it comes this close to the goal (the
    # env's goal tolerance is 0.3 m; 0.3 generated the shipped checkpoint's data). 0, the default
    # (the datasets before stage 7): the cost weighs the distance at the horizon's end, so the
    # expert slows to about 0.1 m/s near the goal.
    arrival_radius: float = 0.0


class MPPIExpert(Expert):
    name = "mppi"

    def __init__(self, preference: str, config: MPPIConfig | None = None, **overrides):
        super().__init__(preference)
        cfg = config or MPPIConfig()
        unknown = sorted(set(overrides) - set(cfg.__dict__))
        if unknown:
            raise ValueError(f"unknown MPPI option(s) {unknown}; valid: {sorted(cfg.__dict__)}")
        if overrides:
            cfg = MPPIConfig(**{**cfg.__dict__, **decode_options(MPPIConfig, overrides, "(an MPPI option)")})
        self.cfg = cfg

    # ------------------------------------------------------------------ episode
    def reset(self, privileged, seed: int) -> None:
        cfg, p = self.cfg, privileged.params
        self.rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([0x4D505049, int(seed)])))
        self.dt, self.wheelbase = p.dt, p.wheelbase
        self.v_max, self.d_max = p.max_speed, p.max_steering
        self.size = privileged.world.size
        res = cfg.grid_resolution
        n = int(math.ceil(self.size / res)) + 1
        c = np.arange(n) * res
        gx, gy = np.meshgrid(c, c, indexing="ij")
        # Capped at 1.5 m: beyond half-diagonal + obstacle_soft (0.91 m) no cost term changes.
        clear = privileged.world.clearance_grid(res, offset=0.0, cutoff=1.5)[:n, :n]
        border = np.minimum(np.minimum(gx, self.size - gx), np.minimum(gy, self.size - gy))
        self.grid = np.minimum(clear, border).astype(np.float32)
        self.res, self.n = res, n
        # Five discs covering the footprint exactly: each covers a slab L/5 long, full width.
        length, width = p.robot_length, p.robot_width
        m = 5
        self.disc_offsets = (np.arange(m) - (m - 1) / 2) * (length / m)
        self.disc_radius = math.hypot(length / (2 * m), width / 2)
        lx, ly = 5, 3
        ox = (np.arange(lx) - (lx - 1) / 2) * (length / lx)
        oy = (np.arange(ly) - (ly - 1) / 2) * (width / ly)
        gx_, gy_ = np.meshgrid(ox, oy, indexing="ij")
        self.lattice = np.stack([gx_.ravel(), gy_.ravel()], axis=1)  # (15, 2) body frame
        self.lattice_radius = math.hypot(length / (2 * lx), width / (2 * ly))
        self.half_diagonal = math.hypot(length / 2, width / 2)
        self.ped_radius = privileged.ped_radius
        self.turn_radius = p.wheelbase / math.tan(p.max_steering)
        self.plan = np.zeros((cfg.horizon, 2))
        self.goal = np.asarray(privileged.goal, dtype=np.float64)
        self.geodesic = self._geodesic_field(privileged) if self.preference == "global" else None
        self.primitives = self._primitives()

    def _geodesic_field(self, privileged, res: float = 0.1) -> np.ndarray:
        """Shortest 8-connected distance to the goal over cells whose clearance exceeds the
        robot's half-width (inf where unreachable)."""
        n = int(round(self.size / res))
        ok = privileged.world.clearance_grid(res, offset=0.5, cutoff=1.0) > privileged.params.robot_width / 2
        goal_cell = np.clip((self.goal / res).astype(int), 0, n - 1)
        ok[goal_cell[0], goal_cell[1]] = True
        idx = np.arange(n * n).reshape(n, n)
        rows, cols, w = [], [], []
        for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
            a = idx[max(0, -dx):n - max(0, dx), max(0, -dy):n - max(0, dy)]
            b = idx[max(0, dx):n - max(0, -dx) or None, max(0, dy):n - max(0, -dy) or None]
            m = ok.ravel()[a.ravel()] & ok.ravel()[b.ravel()]
            rows.append(a.ravel()[m])
            cols.append(b.ravel()[m])
            w.append(np.full(m.sum(), res * math.hypot(dx, dy)))
        graph = coo_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), shape=(n * n, n * n)).tocsr()
        dist = dijkstra(graph, directed=False, indices=int(idx[goal_cell[0], goal_cell[1]]))
        self.geo_res, self.geo_n = res, n
        return dist.reshape(n, n)

    def _geodesic(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        ix = _index((x / self.geo_res).astype(np.int64), self.geo_n)
        iy = _index((y / self.geo_res).astype(np.int64), self.geo_n)
        d = self.geodesic[ix, iy]
        euclid = np.hypot(x - self.goal[0], y - self.goal[1])
        # Inside the blocked band the field is inf: fall back to a penalised straight line.
        return np.where(np.isfinite(d), np.maximum(d, euclid), euclid + 5.0)

    def _primitives(self) -> np.ndarray:
        """Fixed manoeuvres tried every step besides the samples: constant arcs and two-part
        turns (e.g. reverse with full lock, then forward), which random samples rarely find."""
        h, vm, dm = self.cfg.horizon, self.v_max, self.d_max
        seqs = [np.zeros((h, 2))]
        locks = (-1.0, -0.5, 0.0, 0.5, 1.0)
        for v1 in (vm, 0.5 * vm, -0.7 * vm):
            for d1 in locks:
                seqs.append(np.tile([v1, d1 * dm], (h, 1)))
                for switch in (h // 3, (2 * h) // 3):
                    for d2 in (-1.0, 0.0, 1.0):
                        u = np.tile([vm, d2 * dm], (h, 1))
                        u[:switch] = [v1, d1 * dm]
                        seqs.append(u)
        return np.stack(seqs)

    def _clearance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        ix = _index(np.rint(x / self.res).astype(np.int64), self.n)
        iy = _index(np.rint(y / self.res).astype(np.int64), self.n)
        out = self.grid[ix, iy]
        outside = (x < 0) | (x > self.size) | (y < 0) | (y > self.size)
        return np.where(outside, -1.0, out)

    # ------------------------------------------------------------------ control
    def _static_free(self, xs, ys, cos, sin) -> np.ndarray:
        """Free distance of the footprint to static obstacles (a lower bound): from the
        centre's clearance, refined on the lattice where the centre is near an obstacle."""
        free = self._clearance(xs, ys) - self.half_diagonal
        near = free < self.cfg.obstacle_soft
        if near.any():
            nx, ny, nc, ns = xs[near], ys[near], cos[near], sin[near]
            lx, ly = self.lattice[:, 0], self.lattice[:, 1]
            px = nx[:, None] + nc[:, None] * lx - ns[:, None] * ly
            py = ny[:, None] + ns[:, None] * lx + nc[:, None] * ly
            free[near] = (self._clearance(px, py) - self.lattice_radius).min(axis=1)
        return free

    def _rollout_cost(self, u: np.ndarray, state, target, peds) -> np.ndarray:
        """Cost of (K, H, 2) action sequences from state = (x, y, yaw, v, delta)."""
        cfg = self.cfg
        k, h, _ = u.shape
        v, d = u[..., 0], u[..., 1]
        step = v * self.dt
        turn = step * np.tan(d) / self.wheelbase
        # The bicycle rollout as running sums (np.add.accumulate adds in sequence, so this is
        # the step-by-step Euler loop to the last bit): yaw_t after t steps, and x, y moved
        # along the yaw before each step.
        yaw_all = np.add.accumulate(np.concatenate([np.full((k, 1), state[2]), turn], axis=1), axis=1)
        before = yaw_all[:, :-1]
        xs = np.add.accumulate(np.concatenate([np.full((k, 1), state[0]), step * np.cos(before)], axis=1), axis=1)[:, 1:]
        ys = np.add.accumulate(np.concatenate([np.full((k, 1), state[1]), step * np.sin(before)], axis=1), axis=1)[:, 1:]
        yaws = yaw_all[:, 1:]
        cos, sin = np.cos(yaws), np.sin(yaws)
        free = self._static_free(xs, ys, cos, sin)
        # A sequence is as bad as its first collision; later steps do not matter. Where the
        # robot already stands closer than the margin (a tight spawn), getting no closer
        # than now is allowed, so that some way out stays collision-free.
        collided = np.logical_or.accumulate(free < min(cfg.safety_margin, self._free_now - 0.02), axis=1)
        cost = COLLISION_COST * collided.any(axis=1) * (1.0 + (h - collided.sum(axis=1)) / h)
        cost += cfg.w_obstacle * (np.maximum(cfg.obstacle_soft - free, 0.0) ** 2).sum(axis=1) / h
        # Footprint discs (K, H, 5) for pedestrians.
        cx = xs[..., None] + cos[..., None] * self.disc_offsets
        cy = ys[..., None] + sin[..., None] * self.disc_offsets
        if peds is not None:
            pp, pv = peds
            tt = (np.arange(1, h + 1) * self.dt)[:, None, None]
            pred = pp[None] + tt * pv[None]  # (H, n, 2)
            dx = cx[..., None] - pred[None, :, None, :, 0]  # (K, H, 5, n)
            dy = cy[..., None] - pred[None, :, None, :, 1]
            gap = np.sqrt(dx * dx + dy * dy) - self.disc_radius - self.ped_radius
            gap = gap.min(axis=(2, 3))  # (K, H)
            ped_hit = np.logical_or.accumulate(gap < cfg.safety_margin, axis=1)
            cost += COLLISION_COST * 0.5 * ped_hit.any(axis=1) * (1.0 + (h - ped_hit.sum(axis=1)) / h)
            cost += cfg.w_pedestrian * (np.maximum(cfg.pedestrian_soft - gap, 0.0) ** 2).sum(axis=1) / h
        # Cost-to-go estimate for a car: distance plus the arc needed to face the target
        # (turning radius x bearing), faded out near the target since the goal has no heading.
        dist = np.hypot(xs - target[0], ys - target[1])
        if self.geodesic is not None and target is self.goal_target:
            dist = self._geodesic(xs, ys)
        bearing = np.arctan2(target[1] - ys, target[0] - xs) - yaws
        bearing = np.abs((bearing + np.pi) % (2 * np.pi) - np.pi)
        ttg = dist + cfg.w_heading * self.turn_radius * bearing * np.minimum(dist, 1.0)
        if cfg.arrival_radius > 0 and target is self.goal_target:
            near = np.hypot(xs - self.goal[0], ys - self.goal[1]) < cfg.arrival_radius
            ttg = np.where(np.logical_or.accumulate(near, axis=1), 0.0, ttg)
        cost += cfg.w_goal_terminal * ttg[:, -1] + cfg.w_goal_running * ttg.mean(axis=1)
        prev = np.concatenate([np.broadcast_to(np.array([state[3], state[4]]), (k, 1, 2)), u[:, :-1]], axis=1)
        du = u - prev
        cost += cfg.w_smooth * ((du[..., 0] / self.v_max) ** 2 + (du[..., 1] / self.d_max) ** 2).sum(axis=1)
        cost += cfg.w_reverse * np.maximum(-v, 0.0).sum(axis=1)
        return cost

    def _clip(self, u: np.ndarray) -> np.ndarray:
        u[..., 0] = np.clip(u[..., 0], -self.v_max, self.v_max)
        u[..., 1] = np.clip(u[..., 1], -self.d_max, self.d_max)
        return u

    def act(self, obs: dict, info: dict, privileged) -> np.ndarray:
        cfg = self.cfg
        pose = privileged.pose
        state = (pose[0], pose[1], pose[2], privileged.speed, privileged.steering)
        one = lambda v: np.array([[v]])  # noqa: E731
        self._free_now = float(self._static_free(one(pose[0]), one(pose[1]), one(math.cos(pose[2])), one(math.sin(pose[2])))[0, 0])
        target = preference_target(self.preference, privileged, cfg.waypoint, cfg.switch_distance)
        # The geodesic field applies when the global expert steers for the goal itself.
        self.goal_target = target if np.array_equal(target, self.goal) else None
        peds = None
        if len(privileged.ped_positions):
            peds = (np.asarray(privileged.ped_positions, float), np.asarray(privileged.ped_velocities, float))
        plan = np.concatenate([self.plan[1:], self.plan[-1:]], axis=0)
        sigma = np.array([cfg.noise_speed, cfg.noise_steering])
        best_u, best_c = None, np.inf
        for _ in range(cfg.iterations):
            # Temporally correlated noise: coherent arcs matter for a car-like robot.
            a = cfg.noise_correlation
            white = self.rng.standard_normal((cfg.n_samples, cfg.horizon, 2))
            const = self.rng.standard_normal((cfg.n_samples, 1, 2))
            u = plan[None] + (a * const + math.sqrt(1 - a * a) * white) * sigma
            u[0] = plan
            u = self._clip(np.concatenate([u, self.primitives], axis=0))
            cost = self._rollout_cost(u, state, target, peds)
            i_best = int(np.argmin(cost))
            if cost[i_best] < best_c:
                best_c, best_u = float(cost[i_best]), u[i_best].copy()
            w = np.exp(-(cost - cost[i_best]) / cfg.temperature)
            w /= w.sum()
            plan = self._clip(np.einsum("k,khc->hc", w, u))
        # The weighted mean can average two safe manoeuvres into an unsafe one: keep the
        # better of the mean and the best sample seen.
        mean_c = float(self._rollout_cost(plan[None], state, target, peds)[0])
        if best_u is not None and best_c < mean_c:
            plan = best_u
        self.plan = plan
        return plan[0].astype(np.float32)
