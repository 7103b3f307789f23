"""`ldp-hub label-gaps`: the gap table of a generated dataset's labels.

The benchmark's `--gap_table=true` shows how a policy drives next to an obstacle; this shows how
the data it learned from does. Each episode is replayed in the simulator from its seed with its
recorded actions (the expert drove, so its labels are the actions that made the states; the
replay is checked against the recorded states), and every step is counted by
ldp_hub.gap_behaviour as the benchmark counts a policy's. Episodes a `--driver` drove are
skipped: their labels are not the actions that were executed.

With `--policy=SPEC` (a benchmark policy spec) the table also counts the action that policy
plans at every replayed state, given the replayed history: the policy on the states it was
trained on, open loop. Where its shares match the labels' but its benchmark rows do not, it
learnt the data and fails on the states its own driving reaches; where they do not match, it
did not learn what the labels do there.
"""

from __future__ import annotations

import functools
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
    # A LeRobot checkpoint spec, as the benchmark's --policies take (`PATH@key=value;...`): also
    # count the action it plans at every replayed state. Its sampling noise is seeded per episode.
    policy: str | None = None
    batch_size: int = 50  # with --policy: episodes replayed in lockstep, planned in one batch
    output_dir: Path = Path("outputs/label_gaps")

    def validate(self) -> None:
        if self.root is None:
            raise LabelGapsError("--root is required: a dataset written by `ldp-hub generate`")
        if self.every < 1:
            raise LabelGapsError(f"--every must be at least 1, got {self.every}")
        if self.workers < 1:
            raise LabelGapsError(f"--workers must be at least 1, got {self.workers}")
        if self.batch_size < 1:
            raise LabelGapsError(f"--batch_size must be at least 1, got {self.batch_size}")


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


POLICY_ROWS = "policy on the labels' states"  # the row label prefix of --policy's counts


def _planner(spec: str):
    """The benchmark's controller for a LeRobot checkpoint that plans in batches of episodes."""
    import torch

    from .controllers import LeRobotController, make_controller

    torch.set_num_threads(1)  # as the benchmark's workers: the counts do not depend on --workers
    try:
        controller = make_controller(spec)
    except ValueError as err:
        raise LabelGapsError(f"--policy: {err}") from None
    if not isinstance(controller, LeRobotController) or not controller.streams:
        raise LabelGapsError(f"--policy must be an LDP checkpoint (folder or Hub id), got {spec!r}")
    return controller


def replay(jobs: list[tuple], policy: str | None = None, batch_size: int = 1
           ) -> dict[str, dict[str, GapCounts]]:
    """{"labels": GapCounts per scenario} over the episodes of `jobs` (select_episodes), each
    replayed from its seed with its recorded actions and checked against its recorded states;
    with `policy`, also {"policy": ...}: the action it plans at each replayed state. Groups of
    `batch_size` episodes replay in lockstep, so that the policy plans for them in one batch."""
    from .benchmark import stack_observations
    from .recorder import make_env

    planner = _planner(policy) if policy else None
    pool: dict[tuple, list] = {}  # envs per (scenario, options), one per slot of a group
    counts: dict[str, dict[str, GapCounts]] = {"labels": {}, **({"policy": {}} if planner else {})}
    group_size = batch_size if planner else 1
    for first in range(0, len(jobs), group_size):
        group = jobs[first : first + group_size]
        envs, obs, names, used = [], [], [], {}
        for slot, (episode, sim_options, states, _) in enumerate(group):
            scenario = episode["scenario"]
            names.append(f"episode {episode['dataset_episode_index']} ({scenario}, seed {episode['env_episode_index']})")
            if len(states) == 0:
                raise LabelGapsError(f"{names[-1]} is in the sidecar but has no frames in data/")
            key = (scenario, repr(sorted(sim_options.items())))
            envs_of_key, n = pool.setdefault(key, []), used.get(key, 0)
            if n == len(envs_of_key):
                envs_of_key.append(make_env(scenario, "train", **sim_options))
            envs.append(envs_of_key[n])
            used[key] = n + 1
            obs.append(envs[-1].reset(seed=int(episode["env_episode_index"]))[0])
            if planner:
                planner.start_episode(slot, int(episode["env_episode_index"]))
        active, step = list(range(len(group))), 0
        while active:
            planned = None
            if planner:
                tasks = [envs[s].unwrapped.task_description for s in active]
                planned = planner.act_slots(active, stack_observations([obs[s] for s in active]), tasks)
            for row, slot in enumerate(active):
                episode, _, states, actions = group[slot]
                if not np.allclose(obs[slot]["agent_pos"], states[step], atol=STATE_TOLERANCE):
                    raise LabelGapsError(f"{names[slot]} does not replay: its state at step {step} differs from the "
                                         "recorded one; the dataset was made with another simulator version or options")
                env = envs[slot].unwrapped
                counts["labels"].setdefault(episode["scenario"], GapCounts()).add(env, actions[step])
                if planner:
                    counts["policy"].setdefault(episode["scenario"], GapCounts()).add(env, planned[row])
                obs[slot], _, terminated, truncated, _ = envs[slot].step(actions[step])
                if (terminated or truncated) != (step == len(states) - 1):
                    raise LabelGapsError(f"{names[slot]} does not replay: the replay ends after {step + 1} steps, "
                                         f"the recorded episode after {len(states)}")
            step += 1
            active = [s for s in active if step < len(group[s][2])]
    for env in (e for envs_of_key in pool.values() for e in envs_of_key):
        env.close()
    return counts


