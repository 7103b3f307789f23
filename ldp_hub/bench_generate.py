"""`ldp-hub bench-generate`: time dataset generation and extrapolate to paper scale.

Runs `ldp-hub generate` on a subset (default: 3 training scenarios x 2 preferences x 10
episodes) into a temporary root, then prints episodes per minute, frames per second, peak
resident memory (the writer process and, separately, the largest worker), the dataset's
size on disk, and the extrapolated time and size of the paper-scale dataset (6000 episodes)
at the measured rate. The extrapolation is linear in episodes; it says so in its output.
"""

from __future__ import annotations

import json
import os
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
    loader_root: str | None = None  # instead of generating: time LeRobot's loader on this dataset
    loader_items: int = 200  # items per loader measurement


def _dir_size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def bench(cfg: BenchGenerateConfig) -> dict:
    from .generate import GenerateConfig, generate

    tmp = Path(tempfile.mkdtemp(prefix="ldp_bench_gen_"))
    root = tmp / "ds"
    gcfg = GenerateConfig(scenarios=cfg.scenarios, preferences=cfg.preferences, episodes=cfg.episodes,
                          root=str(root), repo_id="bench/ldp_nav", workers=cfg.workers, progress=True)
    def cpu_s() -> float:
        me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime

    c0 = cpu_s()
    t0 = time.perf_counter()
    generate(gcfg)
    wall = time.perf_counter() - t0
    cpu = cpu_s() - c0  # writer + (reaped) workers: robust to other load on a shared machine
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
        "cpu_s": cpu, "cpu_s_per_episode": cpu / n_ep,
        "paper_scale_minutes_on_2_free_cores": PAPER_EPISODES * cpu / n_ep / 2 / 60,
        "load_average_1min_at_end": os.getloadavg()[0],
    }
    if cfg.keep_dataset:
        shutil.copytree(root, cfg.keep_dataset, dirs_exist_ok=False)
    shutil.rmtree(tmp, ignore_errors=True)
    return result


LDP_WINDOWS = {  # To = 2 observations, T = 8 actions, 0.4 s apart
    "observation.images.costmap": [-0.4, 0.0],
    "observation.state": [-0.4, 0.0],
    "observation.environment_state": [-0.4, 0.0],
    "action": [round(0.4 * i, 1) for i in range(-1, 7)],
}


def bench_loader(root: str, items: int = 200, workers: tuple[int, ...] = (0, 2)) -> list[dict]:
    """Items per second of LeRobotDataset with LDP's windows, LeRobot's reader against
    lerobot_policy_ldp.fast_loader (installed by LdpPolicy), through a torch DataLoader (batch 1, shuffled with a
    fixed seed) with 0 and 2 workers; the first 5 % of items are warm-up."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from .hub import install_fast_loader, uninstall_fast_loader

    rows = []
    for variant in ("lerobot", "fast"):
        (install_fast_loader if variant == "fast" else uninstall_fast_loader)()
        for nw in workers:
            ds = LeRobotDataset("bench/loader", root=root, delta_timestamps=LDP_WINDOWS)
            gen = torch.Generator().manual_seed(0)
            dl = torch.utils.data.DataLoader(ds, batch_size=1, shuffle=True, generator=gen, num_workers=nw,
                                             persistent_workers=False)
            warm = max(1, items // 20)
            it = iter(dl)
            for _ in range(warm):
                next(it)
            t0 = time.perf_counter()
            for _ in range(items):
                next(it)
            dt = time.perf_counter() - t0
            rows.append({"reader": variant, "num_workers": nw, "items": items, "items_per_s": items / dt,
                         "ms_per_item": 1000 * dt / items})
            del it, dl
    uninstall_fast_loader()
    return rows


def main(argv: list[str] | None = None) -> int:
    cfg = draccus.parse(BenchGenerateConfig, args=sys.argv[1:] if argv is None else argv)
    if cfg.loader_root:
        rows = bench_loader(cfg.loader_root, cfg.loader_items)
        print(f"{'reader':<8} {'workers':>7} {'items/s':>8} {'ms/item':>8}")
        for r in rows:
            print(f"{r['reader']:<8} {r['num_workers']:>7} {r['items_per_s']:>8.1f} {r['ms_per_item']:>8.1f}")
        if cfg.output:
            Path(cfg.output).write_text(json.dumps(rows, indent=2))
        return 0
    r = bench(cfg)
    print(f"generated {r['episodes']} episodes ({r['frames']} frames) with {r['workers']} worker(s) in {r['wall_s']:.1f} s")
    print(f"  {r['episodes_per_min']:.1f} episodes/min, {r['frames_per_s']:.1f} frames/s, expert success {r['expert_success_rate']:.1%} of {r['attempts']} attempts")
    print(f"  peak memory: writer {r['peak_rss_writer_mb']:.0f} MB, largest worker {r['peak_rss_largest_worker_mb']:.0f} MB")
    print(f"  dataset {r['dataset_bytes'] / 1e6:.1f} MB ({r['bytes_per_frame']:.0f} B/frame)")
    print(f"  extrapolated (linear in episodes, NOT measured): paper scale {r['paper_scale_episodes']} episodes "
          f"in {r['paper_scale_minutes_extrapolated']:.0f} min at this wall-clock rate, {r['paper_scale_gb_extrapolated']:.2f} GB")
    print(f"  CPU time {r['cpu_s_per_episode']:.2f} s per episode (writer + workers): paper scale in "
          f"{r['paper_scale_minutes_on_2_free_cores']:.0f} min on 2 otherwise idle cores (load average now "
          f"{r['load_average_1min_at_end']:.1f})")
    if cfg.output:
        Path(cfg.output).parent.mkdir(parents=True, exist_ok=True)
        Path(cfg.output).write_text(json.dumps(r, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
