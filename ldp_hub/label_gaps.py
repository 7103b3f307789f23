"""`ldp-hub label-gaps`: the gap table of a generated dataset's labels.

The benchmark's `--gap_table=true` shows how a policy drives next to an obstacle; this shows how
the data it learned from does. Each episode is replayed in the simulator from its seed with its
recorded actions (the expert drove, so its labels are the actions that made the states; the
replay is checked against the recorded states), and every step is counted by
ldp_hub.gap_behaviour as the benchmark counts a policy's. Episodes a `--driver` drove are
skipped: their labels are not the actions that were executed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import numpy as np

from .gap_behaviour import GapCounts, markdown
from .generate import SIDECAR

STATE_TOLERANCE = 1e-4  # the recorded state is float32


class LabelGapsError(ValueError):
    pass


@dataclass
class LabelGapsConfig:
    root: Path | None = None  # a complete ldp-hub generation root (or a --merge of them)
    scenarios: list[str] = field(default_factory=list)  # default: every scenario in the dataset
    every: int = 1  # replay every n-th episode of the dataset
    workers: int = 1  # parallel processes, each replaying a contiguous part of the episodes
    output_dir: Path = Path("outputs/label_gaps")

    def validate(self) -> None:
        if self.root is None:
            raise LabelGapsError("--root is required: a dataset written by `ldp-hub generate`")
        if self.every < 1:
            raise LabelGapsError(f"--every must be at least 1, got {self.every}")
        if self.workers < 1:
            raise LabelGapsError(f"--workers must be at least 1, got {self.workers}")


def read_sidecar(root: Path) -> dict:
    """The sidecar of a complete dataset root, checked as `ldp-hub push` checks one."""
    from .hub import HubError, check_dataset_root

    try:
        check_dataset_root(root)
    except HubError as err:
        raise LabelGapsError(str(err)) from None
    return json.loads((Path(root) / SIDECAR).read_text())


def episode_options(sidecar: dict, episode: dict) -> dict:
    """The generation options of an episode: its part's in a mixed merge."""
    options = sidecar["options"]
    return options["parts"][episode["part"]] if "parts" in options else options


def read_frames(root: Path) -> dict[str, np.ndarray]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = sorted((Path(root) / "data").glob("*/*.parquet"))
    if not files:
        raise LabelGapsError(f"--root={root} holds no frames (no data/*/*.parquet)")
    table = pa.concat_tables([pq.read_table(f, columns=["episode_index", "observation.state", "action"])
                              for f in files])
    return {
        "episode_index": table["episode_index"].to_numpy(),
        "state": np.stack(table["observation.state"].to_numpy(zero_copy_only=False)),
        "action": np.stack(table["action"].to_numpy(zero_copy_only=False)),
    }


def select_episodes(sidecar: dict, frames: dict[str, np.ndarray], scenarios: list[str], every: int
                    ) -> tuple[list[tuple], int]:
    """The episodes to replay, as (episode, sim_options, states, actions), in the sidecar's order,
    and how many were skipped because a --driver drove them."""
    order = np.argsort(frames["episode_index"], kind="stable")  # each episode's rows, in frame order
    ids, firsts, sizes = np.unique(frames["episode_index"][order], return_index=True, return_counts=True)
    rows_of = {int(e): order[f : f + n] for e, f, n in zip(ids, firsts, sizes)}
    jobs, skipped = [], 0
    for episode in sidecar["episodes"][::every]:
        if episode["scenario"] not in scenarios:
            continue
        options = episode_options(sidecar, episode)
        if options.get("driver"):
            skipped += 1
            continue
        rows = rows_of.get(episode["dataset_episode_index"], np.empty(0, dtype=np.int64))
        jobs.append((episode, options.get("sim_options", {}), frames["state"][rows], frames["action"][rows]))
    return jobs, skipped


