"""Choosing among several sampled plans by a footprint check on the current costmap.

A departure from the paper (which executes its one sample), off by default
(`num_candidates=1`). With `num_candidates = K > 1` the planner draws up to K action sequences
per observation (LdpModel.sample_candidates), rolls each out with the bicycle model from the
robot's current pose, and tests the robot's footprint at every predicted pose against the
obstacle pixels of the latest costmap. It executes the first candidate that stays clear over
the checked steps: a rejection sample from the model's own distribution, restricted to plans
that do not drive into what the laser sees. When none stays clear, the one whose first
contact comes latest is taken. A larger sample scale beta (`sample_scale=2`) spreads the
candidates, so that more of them differ from a first plan that fails.

The first clear candidate is biased towards slow plans: a plan that sweeps less ground is
less often hit. `candidate_choice="progress"` keeps a first plan that passes, and otherwise
takes, among the clear candidates (else among those whose first contact comes latest), the one
that drives furthest forward over the checked steps (the sum of its speeds times the control
period; reversing counts negative). With `candidate_min_progress`, a first plan that passes but
drives less than that is resampled as well: in narrow gaps the model's first plans often stay
clear by barely moving, and the robot dithers there until the episode times out.

Only the robot's observation is used (its costmap, its own kinematic model): no simulator
state. Pedestrians are checked where the scan saw them, not where they will be.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor


class FootprintChecker:
    """Predicted footprint poses of action sequences, tested against a costmap's obstacle pixels.

    Costmap layout (lerobot_env_ldp's sensor): (H, W) with row 0 ahead of the robot, column 0
    to its left, the robot at the centre, `extent` metres across; pixel levels in [0, 1], the
    obstacle (laser hit) level 0. Pixels darker than `obstacle_below` count as obstacles; they
    are dilated by `margin` metres (rounded up to whole pixels) before the test.
    """

    def __init__(
        self,
        size: int,
        extent: float,
        robot_length: float,
        robot_width: float,
        wheelbase: float,
        dt: float,
        substeps: int,
        margin: float,
        obstacle_below: float = 0.2,
    ):
        self.size, self.res = int(size), float(extent) / int(size)
        self.wheelbase, self.dt, self.substeps = float(wheelbase), float(dt), int(substeps)
        self.obstacle_below = float(obstacle_below)
        self.dilate_px = max(0, math.ceil(margin / self.res - 1e-9))
        # Points covering the footprint no further apart than one pixel.
        nx = max(2, math.ceil(robot_length / self.res) + 1)
        ny = max(2, math.ceil(robot_width / self.res) + 1)
        xs = torch.linspace(-robot_length / 2, robot_length / 2, nx)
        ys = torch.linspace(-robot_width / 2, robot_width / 2, ny)
        gx, gy = torch.meshgrid(xs, ys, indexing="ij")
        self.footprint = torch.stack([gx.flatten(), gy.flatten()], dim=-1)  # (F, 2)

    def poses(self, actions: Tensor) -> Tensor:
        """(N, S, 3) poses (x, y, yaw) after each of the S actions (speed, steering) in (N, S, 2),
        from (0, 0, 0), integrated in `substeps` Euler sub-steps per control period."""
        n, s, _ = actions.shape
        x = actions.new_zeros(n)
        y = actions.new_zeros(n)
        yaw = actions.new_zeros(n)
        h = self.dt / self.substeps
        out = []
        for k in range(s):
            v, steer = actions[:, k, 0], actions[:, k, 1]
            turn = v * torch.tan(steer) / self.wheelbase
            for _ in range(self.substeps):
                x = x + v * h * torch.cos(yaw)
                y = y + v * h * torch.sin(yaw)
                yaw = yaw + turn * h
            out.append(torch.stack([x, y, yaw], dim=-1))
        return torch.stack(out, dim=1)

    def obstacle_map(self, costmap: Tensor) -> Tensor:
        """(B, H, W) bool obstacle pixels of (B, C, H, W) or (B, H, W) costmaps, dilated."""
        levels = costmap.mean(dim=1) if costmap.dim() == 4 else costmap
        if tuple(levels.shape[-2:]) != (self.size, self.size):
            raise ValueError(f"costmap has shape {tuple(costmap.shape)}; expected (..., {self.size}, {self.size})")
        occ = (levels < self.obstacle_below).float().unsqueeze(1)
        if self.dilate_px:
            k = 2 * self.dilate_px + 1
            occ = F.max_pool2d(occ, k, stride=1, padding=self.dilate_px)
        return occ.squeeze(1) > 0

    def hits(self, obstacles: Tensor, poses: Tensor) -> Tensor:
        """(B, K, S) bool: whether the footprint at each pose of (B, K, S, 3) touches an obstacle
        pixel of its env's (B, H, W) map. Points outside the window count as free."""
        b, k, s, _ = poses.shape
        fp = self.footprint.to(poses)
        c, sn = torch.cos(poses[..., 2:3]), torch.sin(poses[..., 2:3])  # (B, K, S, 1)
        px = poses[..., 0:1] + c * fp[:, 0] - sn * fp[:, 1]  # (B, K, S, F)
        py = poses[..., 1:2] + sn * fp[:, 0] + c * fp[:, 1]
        row = torch.floor(self.size / 2 - px / self.res).long()
        col = torch.floor(self.size / 2 - py / self.res).long()
        inside = (row >= 0) & (row < self.size) & (col >= 0) & (col < self.size)
        flat = (row.clamp(0, self.size - 1) * self.size + col.clamp(0, self.size - 1)).reshape(b, -1)
        occ = torch.gather(obstacles.reshape(b, -1), 1, flat).reshape(row.shape) & inside
        return occ.any(dim=-1)


def choose_candidates(hits: Tensor, progress: Tensor | None = None) -> Tensor:
    """(B,) index of the candidate to execute from (B, K, S) hits: among the candidates without a
    hit, else among those whose first hit comes latest, the first one, or with (B, K) `progress`
    the one with the most progress (ties: the lowest index)."""
    b, k, s = hits.shape
    step = torch.arange(s, device=hits.device).expand_as(hits)
    first_hit = torch.where(hits, step, torch.full_like(step, s)).min(dim=-1).values  # (B, K); s = clear
    if progress is None:
        return first_hit.argmax(dim=-1)  # argmax returns the first maximal index
    latest = first_hit == first_hit.max(dim=-1, keepdim=True).values
    return torch.where(latest, progress, torch.full_like(progress, -math.inf)).argmax(dim=-1)
