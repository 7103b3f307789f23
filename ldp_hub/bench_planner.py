"""`ldp-hub bench-planner`: how fast LDP plans, per sampler and U-Net size, on the CPU.

Measures, in one process (so every row shares the machine state of its baseline):
  - ms per plan at batch 1 on one CPU thread (a plan = costmap encoding of the To frames plus the
    whole guided denoising loop, i.e. `LdpPolicy.predict_action_chunk`);
  - plans per second at batch 64 (`--batch64_threads` threads, default 1: the machines are shared);
  - for DDPM-100 and DDIM with 20, 10, 5, 2 and 1 steps, for the default ("small") and the
    original U-Net, with the configured guidance omega (two branches in one batched U-Net call)
    and, at batch 1, also with omega = 1 (one branch: the fastest setting);
  - training samples per second (forward + backward + AdamW + EMA on a synthetic batch; data
    loading excluded) per U-Net size.
The paper's setting (DDPM-100, original U-Net, guidance on) is the baseline of every ratio:
`speedup` = baseline time / row time. Medians over `--repeats` runs. Random weights: the cost of
a plan does not depend on their values. Prints a Markdown table and writes JSON.

    ldp-hub bench-planner --output=bench_planner.json --repeats=5
    ldp-hub bench-planner --quick=true        # fewer repeats, batch 64 only for DDIM <= 10 steps
"""

from __future__ import annotations

import json
import logging
import os
import platform
import statistics
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import draccus

logger = logging.getLogger(__name__)

SETTINGS: tuple[tuple[str, int], ...] = (("DDPM", 100), ("DDIM", 20), ("DDIM", 10), ("DDIM", 5), ("DDIM", 2), ("DDIM", 1))
PAPER = ("original", "DDPM", 100)
TARGET_MS = 10.0


@dataclass
class BenchPlannerConfig:
    output: str = "bench_planner.json"  # JSON path
    repeats: int = 5  # timed plans per batch-1 setting (median reported)
    repeats_batch64: int = 1  # timed plans per batch-64 setting
    quick: bool = False  # repeats 3; batch 64 only for DDIM <= 10 steps; 3 training steps
    unet_sizes: list[str] = field(default_factory=lambda: ["small", "original"])
    guidance_scale: float = 1.5  # omega of the guided rows (the config default)
    omega_one_rows: bool = True  # also time omega = 1 at batch 1
    batch: int = 64
    batch64_threads: int = 1
    train_batch: int = 64
    train_steps: int = 5  # timed training steps per U-Net size (after one warm-up)
    seed: int = 0
    # also time the small U-Net with torch.compile (config.compile_model) for DDIM <= 5 at batch 1;
    # compilation (minutes on a small CPU, one graph per batch shape) is excluded from the times
    compile: bool = False


def _features():
    from lerobot.configs import FeatureType, PolicyFeature

    inputs = {
        "observation.images.costmap": PolicyFeature(type=FeatureType.VISUAL, shape=(3, 84, 84)),
        "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(5,)),
        "observation.environment_state": PolicyFeature(type=FeatureType.ENV, shape=(8,)),
    }
    return inputs, {"action": PolicyFeature(type=FeatureType.ACTION, shape=(2,))}


def _obs(batch: int, n_obs: int, generator):
    import torch

    levels = torch.tensor([0.0, 100 / 255, 200 / 255, 1.0])
    lead = (batch, n_obs)
    costmap = levels[torch.randint(0, 4, (*lead, 1, 84, 84), generator=generator)].expand(*lead, 3, 84, 84)
    return {
        "observation.images.costmap": costmap.contiguous(),
        "observation.state": torch.rand(*lead, 5, generator=generator) * 2 - 1,
        "observation.environment_state": torch.rand(*lead, 8, generator=generator) * 2 - 1,
    }


def _make_policy(unet_size: str, seed: int):
    import torch
    from lerobot_policy_ldp import LdpConfig
    from lerobot_policy_ldp.modeling_ldp import LdpPolicy

    inputs, outputs = _features()
    torch.manual_seed(seed)
    cfg = LdpConfig(device="cpu", input_features=inputs, output_features=outputs, unet_size=unet_size, push_to_hub=False)
    return LdpPolicy(cfg).eval()


def _time_plans(policy, obs, sampler: str, steps: int, omega: float, repeats: int, seed: int):
    """(wall ms, process CPU ms) per plan. With one thread, CPU time is the plan's own work and
    wall time adds whatever other processes on a shared machine took from it."""
    import torch

    c = policy.config
    c.sampler, c.num_inference_steps, c.guidance_scale = sampler, steps, omega
    gen = torch.Generator().manual_seed(seed)
    wall, cpu = [], []
    for _ in range(repeats):
        policy.reset()
        t0, c0 = time.perf_counter(), time.process_time()
        policy.predict_action_chunk(obs, generator=gen)
        wall.append((time.perf_counter() - t0) * 1000.0)
        cpu.append((time.process_time() - c0) * 1000.0)
    return wall, cpu


