"""`ldp-hub demo`: the main job on embedded defaults (local files, no network, no GPU).

It rolls the reference controller out on fixed test episodes of all four scenarios and
writes a report: the metrics table in the paper's format, metrics.json, and one animated
GIF per scenario. It prints the report's path.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import imageio.v2 as imageio
from tqdm import tqdm

from lerobot_env_ldp import SCENARIOS
from lerobot_env_ldp.sim.scenarios import check_scenario

from .experts.pure_pursuit import PurePursuit
from .metrics import markdown_table, summarize
from .rollout import run_episodes

log = logging.getLogger(__name__)


@dataclass
class DemoConfig:
    output_dir: Path = Path("outputs/demo")
    scenarios: list[str] = field(default_factory=lambda: list(SCENARIOS))
    episodes: int = 20  # test episodes per scenario
    gif_seed: int = 0  # which episode of each scenario is animated


def main(argv: list[str]) -> int:
    cfg = draccus.parse(DemoConfig, args=argv)
    for sc in cfg.scenarios:
        check_scenario(sc)
    if cfg.episodes <= 0:
        raise SystemExit(f"--episodes must be positive, got {cfg.episodes}")
    cfg.output_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    controller = PurePursuit()
    rows, gifs = {}, {}
    with tqdm(total=cfg.episodes * len(cfg.scenarios), desc="demo episodes", unit="ep") as bar:
        for sc in cfg.scenarios:
            rollouts = run_episodes(sc, range(cfg.episodes), controller, record_seeds={cfg.gif_seed}, progress=bar)
            rows[f"reference controller, {sc}"] = summarize([r.result for r in rollouts])
            frames = next(r.frames for r in rollouts if r.frames is not None)
            gif = cfg.output_dir / f"{sc}.gif"
            imageio.mimsave(gif, frames[::1], duration=1000 / 2.5 / 4, loop=0)  # 4x real time
            gifs[sc] = gif.name
    table = markdown_table(rows, title="controller, scenario")
    wall = time.perf_counter() - start
    report = cfg.output_dir / "report.md"
    lines = [
        "# ldp-hub demo report",
        "",
        f"Reference controller (pure pursuit on the A* path with a costmap safety check), {cfg.episodes} "
        "test episodes per scenario (seeds 0..n-1). Rates with Wilson 95% intervals; time over successful "
        "episodes and SPL (Anderson et al. 2018) with bootstrap 95% intervals.",
        "",
        table,
        "",
        f"Wall time: {wall:.1f} s. Reproduce: `ldp-hub demo --episodes={cfg.episodes}`.",
        "",
    ]
    lines += [f"## {sc}\n\n![{sc}]({name})\n" for sc, name in gifs.items()]
    report.write_text("\n".join(lines))
    (cfg.output_dir / "metrics.json").write_text(json.dumps(rows, indent=2))
    print(table)
    print(f"report: {report.resolve()}")
    return 0
