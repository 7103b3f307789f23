"""`ldp-hub demo`: the whole pipeline on embedded defaults (local files, no network, no GPU).

1. generates a small two-preference expert dataset (static, dynamic, maze) with its card;
2. evaluates the shipped pretrained LDP (fast sampler; and with candidate plans, a departure
   from the paper), the global expert and the reference controller on all four scenarios with
   the benchmark harness (same seeds for all);
3. writes a report (Markdown: the table, the bar charts, the trajectory overlays and a GIF
   per scenario) and prints its path.
Without a shipped checkpoint (a source checkout before training) the LDP row is skipped and
the report says so.
"""

from __future__ import annotations

import logging
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import draccus

from lerobot_env_ldp import SCENARIOS

from .benchmark import BenchmarkConfig, run as run_benchmark
from .pretrained import CANDIDATE_PLANS, PRETRAINED_LDP, overrides_text, pretrained_spec

log = logging.getLogger(__name__)


@dataclass
class DemoConfig:
    output_dir: Path = Path("outputs/demo")
    episodes: int = 12  # test episodes per scenario and policy
    dataset_episodes: int = 2  # per (scenario, preference) of the small dataset
    workers: int = 2
    scenarios: list[str] = field(default_factory=lambda: list(SCENARIOS))
    with_candidates: bool = True  # the shipped LDP also with candidate plans (a departure from the paper)
    with_expert: bool = True
    with_reference: bool = True


def policies_text(has_ldp: bool, with_candidates: bool) -> str:
    if not has_ldp:
        return ("**No shipped LDP checkpoint was found in ldp_hub/pretrained/ldp: its row is missing.** "
                "Policies: the global-preference MPPI expert and the reference controller.")
    ldp = "the shipped pretrained LDP (fast sampler)"
    if with_candidates:
        ldp += f", the same with candidate plans (`{overrides_text(CANDIDATE_PLANS)}`, a departure from the paper)"
    return f"Policies: {ldp}, the global-preference MPPI expert and the reference controller."


def main(argv: list[str]) -> int:
    cfg = draccus.parse(DemoConfig, args=argv)
    if cfg.episodes <= 0 or cfg.dataset_episodes <= 0:
        raise ValueError(f"--episodes and --dataset_episodes must be positive, got {cfg.episodes}, {cfg.dataset_episodes}")
    start = time.perf_counter()
    out = cfg.output_dir
    out.mkdir(parents=True, exist_ok=True)

    from .generate import GenerateConfig, generate

    data_root = out / "dataset"
    t0 = time.perf_counter()
    generate(GenerateConfig(episodes=cfg.dataset_episodes, root=str(data_root), repo_id="local/ldp_nav_demo",
                            workers=cfg.workers, overwrite=data_root.exists()))
    gen_s = time.perf_counter() - t0

    policies = []
    has_ldp = (PRETRAINED_LDP / "config.json").exists()
    if has_ldp:
        policies.append(pretrained_spec(fast=True))
        if cfg.with_candidates:
            policies.append(pretrained_spec(fast=True, candidates=True))
    if cfg.with_expert:
        policies.append("expert:global")
    if cfg.with_reference:
        policies.append("pure_pursuit")
    bench_dir = out / "benchmark"
    if bench_dir.exists():
        shutil.rmtree(bench_dir)
    bench = BenchmarkConfig(policies=policies, scenarios=cfg.scenarios, episodes=cfg.episodes, batch_size=cfg.episodes,
                            workers=cfg.workers, gif_seeds=[0], overlay_seed=0, output_dir=bench_dir)
    run_benchmark(bench)
    wall = time.perf_counter() - start

    table = (bench_dir / "table.md").read_text()
    lines = [
        "# ldp-hub demo report",
        "",
        f"Everything below was produced by `ldp-hub demo` in {wall:.0f} s on this machine "
        f"(dataset generation {gen_s:.0f} s).",
        "",
        "## Dataset",
        "",
        f"A small two-preference expert dataset: `{data_root}` ({cfg.dataset_episodes} episodes per scenario and "
        "preference), LeRobotDataset v3; its card is [dataset/README.md](dataset/README.md). Load it with "
        f"`LeRobotDataset('local/ldp_nav_demo', root='{data_root}')`.",
        "",
        "## Evaluation",
        "",
        policies_text(has_ldp, cfg.with_candidates),
        "",
        table.replace("### ", "### scenario: "),
        "",
        "## Plots",
        "",
    ]
    lines += [f"![{m}](benchmark/bar_{m}.png)" for m in ("success", "collision", "stuck", "time", "spl")]
    lines += ["", "## Episodes", ""]
    for sc in cfg.scenarios:
        lines.append(f"### {sc}\n\n![overlay {sc}](benchmark/overlay_{sc}.png)\n")
        for g in sorted(p.name for p in bench_dir.glob(f"gif_*_{sc}_0.gif")):
            lines.append(f"![{g}](benchmark/{g})")
        lines.append("")
    report = out / "report.md"
    report.write_text("\n".join(lines))
    print(f"report: {report.resolve()}")
    return 0
