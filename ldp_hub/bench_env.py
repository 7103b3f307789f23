"""`ldp-hub bench-env`: time one env.step with its full observation, per scenario.

The robot is driven by the reference controller (so trajectories are realistic) and the
env's own per-step timers split each step into physics (kinematic sub-steps + pymunk
collision queries), pedestrians (ORCA), costmap (laser + rasterisation) and global path
(grid update + A* + string pulling). The controller's own time is not counted. In the same
run the laser is also timed against two baselines on the same scans: a dense beams x shapes
broadcast (the usual vectorised lidar) and pymunk's per-ray segment query. Medians over all
steps; prints a Markdown table and writes JSON.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the target says

import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from dataclasses import asdict, dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402

import draccus  # noqa: E402
import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import pymunk  # noqa: E402
from tqdm import tqdm  # noqa: E402

from ldp_hub.experts.pure_pursuit import PurePursuit  # noqa: E402
from lerobot_env_ldp import GYM_IDS, SCENARIOS  # noqa: E402
from lerobot_env_ldp.sim.world import CAT_PEDESTRIAN, CAT_STATIC  # noqa: E402

COMPONENTS = ("physics", "pedestrians", "costmap", "global_path", "total")


@dataclass
class BenchEnvConfig:
    scenarios: list[str] = field(default_factory=lambda: list(SCENARIOS))
    episodes: int = 10  # test-split episodes per scenario (seeds 0..episodes-1)
    laser_baseline_scans: int = 30  # scans per scenario timed against the baselines
    output: Path = Path("outputs/bench_env.json")


def dense_rays(origin, heading, n_beams, segments, circles, max_range):
    """Baseline: every beam against every shape in one broadcast."""
    ang = heading + np.arange(n_beams) * (2 * np.pi / n_beams)
    d = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    p = segments[:, :2] - origin
    e = segments[:, 2:] - segments[:, :2]
    denom = d[:, :1] * e[None, :, 1] - d[:, 1:] * e[None, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (p[:, 0] * e[:, 1] - p[:, 1] * e[:, 0])[None] / denom
        u = (p[None, :, 0] * d[:, 1:] - p[None, :, 1] * d[:, :1]) / denom
    r = np.where((t > 0) & (u >= 0) & (u <= 1), t, max_range).min(axis=1)
    oc = origin - circles[:, :2]
    b = d @ oc.T
    disc = b**2 - ((oc**2).sum(1) - circles[:, 2] ** 2)[None]
    with np.errstate(invalid="ignore"):
        tc = -b - np.sqrt(disc)
    tc = np.where((disc >= 0) & (tc > 0), tc, max_range)
    return np.minimum(r, tc.min(axis=1) if len(circles) else max_range)


def pymunk_rays(space, origin, heading, n_beams, max_range):
    """Baseline: one pymunk segment query per beam (the robot's own shape is filtered out)."""
    out = np.full(n_beams, max_range)
    filt = pymunk.ShapeFilter(mask=CAT_STATIC | CAT_PEDESTRIAN)
    o = (float(origin[0]), float(origin[1]))
    for k in range(n_beams):
        a = heading + k * 2 * np.pi / n_beams
        hit = space.segment_query_first(o, (o[0] + max_range * np.cos(a), o[1] + max_range * np.sin(a)), 0.0, filt)
        if hit is not None:
            out[k] = hit.alpha * max_range
    return out


def _median_ms(values) -> float:
    return 1e3 * statistics.median(values)


def bench_scenario(scenario: str, cfg: BenchEnvConfig) -> dict:
    env = gym.make(GYM_IDS[scenario], split="test")
    controller = PurePursuit()
    timings = {k: [] for k in COMPONENTS}
    laser = {"ours": [], "dense_broadcast": [], "pymunk_per_ray": []}
    for seed in tqdm(range(cfg.episodes), desc=f"bench-env {scenario}", unit="ep", leave=False):
        obs, info = env.reset(seed=seed)
        controller.reset()
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(controller.act(obs, info))
            done = term or trunc
            for k in COMPONENTS:
                timings[k].append(env.unwrapped.last_step_timings[k])
            u = env.unwrapped
            if len(laser["ours"]) < cfg.laser_baseline_scans:
                pose, seg = u.robot.pose, u.episode.world.segments
                circ = np.concatenate([u.episode.world.circles, u.crowd.circles])
                for name, fn in (
                    ("ours", lambda: u.sensor.scan(pose, seg, circ)),
                    ("dense_broadcast", lambda: dense_rays(pose[:2], pose[2], u.sensor.n_beams, seg, circ, u.sensor.max_range)),
                    ("pymunk_per_ray", lambda: pymunk_rays(u.episode.world.space, pose[:2], pose[2], u.sensor.n_beams, u.sensor.max_range)),
                ):
                    t0 = time.perf_counter()
                    fn()
                    laser[name].append(time.perf_counter() - t0)
    row = {f"{k}_ms": _median_ms(v) for k, v in timings.items()}
    row["steps"] = len(timings["total"])
    row["steps_per_s"] = 1e3 / row["total_ms"]
    if laser["ours"]:
        row["laser_ms"] = {k: _median_ms(v) for k, v in laser.items()}
        row["laser_speedup_vs_dense"] = row["laser_ms"]["dense_broadcast"] / row["laser_ms"]["ours"]
        row["laser_speedup_vs_pymunk"] = row["laser_ms"]["pymunk_per_ray"] / row["laser_ms"]["ours"]
    return row


def format_table(results: dict) -> str:
    head = "| scenario | physics ms | pedestrians ms | costmap ms | global path ms | step ms (median) | steps/s | laser x dense | laser x pymunk |"
    lines = [head, "|" + "---|" * 9]
    for sc, r in results.items():
        dense = f"{r['laser_speedup_vs_dense']:.1f}" if "laser_ms" in r else "-"
        pm = f"{r['laser_speedup_vs_pymunk']:.1f}" if "laser_ms" in r else "-"
        lines.append(
            f"| {sc} | {r['physics_ms']:.3f} | {r['pedestrians_ms']:.3f} | {r['costmap_ms']:.3f} | "
            f"{r['global_path_ms']:.3f} | {r['total_ms']:.3f} | {r['steps_per_s']:.0f} | {dense} | {pm} |"
        )
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    cfg = draccus.parse(BenchEnvConfig, args=argv)
    from lerobot_env_ldp.sim.scenarios import check_scenario

    for sc in cfg.scenarios:
        check_scenario(sc)
    if cfg.episodes <= 0:
        raise ValueError(f"--episodes must be positive, got {cfg.episodes}")
    results = {sc: bench_scenario(sc, cfg) for sc in cfg.scenarios}
    table = format_table(results)
    print(table)
    print("(component medians are taken separately, so they need not add up to the step median;"
          " 'laser x' columns: how many times faster our laser is than each baseline on the same scans)")
    cfg.output.parent.mkdir(parents=True, exist_ok=True)
    meta = {"python": platform.python_version(), "machine": platform.machine(), "processor": platform.processor(),
            "omp_num_threads": os.environ.get("OMP_NUM_THREADS"), "config": {k: str(v) for k, v in asdict(cfg).items()}}
    cfg.output.write_text(json.dumps({"results": results, "meta": meta}, indent=2))
    print(f"wrote {cfg.output}")
    return 0