def _time_training(policy, batch_size: int, steps: int, seed: int) -> list[float]:
    import torch

    gen = torch.Generator().manual_seed(seed)
    batch = _obs(batch_size, policy.config.n_obs_steps, gen)
    batch["action"] = torch.rand(batch_size, policy.config.horizon, 2, generator=gen) * 2 - 1
    batch["action_is_pad"] = torch.zeros(batch_size, policy.config.horizon, dtype=torch.bool)
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4, betas=(0.95, 0.999), weight_decay=1e-6)
    policy.train()
    times = []
    for i in range(steps + 1):
        t0 = time.perf_counter()
        loss, _ = policy.forward(batch)
        loss.backward()
        opt.step()
        opt.zero_grad()
        policy.update()
        if i:  # the first step is a warm-up
            times.append(time.perf_counter() - t0)
    policy.eval()
    return times


def run(cfg: BenchPlannerConfig) -> dict:
    import torch
    from tqdm import tqdm

    if cfg.quick:
        cfg.repeats, cfg.train_steps = min(cfg.repeats, 3), min(cfg.train_steps, 3)
    if cfg.repeats < 1 or cfg.repeats_batch64 < 1 or cfg.batch < 1:
        raise ValueError(f"repeats={cfg.repeats}, repeats_batch64={cfg.repeats_batch64}, batch={cfg.batch} must be >= 1")
    if PAPER[0] not in cfg.unet_sizes:
        raise ValueError(f"unet_sizes={cfg.unet_sizes} must include 'original': the paper setting is the baseline")
    omegas_b1 = [cfg.guidance_scale] + ([1.0] if cfg.omega_one_rows and cfg.guidance_scale != 1.0 else [])
    gen = torch.Generator().manual_seed(cfg.seed)
    obs1, obs64 = _obs(1, 2, gen), _obs(cfg.batch, 2, gen)

    rows, training = [], []
    jobs = [(u, s, n) for u in cfg.unet_sizes for s, n in SETTINGS]
    bar = tqdm(total=len(jobs) * (len(omegas_b1) + 1) + len(cfg.unet_sizes), desc="bench-planner", unit="setting")
    for unet in cfg.unet_sizes:
        policy = _make_policy(unet, cfg.seed)
        params = policy.num_parameters()
        # batch 1, one thread
        torch.set_num_threads(1)
        _time_plans(policy, obs1, "DDIM", 2, cfg.guidance_scale, 2, cfg.seed)  # warm-up
        for sampler, steps in SETTINGS:
            for omega in omegas_b1:
                t, cpu = _time_plans(policy, obs1, sampler, steps, omega, cfg.repeats, cfg.seed)
                rows.append(dict(unet=unet, params=params["total_trainable"], unet_params=params["unet"],
                                 sampler=sampler, steps=steps, omega=omega, batch=1, threads=1, compiled=False,
                                 ms_median=statistics.median(t), cpu_ms_median=statistics.median(cpu),
                                 ms_all=t))
                bar.update(1)
        if cfg.compile and unet == "small":
            policy.config.compile_model = True
            for omega in omegas_b1:
                t0 = time.perf_counter()
                _time_plans(policy, obs1, "DDIM", 1, omega, 2, cfg.seed)  # compiles this batch shape
                compile_s = time.perf_counter() - t0
                for sampler, steps in SETTINGS:
                    if sampler == "DDPM" or steps > 5:
                        continue
                    t, cpu = _time_plans(policy, obs1, sampler, steps, omega, cfg.repeats, cfg.seed)
                    rows.append(dict(unet=unet, params=params["total_trainable"], unet_params=params["unet"],
                                     sampler=sampler, steps=steps, omega=omega, batch=1, threads=1,
                                     compiled=True, compile_s=compile_s, ms_median=statistics.median(t),
                                     cpu_ms_median=statistics.median(cpu), ms_all=t))
            policy.config.compile_model = False
        # batch B
        torch.set_num_threads(cfg.batch64_threads)
        _time_plans(policy, obs64, "DDIM", 1, cfg.guidance_scale, 1, cfg.seed)  # warm-up
        for sampler, steps in SETTINGS:
            if cfg.quick and (sampler == "DDPM" or steps > 10):
                bar.update(1)
                continue
            t, cpu = _time_plans(policy, obs64, sampler, steps, cfg.guidance_scale, cfg.repeats_batch64, cfg.seed)
            med = statistics.median(t)
            rows.append(dict(unet=unet, params=params["total_trainable"], unet_params=params["unet"],
                             sampler=sampler, steps=steps, omega=cfg.guidance_scale, batch=cfg.batch,
                             threads=cfg.batch64_threads, compiled=False, ms_median=med,
                             cpu_ms_median=statistics.median(cpu), ms_all=t,
                             plans_per_s=cfg.batch * 1000.0 / med))
            bar.update(1)
        # training
        torch.set_num_threads(cfg.batch64_threads)
        tt = _time_training(policy, cfg.train_batch, cfg.train_steps, cfg.seed)
        training.append(dict(unet=unet, params=params["total_trainable"], batch=cfg.train_batch,
                             threads=cfg.batch64_threads, s_per_step_median=statistics.median(tt),
                             samples_per_s=cfg.train_batch / statistics.median(tt), s_all=tt))
        bar.update(1)
        del policy
    bar.close()

    def baseline(batch: int):
        for r in rows:
            if (r["unet"], r["sampler"], r["steps"], r["batch"], r["omega"]) == (*PAPER, batch, cfg.guidance_scale) \
                    and not r["compiled"]:
                return r
        return None

    for r in rows:
        base = baseline(r["batch"])
        r["speedup_vs_paper"] = base["ms_median"] / r["ms_median"] if base else None
    fast = [r for r in rows if r["batch"] == 1 and r["ms_median"] <= TARGET_MS]
    best = min((r for r in rows if r["batch"] == 1), key=lambda r: r["ms_median"])
    label = lambda r: f"{r['unet']} {r['sampler']}-{r['steps']} omega={r['omega']:g}" + (" compiled" if r["compiled"] else "")  # noqa: E731
    return {
        "what": "LDP planning time per sampler and U-Net size (CPU); a plan = encoder + guided denoising loop",
        "paper_setting": {"unet": PAPER[0], "sampler": PAPER[1], "steps": PAPER[2], "omega": cfg.guidance_scale},
        "target_ms_batch1": TARGET_MS,
        "settings_within_target": [label(r) for r in fast],
        "fastest_batch1": {"setting": label(best), **{k: best[k] for k in ("ms_median", "cpu_ms_median", "speedup_vs_paper")}},
        "plans": rows,
        "training": training,
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "torch": torch.__version__,
            "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        },
        "config": asdict(cfg),
    }


