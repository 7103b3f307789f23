"""`ldp-hub benchmark`: evaluate policies with the paper's metrics on fixed test seeds.

Every (policy, scenario) job runs the same seeds (first_seed .. first_seed + episodes - 1 of
the split) in waves of `batch_size` envs stepped together, so a LeRobot policy plans for the
whole wave in one batched call. Jobs fan out over `workers` processes; with `chunks` > 1 each
(policy, scenario) job is split into that many seed ranges, so that one scenario can run on
every worker at once, and the ranges are merged back before any metric is computed. Outputs, in
output_dir: table.md (the paper's format, 95% intervals), results.json (metrics, planning
times, sampler settings, seeds, versions, wall times), episodes.csv, bar_<metric>.png,
overlay_<scenario>.png (every policy's trajectory on one episode) and GIFs of the chosen
episodes; with gap_table, also gaps.md: how often each policy drives towards an obstacle next to
a bumper, by the gap (gap_behaviour.py).
"""

from __future__ import annotations

import csv
import functools
import json
import logging
import os
import platform
import re
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from importlib import metadata
from pathlib import Path

import draccus
import numpy as np
from tqdm import tqdm

from lerobot_env_ldp import GYM_IDS, SCENARIOS
from lerobot_env_ldp.sim.scenarios import check_scenario, check_split

from .gap_behaviour import MOVING, GapCounts
from .gap_behaviour import markdown as gap_markdown
from .metrics import EpisodeResult, markdown_table, outcome_of, plan_medians, plan_ratio_table, spl_terms, summarize
from .paper import PAPER_NOTE, paper_row

log = logging.getLogger(__name__)


@dataclass
class BenchmarkConfig:
    policies: list[str] = field(default_factory=lambda: ["pure_pursuit"])
    scenarios: list[str] = field(default_factory=lambda: list(SCENARIOS))
    episodes: int = 100  # per scenario; the paper's protocol is 1000
    split: str = "test"
    first_seed: int = 0
    batch_size: int = 25  # envs per wave (LeRobot policies plan for all of them at once)
    workers: int = 1  # processes; each runs whole (policy, scenario) jobs, or chunks of them
    chunks: int = 1  # seed ranges per (policy, scenario); chunks = workers runs one scenario on all
    device: str = "cpu"
    torch_threads: int = 1  # per worker
    # LDP checkpoints: keep batch_size env slots busy (a finished episode's slot starts the next
    # seed). false: waves that plan for done envs too until the wave ends, as lerobot-eval does.
    stream: bool = True
    gif_seeds: list[int] = field(default_factory=lambda: [0])
    overlay_seed: int = 0
    output_dir: Path = Path("outputs/benchmark")
    # simulator options (SimParams fields) of every env, e.g. the original's
    # {n_beams: 2000, n_substeps: 1}; recorded in results.json. Empty: the defaults
    sim_options: dict = field(default_factory=dict)
    # also count, per bin of the gap between a bumper and the nearest obstacle, the steps that
    # drive towards it (gaps.md, results.json "gap_behaviour")
    gap_table: bool = False

    def validate(self) -> None:
        if not self.policies:
            raise ValueError("--policies is empty; give at least one policy spec")
        from .recorder import check_sim_options

        check_sim_options(self.sim_options)
        for sc in self.scenarios:
            check_scenario(sc)
        check_split(self.split)
        for name in ("episodes", "batch_size", "workers", "chunks", "torch_threads"):
            if getattr(self, name) <= 0:
                raise ValueError(f"--{name} must be positive, got {getattr(self, name)}")
        if self.first_seed < 0:
            raise ValueError(f"--first_seed must be >= 0, got {self.first_seed}")
        if self.chunks > self.episodes:
            raise ValueError(f"--chunks={self.chunks} is more than --episodes={self.episodes}; each chunk needs an episode")

    def seed_chunks(self) -> list[list[int]]:
        """The test seeds, split into `chunks` contiguous ranges of near-equal size."""
        seeds = np.arange(self.first_seed, self.first_seed + self.episodes)
        return [c.tolist() for c in np.array_split(seeds, self.chunks)]


def sim_options_note(options: dict) -> str:
    """The table header's word on the simulator: empty with the defaults, else the options, so
    that a table measured in other settings (e.g. the original's) says so."""
    if not options:
        return ""
    listed = ", ".join(f"{k}={v}" for k, v in sorted(options.items()))
    return f" Simulator options: {listed} (the defaults otherwise)."