def replay(jobs: list[tuple]) -> dict[str, GapCounts]:
    """GapCounts per scenario over the episodes of `jobs` (select_episodes), each replayed from its
    seed with its recorded actions and checked against its recorded states."""
    from .recorder import make_env

    envs, counts = {}, {}
    for episode, sim_options, states, actions in jobs:
        scenario = episode["scenario"]
        name = f"episode {episode['dataset_episode_index']} ({scenario}, seed {episode['env_episode_index']})"
        if len(states) == 0:
            raise LabelGapsError(f"{name} is in the sidecar but has no frames in data/")
        key = (scenario, repr(sorted(sim_options.items())))
        if key not in envs:
            envs[key] = make_env(scenario, "train", **sim_options)
        env = envs[key]
        obs, _ = env.reset(seed=int(episode["env_episode_index"]))
        g = counts.setdefault(scenario, GapCounts())
        for step, (state, action) in enumerate(zip(states, actions)):
            if not np.allclose(obs["agent_pos"], state, atol=STATE_TOLERANCE):
                raise LabelGapsError(f"{name} does not replay: its state at step {step} differs from the recorded "
                                     "one; the dataset was made with another simulator version or options")
            g.add(env.unwrapped, action)
            obs, _, terminated, truncated, _ = env.step(action)
            if (terminated or truncated) != (step == len(states) - 1):
                raise LabelGapsError(f"{name} does not replay: the replay ends after {step + 1} steps, the "
                                     f"recorded episode after {len(states)}")
    for env in envs.values():
        env.close()
    return counts


def replay_counts(sidecar: dict, frames: dict[str, np.ndarray], scenarios: list[str], every: int, workers: int = 1
                  ) -> tuple[dict[str, GapCounts], dict[str, int]]:
    """GapCounts per scenario over the replayed episodes, and how many were replayed and skipped.
    With `workers` > 1 the episodes are split into that many contiguous parts, replayed in parallel
    processes; the counts are sums, so the result is the same."""
    jobs, skipped = select_episodes(sidecar, frames, scenarios, every)
    tally = {"replayed": len(jobs), "skipped_driver": skipped}
    n_parts = min(workers, len(jobs))
    if n_parts <= 1:
        return replay(jobs), tally
    parts = np.array_split(np.arange(len(jobs)), n_parts)  # none empty: n_parts <= len(jobs)
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    counts: dict[str, GapCounts] = {}
    with ProcessPoolExecutor(n_parts, mp_context=mp.get_context("forkserver")) as pool:
        for part_counts in pool.map(replay, [[jobs[i] for i in part] for part in parts]):
            for scenario, g in part_counts.items():
                counts[scenario] = counts[scenario].merged(g) if scenario in counts else g
    return counts, tally


def run(cfg: LabelGapsConfig) -> dict:
    cfg.validate()
    sidecar = read_sidecar(cfg.root)
    present = list(dict.fromkeys(e["scenario"] for e in sidecar["episodes"]))  # in the dataset's order
    scenarios = cfg.scenarios or present
    unknown = sorted(set(scenarios) - set(present))
    if unknown:
        raise LabelGapsError(f"--scenarios: {unknown} not in the dataset, which holds {present}")
    counts, tally = replay_counts(sidecar, read_frames(cfg.root), scenarios, cfg.every, cfg.workers)
    rows = {f"labels / {s}": counts[s] for s in scenarios if s in counts}
    result = {"root": str(cfg.root), "every": cfg.every, **tally,
              "gap_behaviour": {s: counts[s].as_dict() for s in scenarios if s in counts}}
    cfg.output_dir.mkdir(parents=True, exist_ok=True)
    (cfg.output_dir / "gaps.md").write_text(markdown(rows))
    (cfg.output_dir / "label_gaps.json").write_text(json.dumps(result, indent=2))
    print(f"{tally['replayed']} episodes of {cfg.root} replayed"
          + (f" ({tally['skipped_driver']} driven by a --driver skipped)" if tally["skipped_driver"] else "") + "\n")
    print(markdown(rows))
    print(f"table: {cfg.output_dir / 'gaps.md'}\nJSON: {cfg.output_dir / 'label_gaps.json'}")
    return result


def main(argv: list[str]) -> int:
    run(draccus.parse(LabelGapsConfig, args=argv))  # bad input raises LabelGapsError: `ldp-hub` prints it, exit 2
    return 0
