"""Top-down RGB view of the env, drawn with Pillow: obstacles, pedestrians with short
trails, robot footprint and heading, trajectory, goal, global path, and the costmap inset
to the right of the world (heading up, as the policy sees it)."""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from .sim.world import Rect

PX_PER_M = 30
INSET = 168  # costmap inset, 2x the 84-pixel costmap


def render_frame(env) -> np.ndarray:
    p = env.params
    ep = env.episode
    size = int(p.world_size * PX_PER_M)
    img = Image.new("RGB", (size + INSET + 8, size), (255, 255, 255))
    d0 = ImageDraw.Draw(img)
    d0.rectangle([0, 0, size - 1, size - 1], fill=(245, 245, 240))
    d = ImageDraw.Draw(img)

    def px(pt):
        return (float(pt[0]) * PX_PER_M, size - float(pt[1]) * PX_PER_M)

    for ob in ep.world.obstacles:
        if isinstance(ob, Rect):
            d.polygon([px(c) for c in ob.corners()], fill=(40, 40, 40))
        else:
            x, y = px((ob.x, ob.y))
            r = ob.radius * PX_PER_M
            d.ellipse([x - r, y - r, x + r, y + r], fill=(40, 40, 40))
    if env._path_world is not None:
        d.line([px(q) for q in env._path_world], fill=(160, 90, 40), width=2)
    if len(env.trajectory) > 1:
        d.line([px(q) for q in env.trajectory], fill=(90, 140, 230), width=2)
    for trail in env.trails:
        for k, q in enumerate(trail):
            x, y = px(q)
            r = (p.ped_radius if k == len(trail) - 1 else 0.12) * PX_PER_M
            d.ellipse([x - r, y - r, x + r, y + r], fill=(60, 170, 60) if k == len(trail) - 1 else (150, 210, 150))
    gx, gy = px(ep.goal)
    r = p.goal_tolerance * PX_PER_M
    d.ellipse([gx - r, gy - r, gx + r, gy + r], fill=(240, 200, 0), outline=(120, 90, 0))
    d.polygon([px(c) for c in env.robot.corners()], fill=(30, 90, 200))
    x, y, yaw = env.robot.pose
    tip = (x + 0.8 * np.cos(yaw), y + 0.8 * np.sin(yaw))
    d.line([px((x, y)), px(tip)], fill=(220, 30, 30), width=3)

    costmap = env.sensor.costmap(env.last_ranges)
    inset = Image.fromarray(costmap).resize((INSET, INSET), Image.NEAREST)
    img.paste(inset, (size + 4, 4))
    d.rectangle([size + 3, 3, size + INSET + 4, INSET + 4], outline=(0, 0, 200))
    return np.asarray(img)