def make_bench_env(cfg: BenchmarkConfig, scenario: str):
    from .recorder import make_env

    return make_env(scenario, cfg.split, render_mode="rgb_array", **cfg.sim_options)


@dataclass
class JobResult:
    policy: str
    scenario: str
    results: list[EpisodeResult]
    plan_ms: list[float]
    plan_batch: list[int]
    settings: dict
    trajectories: dict[int, list]  # seed -> [(x, y), ...] for the overlay
    gifs: list[str]
    wall_s: float  # from the job's start to its end; for merged chunks, from the first start to the last end
    started: float = 0.0  # time.time() stamp, to merge the wall time of chunks run side by side
    chunk_wall_s: list[float] = field(default_factory=list)
    gaps: GapCounts | None = None  # with --gap_table


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", text).strip("_")[-60:]


def run_job(spec: str, scenario: str, cfg: BenchmarkConfig, position: int = 0, seeds: list[int] | None = None) -> JobResult:
    """Run `seeds` (default: all the config's seeds) of one scenario with one policy."""
    import torch

    from .controllers import make_controller

    seeds = list(range(cfg.first_seed, cfg.first_seed + cfg.episodes)) if seeds is None else list(seeds)
    torch.set_num_threads(cfg.torch_threads)
    # Policies run in waves (lerobot-eval's semantics) draw their noise from torch's global
    # generator: seed it per job, so that the same command gives the same table. Streamed LDP
    # episodes draw from a generator of their own, seeded with the episode's seed.
    torch.manual_seed(seeds[0] + SCENARIOS.index(scenario))
    started, start = time.time(), time.perf_counter()
    controller = make_controller(spec, device=cfg.device)
    results, trajectories, gifs = [], {}, []
    gaps = GapCounts() if cfg.gap_table else None
    bar = tqdm(total=len(seeds), desc=f"{spec[-30:]} / {scenario}", unit="ep", position=position, leave=False)
    episodes = _stream_episodes if controller.streams and cfg.stream else _wave_episodes
    episodes(controller, spec, scenario, cfg, seeds, results, trajectories, gifs, bar, gaps)
    bar.close()
    results.sort(key=lambda r: r.seed)
    wall = time.perf_counter() - start
    return JobResult(spec, scenario, results, [1e3 * t for t in controller.plan_times], controller.plan_batch,
                     controller.settings, trajectories, gifs, wall, started, [wall], gaps)


def merge_chunks(chunks: list[JobResult]) -> JobResult:
    """One (policy, scenario) job from the results of its seed chunks."""
    first = chunks[0]
    started, ended = min(c.started for c in chunks), max(c.started + c.wall_s for c in chunks)
    return JobResult(
        first.policy, first.scenario,
        sorted((r for c in chunks for r in c.results), key=lambda r: r.seed),
        [t for c in chunks for t in c.plan_ms], [b for c in chunks for b in c.plan_batch],
        first.settings, {k: v for c in chunks for k, v in c.trajectories.items()},
        [g for c in chunks for g in c.gifs], ended - started, started,
        [w for c in chunks for w in c.chunk_wall_s],
        None if first.gaps is None else functools.reduce(GapCounts.merged, (c.gaps for c in chunks)))


RESULT_KEYS = ("is_success", "is_collision", "is_stuck", "elapsed_time", "path_length", "shortest_path_length")


def first_move(env) -> str:
    """Which way the episode's first action moved the robot (a LDPNavEnv) along its start heading:
    a start faces a random heading, and backing up there is how most early collisions begin."""
    (x0, y0), (x1, y1) = env.trajectory[0], env.trajectory[1]
    yaw = env.episode.start[2]
    along = (x1 - x0) * np.cos(yaw) + (y1 - y0) * np.sin(yaw)
    slowest = MOVING * env.params.dt / 2  # m: the move of a standing step is below it
    return "forward" if along > slowest else "reverse" if along < -slowest else "standing"


def _record(scenario, seed, info, env, cfg, results, trajectories, bar) -> None:
    """Store one finished episode and advance the progress bar, which shows the running rates."""
    results.append(EpisodeResult(scenario, int(seed), outcome_of(info), float(info["elapsed_time"]),
                                 float(info["path_length"]), float(info["shortest_path_length"]), first_move(env)))
    if seed == cfg.overlay_seed:
        trajectories[int(seed)] = [tuple(map(float, p)) for p in env.trajectory]
    n = len(results)
    shares = (f"{label} {sum(r.outcome == o for r in results) / n:.0%}"
              for label, o in (("succ", "success"), ("coll", "collision"), ("stuck", "stuck")))
    bar.set_postfix_str(" ".join(shares), refresh=False)
    bar.update(1)