def replay_counts(sidecar: dict, frames: dict[str, np.ndarray], scenarios: list[str], every: int, workers: int = 1,
                  policy: str | None = None, batch_size: int = 1
                  ) -> tuple[dict[str, dict[str, GapCounts]], dict[str, int]]:
    """replay's counts over the selected episodes, and how many were replayed and skipped.
    With `workers` > 1 the episodes are split into that many contiguous parts, replayed in parallel
    processes; the counts are sums, so the result is the same."""
    jobs, skipped = select_episodes(sidecar, frames, scenarios, every)
    tally = {"replayed": len(jobs), "skipped_driver": skipped}
    replay_part = functools.partial(replay, policy=policy, batch_size=batch_size)
    n_parts = min(workers, len(jobs))
    if n_parts <= 1:
        return replay_part(jobs), tally
    parts = np.array_split(np.arange(len(jobs)), n_parts)  # none empty: n_parts <= len(jobs)
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    counts: dict[str, dict[str, GapCounts]] = {}
    with ProcessPoolExecutor(n_parts, mp_context=mp.get_context("forkserver")) as pool:
        for part_counts in pool.map(replay_part, [[jobs[i] for i in part] for part in parts]):
            for who, per_scenario in part_counts.items():
                merged = counts.setdefault(who, {})
                for scenario, g in per_scenario.items():
                    merged[scenario] = merged[scenario].merged(g) if scenario in merged else g
    return counts, tally


def run(cfg: LabelGapsConfig) -> dict:
    cfg.validate()
    sidecar = read_sidecar(cfg.root)
    present = list(dict.fromkeys(e["scenario"] for e in sidecar["episodes"]))  # in the dataset's order
    scenarios = cfg.scenarios or present
    unknown = sorted(set(scenarios) - set(present))
    if unknown:
        raise LabelGapsError(f"--scenarios: {unknown} not in the dataset, which holds {present}")
    counts, tally = replay_counts(sidecar, read_frames(cfg.root), scenarios, cfg.every, cfg.workers,
                                  cfg.policy, cfg.batch_size)
    labels, planned = counts["labels"], counts.get("policy", {})
    rows = {}
    for s in scenarios:
        if s in labels:
            rows[f"labels / {s}"] = labels[s]
        if s in planned:
            rows[f"{POLICY_ROWS} / {s}"] = planned[s]
    result = {"root": str(cfg.root), "every": cfg.every, **tally,
              "gap_behaviour": {s: labels[s].as_dict() for s in scenarios if s in labels}}
    if cfg.policy:
        result["policy"] = cfg.policy
        result["policy_gap_behaviour"] = {s: planned[s].as_dict() for s in scenarios if s in planned}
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
