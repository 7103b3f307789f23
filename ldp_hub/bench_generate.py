"""`ldp-hub bench-generate`: time dataset generation and extrapolate to paper scale.

Runs `ldp-hub generate` on a subset (default: 3 training scenarios x 2 preferences x 10
episodes) into a temporary root, then prints episodes per minute, frames per second, peak
resident memory (the writer process and, separately, the largest worker), the dataset's
size on disk, and the extrapolated time and size of the paper-scale dataset (6000 episodes)
at the measured rate. The extrapolation is linear in episodes; it says so in its output.
"""

from __future__ import annotations

import json
import resource
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import draccus

PAPER_EPISODES = 3 * 2 * 1000


@dataclass
class BenchGenerateConfig:
    scenarios: list[str] = field(default_factory=lambda: ["static", "dynamic", "maze"])
    preferences: list[str] = field(default_factory=lambda: ["local", "global"])
    episodes: int = 10  # per (scenario, preference)
    workers: int = 2
    output: str | None = None  # JSON path
    keep_dataset: str | None = None  # copy the generated dataset here


def _dir_size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def bench(cfg: BenchGenerateConfig) -> dict:
    from .generate import GenerateConfig, generate

    tmp = Path(tempfile.mkdtemp(prefix="ldp_bench_gen_"))
    root = tmp / "ds"
    gcfg = GenerateConfig(scenarios=cfg.scenarios, preferences=cfg.preferences, episodes=cfg.episodes,
                          root=str(root), repo_id="bench/ldp_nav", workers=cfg.workers, progress=True)
    t0 = time.perf_counter()
    generate(gcfg)
    wall = time.perf_counter() - t0
    sidecar = json.loads((root / "meta" / "ldp_generation.json").read_text())
    info = json.loads((root / "meta" / "info.json").read_text())
    n_ep, n_frames = info["total_episodes"], info["total_frames"]
    size = _dir_size(root)
    self_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    child_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    rate = n_ep / wall * 60
    result = {
        "episodes": n_ep, "frames": n_frames, "workers": cfg.workers, "wall_s": wall,
        "episodes_per_min": rate, "frames_per_s": n_frames / wall,
        "attempts": sidecar["attempts_total"], "expert_success_rate": sidecar["successes_total"] / sidecar["attempts_total"],
        "peak_rss_writer_mb": self_mb, "peak_rss_largest_worker_mb": child_mb,
        "dataset_bytes": size, "bytes_per_frame": size / n_frames,
        "paper_scale_episodes": PAPER_EPISODES,
        "paper_scale_minutes_extrapolated": PAPER_EPISODES / rate,
        "paper_scale_gb_extrapolated": size / n_ep * PAPER_EPISODES / 1e9,
    }
    if cfg.keep_dataset:
        shutil.copytree(root, cfg.keep_dataset, dirs_exist_ok=False)
    shutil.rmtree(tmp, ignore_errors=True)
    return result


def main(argv: list[str] | None = None) -> int:
    cfg = draccus.parse(BenchGenerateConfig, args=sys.argv[1:] if argv is None else argv)
    r = bench(cfg)
    print(f"generated {r['episodes']} episodes ({r['frames']} frames) with {r['workers']} worker(s) in {r['wall_s']:.1f} s")
    print(f"  {r['episodes_per_min']:.1f} episodes/min, {r['frames_per_s']:.1f} frames/s, expert success {r['expert_success_rate']:.1%} of {r['attempts']} attempts")
    print(f"  peak memory: writer {r['peak_rss_writer_mb']:.0f} MB, largest worker {r['peak_rss_largest_worker_mb']:.0f} MB")
    print(f"  dataset {r['dataset_bytes'] / 1e6:.1f} MB ({r['bytes_per_frame']:.0f} B/frame)")
    print(f"  extrapolated (linear in episodes, NOT measured): paper scale {r['paper_scale_episodes']} episodes "
          f"in {r['paper_scale_minutes_extrapolated']:.0f} min, {r['paper_scale_gb_extrapolated']:.2f} GB")
    if cfg.output:
        Path(cfg.output).parent.mkdir(parents=True, exist_ok=True)
        Path(cfg.output).write_text(json.dumps(r, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