def _save_gif(cfg, spec, scenario, seed, frames) -> str:
    import imageio.v2 as imageio

    path = cfg.output_dir / f"gif_{_slug(spec)}_{scenario}_{seed}.gif"
    imageio.mimsave(path, frames, duration=100, loop=0)  # 4x real time
    return path.name


def stack_observations(items: list):
    """One batch of several envs' observations: nested dicts of arrays stacked leaf by leaf."""
    if isinstance(items[0], dict):
        return {k: stack_observations([it[k] for it in items]) for k in items[0]}
    return np.stack(items)


def _check_finite(spec: str, actions: np.ndarray) -> None:
    if not np.isfinite(actions).all():
        raise ValueError(f"policy {spec!r} produced a non-finite action {actions[~np.isfinite(actions).all(1)][0]}")


def _wave_episodes(controller, spec, scenario, cfg, seeds, results, trajectories, gifs, bar, gaps=None) -> None:
    """Run `seeds` in waves of `batch_size` envs stepped together until all of a wave are done
    (lerobot-eval's semantics: a LeRobot policy plans for the whole wave in one call)."""
    import gymnasium as gym
    from lerobot.envs.utils import FreezeAfterEpisodeEnd

    for w in range(0, len(seeds), cfg.batch_size):
        wave = seeds[w : w + cfg.batch_size]
        vec = gym.vector.SyncVectorEnv(
            [lambda: FreezeAfterEpisodeEnd(make_bench_env(cfg, scenario)) for _ in wave]
        )
        obs, info = vec.reset(seed=wave, options={"lerobot_new_rollout": True})
        controller.reset(vec, wave)
        done = np.zeros(len(wave), dtype=bool)
        frames = {i: [vec.envs[i].render()] for i, s in enumerate(wave) if s in cfg.gif_seeds}
        while not done.all():
            action = np.asarray(controller.act(obs, info, vec, active=~done), dtype=np.float32)
            _check_finite(spec, action)
            if gaps is not None:
                for i in np.flatnonzero(~done):
                    gaps.add(vec.envs[i].unwrapped, action[i])
            obs, _, term, trunc, info = vec.step(action)
            for i in frames:
                if not done[i]:
                    frames[i].append(vec.envs[i].render())
            for i in np.flatnonzero((term | trunc) & ~done):
                done[i] = True
                _record(scenario, wave[i], {k: info[k][i] for k in RESULT_KEYS}, vec.envs[i].unwrapped,
                        cfg, results, trajectories, bar)
        for i, fr in frames.items():
            gifs.append(_save_gif(cfg, spec, scenario, wave[i], fr))
        vec.close()


def _stream_episodes(controller, spec, scenario, cfg, seeds, results, trajectories, gifs, bar, gaps=None) -> None:
    """Run `seeds` on `batch_size` env slots; a slot whose episode ends starts the next seed,
    so batched planning never waits on the slowest episode of a wave. New episodes start only
    on every `plan_every`-th loop step, so all busy slots plan in the same batched call (a
    plan's cost hardly grows with its batch: 0.2 s at 2 envs, 0.77 s at 25 for DDIM-10).
    Each episode is the same env episode as in a wave (reset(seed) fixes it), and its sampling
    noise is its own (seeded with its seed): only the batch it plans in differs."""
    envs = [make_bench_env(cfg, scenario) for _ in range(min(cfg.batch_size, len(seeds)))]
    todo = iter(seeds)
    seed_of: list[int | None] = [None] * len(envs)
    obs: list = [None] * len(envs)
    frames: dict[int, list] = {}

    def start(slot: int) -> None:
        seed_of[slot] = next(todo, None)
        if seed_of[slot] is None:
            return
        obs[slot], _ = envs[slot].reset(seed=seed_of[slot], options={"lerobot_new_rollout": True})
        controller.start_episode(slot, seed_of[slot])
        if seed_of[slot] in cfg.gif_seeds:
            frames[slot] = [envs[slot].render()]

    idle = list(range(len(envs)))  # slots waiting for the next planning step
    step = 0
    while True:
        if step % controller.plan_every == 0 or all(seed is None for seed in seed_of):
            for slot in idle:
                start(slot)
            idle = []
        active = [s for s in range(len(envs)) if seed_of[s] is not None]
        if not active:
            break
        step += 1
        tasks = [envs[s].unwrapped.task_description for s in active]
        actions = np.asarray(controller.act_slots(active, stack_observations([obs[s] for s in active]), tasks), dtype=np.float32)
        _check_finite(spec, actions)
        for slot, action in zip(active, actions):
            if gaps is not None:
                gaps.add(envs[slot].unwrapped, action)
            obs[slot], _, term, trunc, info = envs[slot].step(action)
            if slot in frames:
                frames[slot].append(envs[slot].render())
            if term or trunc:
                _record(scenario, seed_of[slot], info, envs[slot].unwrapped, cfg, results, trajectories, bar)
                if slot in frames:
                    gifs.append(_save_gif(cfg, spec, scenario, seed_of[slot], frames.pop(slot)))
                seed_of[slot] = None
                idle.append(slot)
    for env in envs:
        env.close()