def markdown(result: dict) -> str:
    rows = result["plans"]
    by_key: dict[tuple, dict] = {}
    for r in rows:
        if not r["compiled"]:
            by_key[(r["unet"], r["sampler"], r["steps"], r["omega"], r["batch"])] = r
    omega = result["paper_setting"]["omega"]
    batches = sorted({r["batch"] for r in rows if r["batch"] != 1})
    big = batches[0] if batches else None
    lines = [
        f"| U-Net (params) | sampler | omega | batch 1, 1 thread: ms/plan (CPU ms) | speedup | "
        f"batch {big}: plans/s | speedup |",
        "|---|---|---|---|---|---|---|",
    ]
    seen = []
    for r in rows:
        if r["batch"] != 1:
            continue
        key = (r["unet"], r["sampler"], r["steps"], r["omega"], r["compiled"])
        if key in seen:
            continue
        seen.append(key)
        b = by_key.get(key[:4] + (big,)) if big and not r["compiled"] else None
        mark = " **(paper)**" if key == (*PAPER, omega, False) else ""
        mark += " compiled" if r["compiled"] else ""
        lines.append(
            f"| {r['unet']} ({r['params'] / 1e6:.1f} M) | {r['sampler']}-{r['steps']}{mark} | {r['omega']:g} | "
            f"{r['ms_median']:.1f} ({r['cpu_ms_median']:.1f}) | {r['speedup_vs_paper']:.1f}x | "
            + (f"{b['plans_per_s']:.1f} | " + (f"{b['speedup_vs_paper']:.1f}x |" if b["speedup_vs_paper"] else "n/a |")
               if b else "- | - |")
        )
    lines.append("")
    lines.append("| U-Net | training samples/s (forward+backward+AdamW+EMA, batch, threads) |")
    lines.append("|---|---|")
    for t in result["training"]:
        lines.append(f"| {t['unet']} ({t['params'] / 1e6:.1f} M) | {t['samples_per_s']:.0f} (batch {t['batch']}, {t['threads']} thread(s)) |")
    fb = result["fastest_batch1"]
    lines.append("")
    lines.append(
        f"Fastest at batch 1: {fb['setting']}: {fb['ms_median']:.1f} ms/plan wall, {fb['cpu_ms_median']:.1f} ms CPU "
        f"({fb['speedup_vs_paper']:.0f}x the paper setting). "
        f"Within {result['target_ms_batch1']:g} ms: {', '.join(result['settings_within_target']) or 'none'}."
    )
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    import torch

    cfg = draccus.parse(BenchPlannerConfig, args=list(argv))
    threads = torch.get_num_threads()
    try:
        result = run(cfg)
    finally:
        torch.set_num_threads(threads)
    table = markdown(result)
    print(table)
    result["markdown"] = table
    out = Path(cfg.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    logger.info("wrote %s", out)
    return 0


if __name__ == "__main__":
    import sys

    logging.basicConfig(level=logging.INFO)
    sys.exit(main(sys.argv[1:]))
