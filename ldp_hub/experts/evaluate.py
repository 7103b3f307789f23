"""Measure experts on the test split: `python -m ldp_hub.experts.evaluate --episodes=200`.

Prints one row per (scenario, preference): success, collision and stuck rates, mean time
of successful episodes, SPL (Anderson et al. 2018: S * l / max(p, l), l the shortest
feasible path), path length, and writes the rows as JSON.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import sys
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import numpy as np

from lerobot_env_ldp.sim.scenarios import check_scenario, check_split

from ..recorder import make_env, run_episode
from . import PREFERENCES, make_expert

log = logging.getLogger(__name__)


@dataclass
class EvaluateConfig:
    scenarios: list[str] = field(default_factory=lambda: ["static", "dynamic", "maze", "zigzag"])
    preferences: list[str] = field(default_factory=lambda: list(PREFERENCES))
    episodes: int = 200
    split: str = "test"
    expert: str = "mppi"
    expert_options: dict = field(default_factory=dict)  # e.g. {arrival_radius: 0.3} (MPPIConfig fields)
    workers: int = 1
    output: str | None = None  # JSON path


def _run(job):
    scenario, preference, split, expert_kind, options, start, stop = job
    env = make_env(scenario, split)
    expert = make_expert(expert_kind, preference, **options)
    out = []
    for k in range(start, stop):
        r = run_episode(env, expert, scenario, preference, k, record=False)
        out.append((r.outcome, r.elapsed_time, r.path_length, r.shortest_path_length, r.spl))
    return scenario, preference, out


def summarize(results: list[tuple]) -> dict:
    outcomes = [r[0] for r in results]
    ok = [r for r in results if r[0] == "success"]
    n = len(results)
    return {
        "episodes": n,
        "success": outcomes.count("success") / n,
        "collision": outcomes.count("collision") / n,
        "stuck": outcomes.count("stuck") / n,
        "time_s": float(np.mean([r[1] for r in ok])) if ok else float("nan"),
        "path_m": float(np.mean([r[2] for r in ok])) if ok else float("nan"),
        "spl": float(np.mean([r[4] for r in results])),
    }


def evaluate(cfg: EvaluateConfig) -> list[dict]:
    """Jobs of `chunk` episodes, ordered chunk-major so that every (scenario, preference)
    advances together; the JSON output is rewritten after each job (partial rows say how
    many episodes they hold). The settings are checked here, before any worker starts."""
    if cfg.episodes < 1:
        raise ValueError(f"--episodes={cfg.episodes}: expected at least 1")
    check_split(cfg.split)
    for s in cfg.scenarios:
        check_scenario(s)
    for p in cfg.preferences:
        make_expert(cfg.expert, p, **cfg.expert_options)
    chunk = 10
    jobs = [(s, p, cfg.split, cfg.expert, cfg.expert_options, a, min(a + chunk, cfg.episodes))
            for a in range(0, cfg.episodes, chunk) for s in cfg.scenarios for p in cfg.preferences]
    collected: dict[tuple, list] = {(s, p): [] for s in cfg.scenarios for p in cfg.preferences}
    rows: list[dict] = []
    with mp.get_context("spawn").Pool(cfg.workers) if cfg.workers > 1 else _Serial() as pool:
        for scenario, preference, out in pool.imap(_run, jobs):
            collected[(scenario, preference)].extend(out)
            rows = [{"scenario": s, "preference": p, **summarize(v)} for (s, p), v in collected.items() if v]
            if cfg.output:
                Path(cfg.output).parent.mkdir(parents=True, exist_ok=True)
                Path(cfg.output).write_text(json.dumps(rows, indent=2))
    return rows


class _Serial:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def imap(self, fn, jobs):
        return map(fn, jobs)


def format_table(rows: list[dict]) -> str:
    head = f"{'scenario':<9} {'pref':<7} {'n':>4} {'succ':>6} {'coll':>6} {'stuck':>6} {'time_s':>7} {'path_m':>7} {'SPL':>6}"
    lines = [head]
    for r in rows:
        lines.append(f"{r['scenario']:<9} {r['preference']:<7} {r['episodes']:>4} {r['success']:>6.3f} {r['collision']:>6.3f} "
                     f"{r['stuck']:>6.3f} {r['time_s']:>7.1f} {r['path_m']:>7.2f} {r['spl']:>6.3f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    cfg = draccus.parse(EvaluateConfig, args=sys.argv[1:] if argv is None else argv)
    try:
        rows = evaluate(cfg)
    except ValueError as err:
        print(f"experts.evaluate: {err}")
        return 2
    print(format_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