def _versions() -> dict:
    out = {"python": platform.python_version(), "machine": platform.machine()}
    for dist in ("ldp_hub", "lerobot_env_ldp", "lerobot_policy_ldp", "lerobot", "torch", "numpy", "gymnasium", "pymunk", "pyrvo", "pyastar2d"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def write_outputs(cfg: BenchmarkConfig, jobs: list[JobResult], wall_s: float) -> dict:
    out = cfg.output_dir
    summary: dict = {}
    for j in jobs:
        m = summarize(j.results)
        m.update(plan_medians(j.plan_ms, j.plan_batch))
        # every plan's time and batch, so that `ldp-hub combine` can pool the runs of one row
        m["plan_ms_all"] = [round(t, 3) for t in j.plan_ms]
        m["plan_batch_all"] = list(j.plan_batch)
        m["wall_s"] = j.wall_s
        m["chunk_wall_s"] = j.chunk_wall_s
        m["settings"] = j.settings
        if j.gaps is not None:
            m["gap_behaviour"] = j.gaps.as_dict()
        summary.setdefault(j.policy, {})[j.scenario] = m
    tables = []
    for sc in cfg.scenarios:
        rows = {p: summary[p][sc] for p in cfg.policies}
        reported = paper_row(sc, cfg.split)
        tables.append(f"### {sc}\n\n{markdown_table(rows, title='policy')}\n" + (f"{reported}\n" if reported else ""))
    plan_lines = ["| policy | scenario | plan ms (batch, median) | plan ms per env | plans | wall s |", "|---|---|---|---|---|---|"]
    for p in cfg.policies:
        for sc in cfg.scenarios:
            m = summary[p][sc]
            fmt = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
            plan_lines.append(f"| {p} | {sc} | {fmt(m['plan_ms_median'])} | {fmt(m['plan_ms_per_env_median'])} | {m['plans']} | {m['wall_s']:.1f} |")
    header = (f"Split {cfg.split}, seeds {cfg.first_seed}..{cfg.first_seed + cfg.episodes - 1} per scenario, "
              f"waves of {cfg.batch_size} envs. Rates: Wilson 95% intervals; time (successful episodes only) "
              "and SPL (Anderson et al. 2018): bootstrap 95% intervals."
              + (f" Each (policy, scenario) ran as {cfg.chunks} seed chunks; its wall time runs from the first"
                 " chunk's start to the last one's end." if cfg.chunks > 1 else "")
              + sim_options_note(cfg.sim_options)
              + (" " + PAPER_NOTE if cfg.split == "test" else "") + "\n")
    ratio_table, ratios = plan_ratio_table({(p, sc): summary[p][sc] for p in cfg.policies for sc in cfg.scenarios},
                                           cfg.policies, cfg.scenarios, {p: p for p in cfg.policies})
    for (p, sc), r in ratios.items():
        summary[p][sc]["plan_time_ratio_to_first"] = r
    (out / "table.md").write_text(header + "\n" + "\n".join(tables) + "\n### planning time and wall time\n\n" + "\n".join(plan_lines)
                                  + (f"\n\n{ratio_table}" if ratio_table else "") + f"\n\nTotal wall time {wall_s:.1f} s.\n")
    with open(out / "episodes.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["policy", "scenario", "seed", "outcome", "time_s", "path_length_m", "shortest_path_length_m", "spl",
                    "first_move"])
        for j in jobs:
            for r, s in zip(j.results, spl_terms(j.results)):
                w.writerow([j.policy, r.scenario, r.seed, r.outcome, r.time, r.path_length, r.shortest_path_length, s,
                            r.first_move])
    payload = {"config": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()},
               "seeds": list(range(cfg.first_seed, cfg.first_seed + cfg.episodes)),
               "versions": _versions(), "wall_s": wall_s, "results": summary,
               "gifs": sorted(g for j in jobs for g in j.gifs)}
    (out / "results.json").write_text(json.dumps(payload, indent=2))
    if cfg.gap_table:
        gap_header = (f"Split {cfg.split}, seeds {cfg.first_seed}..{cfg.first_seed + cfg.episodes - 1} per scenario; "
                      "every step of every episode, measured before its action." + sim_options_note(cfg.sim_options))
        (out / "gaps.md").write_text(gap_header + "\n\n" + gap_markdown({f"{j.policy} / {j.scenario}": j.gaps for j in jobs}))
    _plot_bars(cfg, summary, out)
    _plot_overlays(cfg, jobs, out)
    return summary


