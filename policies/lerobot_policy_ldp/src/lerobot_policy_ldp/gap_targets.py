"""The gaps between the robot's footprint and the nearest obstacle pixels of its own costmap:
the targets of the auxiliary gap loss (LdpConfig.gap_aux_weight, a departure, off by default).

A linear probe on the shipped weights' costmap feature told whether an obstacle lies within
0.3 m behind the bumper no better than always answering "no", while the raw pixels around the
footprint tell it 96.7% right (`ldp-hub probe-costmap`). The gaps computed here are a function
of those pixels alone, so a feature can always learn them; the auxiliary loss asks the costmap
feature to carry them linearly, where the U-Net's FiLM layers can read them.

Layout (lerobot_env_ldp's sensor): row 0 ahead of the robot, column 0 to its left, the robot
at the centre, `extent` metres across, levels in [0, 1], the obstacle level 0. A gap is
measured from the bumper (or side) to the centre of the nearest obstacle pixel inside the
footprint's swath widened by `margin` on each side, as the simulator's `bumper_gaps` does
from the laser, and capped at `cap`.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

GAP_SIDES = ("behind", "ahead", "left", "right")


class CostmapGaps(nn.Module):
    """(N, 4) gaps in metres, GAP_SIDES order, of (N, C, H, W) costmaps (channels averaged).

    The pixels' distances are a non-persistent buffer: they move with the model and stay out of
    its checkpoint."""

    def __init__(self, size: int, extent: float, robot_length: float, robot_width: float,
                 margin: float = 0.1, cap: float = 1.0, obstacle_below: float = 0.2):
        super().__init__()
        res = extent / size
        centre = (size / 2 - torch.arange(size) - 0.5) * res
        x, y = torch.meshgrid(centre, centre, indexing="ij")  # x forward by row, y left by column
        half_l, half_w = robot_length / 2, robot_width / 2
        along, across = x.abs() <= half_l + margin, y.abs() <= half_w + margin
        distances = (
            torch.where(across & (x < -half_l), -half_l - x, cap),  # behind
            torch.where(across & (x > half_l), x - half_l, cap),  # ahead
            torch.where(along & (y > half_w), y - half_w, cap),  # left
            torch.where(along & (y < -half_w), -half_w - y, cap),  # right
        )
        self.register_buffer("distance", torch.stack(distances).clamp(max=cap), persistent=False)  # (4, H, W)
        self.cap, self.obstacle_below = float(cap), float(obstacle_below)

    def forward(self, costmap: Tensor) -> Tensor:
        obstacle = costmap.mean(dim=1) < self.obstacle_below  # (N, H, W)
        gaps = torch.where(obstacle[:, None], self.distance.to(costmap.dtype), self.cap)  # (N, 4, H, W)
        return gaps.flatten(2).amin(dim=-1)