def _plot_bars(cfg, summary, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = {"success": "success rate", "collision": "collision rate", "stuck": "stuck rate", "time": "time (s), successes", "spl": "SPL"}
    x = np.arange(len(cfg.scenarios))
    width = 0.8 / len(cfg.policies)
    for key, label in metrics.items():
        fig, ax = plt.subplots(figsize=(1.8 + 1.6 * len(cfg.scenarios), 3.2))
        for k, p in enumerate(cfg.policies):
            vals = np.array([summary[p][sc][key] for sc in cfg.scenarios], dtype=float)
            ci = np.array([summary[p][sc][f"{key}_ci"] for sc in cfg.scenarios], dtype=float)
            err = np.abs(np.stack([vals - ci[:, 0], ci[:, 1] - vals]))
            ax.bar(x + (k - (len(cfg.policies) - 1) / 2) * width, np.nan_to_num(vals), width, yerr=np.nan_to_num(err), capsize=3, label=p[-40:])
        ax.set_xticks(x, cfg.scenarios)
        ax.set_ylabel(label)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / f"bar_{key}.png", dpi=110)
        plt.close(fig)


def _plot_overlays(cfg, jobs, out: Path) -> None:
    from PIL import Image, ImageDraw

    colours = [(220, 40, 40), (30, 120, 220), (30, 160, 60), (200, 120, 0), (140, 60, 200), (0, 160, 160)]
    for sc in cfg.scenarios:
        env = make_bench_env(cfg, sc)
        env.reset(seed=cfg.overlay_seed)
        img = Image.fromarray(env.render())
        d = ImageDraw.Draw(img)
        size = env.unwrapped.params.world_size * 30
        for k, j in enumerate(x for x in jobs if x.scenario == sc):
            traj = j.trajectories.get(cfg.overlay_seed)
            if traj and len(traj) > 1:
                d.line([(px * 30, size - py * 30) for px, py in traj], fill=colours[k % len(colours)], width=3)
                d.text((6, 6 + 14 * k), j.policy[-40:], fill=colours[k % len(colours)])
        img.save(out / f"overlay_{sc}.png")
        env.close()


def _run_job_args(args):
    return run_job(*args)


def run(cfg: BenchmarkConfig) -> dict:
    cfg.validate()
    from .controllers import make_controller

    for spec in cfg.policies:  # fail fast on a bad spec, before any episode runs
        make_controller(spec, device=cfg.device)
    cfg.output_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    # the chunks of one job are queued next to each other, so with chunks = workers they run together
    chunks = [(p, sc, seeds) for p in cfg.policies for sc in cfg.scenarios for seeds in cfg.seed_chunks()]
    jobs_args = [(p, sc, cfg, k % cfg.workers, seeds) for k, (p, sc, seeds) in enumerate(chunks)]
    if cfg.workers == 1:
        chunk_results = [run_job(*a) for a in jobs_args]
    else:
        os.environ.setdefault("OMP_NUM_THREADS", str(cfg.torch_threads))
        import multiprocessing as mp

        with ProcessPoolExecutor(cfg.workers, mp_context=mp.get_context("forkserver")) as pool:
            chunk_results = list(pool.map(_run_job_args, jobs_args))
    jobs = [merge_chunks(chunk_results[k : k + cfg.chunks]) for k in range(0, len(chunk_results), cfg.chunks)]
    wall = time.perf_counter() - start
    summary = write_outputs(cfg, jobs, wall)
    print((cfg.output_dir / "table.md").read_text())
    if cfg.gap_table:
        print((cfg.output_dir / "gaps.md").read_text())
    print(f"outputs in {cfg.output_dir.resolve()}")
    return summary


def main(argv: list[str]) -> int:
    run(draccus.parse(BenchmarkConfig, args=argv))  # bad input raises ValueError: `ldp-hub` prints it, exit 2
    return 0
