"""`ldp-hub generate`: the expert dataset as a LeRobotDataset v3 (fps 2.5, one frame per step).

Episodes and determinism
    A run is a list of *slots*: for each scenario (in the order given), each preference (in
    the order given), slot k = first_slot .. first_slot + episodes - 1 (first_slot is 0 unless
    set). Attempt j of slot k of (scenario, preference) plays train-split episode
        index = PREFERENCE_ID[preference] + 2 * (k + j * ATTEMPT_STRIDE),   ATTEMPT_STRIDE = 2**20
    (local: even indices, global: odd ones, so the two preferences never share an episode;
    first attempts are 0, 2, 4, ... / 1, 3, 5, ...; replacements of slot k come from its own
    private sequence, j = 1, 2, ...). With --keep=success (the default, as the original kept
    successful episodes only) a failed attempt is replaced by the next attempt of the same
    slot, up to --max_attempts; with --keep=all attempt 0 is kept whatever its outcome. So a
    slot's content depends only on (scenario, preference, k): not on the worker count, the
    shard, other slots, or interruptions.

Tight starts
    --start_gap_below=G plays only episodes that start with an obstacle closer than G metres to
    the front or rear bumper (lerobot_env_ldp.sim.sensors.bumper_gaps on the first scan), where
    the plain sampler backs or drives into what it starts next to. An attempt with an open start
    is recorded as skipped (it is not played and not counted in the expert's success rate), and
    the slot goes on to its next attempt by the same rule, up to --max_attempts.

Pipeline
    Workers (processes) compute slots in any order and write each finished slot atomically
    (temp file + rename) to ROOT/.staging/slot-NNNNNNN.npz. The single writer (the main
    process) appends slots to the LeRobot dataset in slot order. Resume: staged slots are
    never recomputed; the LeRobot part (in ROOT/.build) is rebuilt from the staging files,
    which makes a SIGKILL at any moment harmless. When every slot is written the dataset is
    finalised, the sidecar meta/ldp_generation.json and the card README.md are added, and the
    files are moved into ROOT (a marker makes that step restartable too).

Shards
    --num_shards=n --shard_index=i generates the i-th contiguous block of the slot list into
    its own dataset; `ldp-hub generate --merge=[shard0,shard1,...] --root=OUT` (merge_shards:
    LeRobot's aggregate_datasets) concatenates shards in order, which gives the same
    episodes, frames and order as one run. With --merge_mixed=true the roots may be different
    generations (expert data and driver data, say); the sidecar lists each part's options.

Driver
    --driver=<LeRobot checkpoint spec> (with --keep=all): the policy drives and the expert's
    action in each state it reaches is recorded, the relabelling step of DAgger
    (recorder.py). Merged with the expert data, it puts the expert's correction in the states
    that the policy's own mistakes lead to into the data.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import multiprocessing as mp
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import numpy as np
from lerobot_env_ldp import SCENARIOS
from lerobot_env_ldp.sim.sensors import GAP_CAP

from .experts.base import PREFERENCES
from .fast_stats import exact_fast_stats

log = logging.getLogger(__name__)

GENERATOR_VERSION = "1.0.0"

PREFERENCE_ID = {"local": 0, "global": 1}
ATTEMPT_STRIDE = 2**20  # slots per (scenario, preference) job are limited to this
KEEP_MODES = ("success", "all")
OPEN_START = "skipped: open start"  # the outcome recorded for an attempt that --start_gap_below skips
FPS = 2.5  # one frame per 0.4 s env step
SIDECAR = "meta/ldp_generation.json"
STAGING = ".staging"
BUILD = ".build"
BUILD_DONE = "BUILD_COMPLETE"
COSTMAP_KEY = "observation.images.costmap"
EXIT_OK, EXIT_FAILURE, EXIT_USAGE = 0, 1, 2


class GenerateError(Exception):
    """A bad input or a root in an unexpected state: reported with exit code 2."""


@dataclass
class GenerateConfig:
    scenarios: list[str] = field(default_factory=lambda: ["static", "dynamic", "maze"])
    preferences: list[str] = field(default_factory=lambda: list(PREFERENCES))
    episodes: int = 1000  # kept episodes per (scenario, preference)
    # slot k of each (scenario, preference) runs from first_slot to first_slot + episodes - 1: a
    # later generation with first_slot=N adds episodes that no run with episodes <= N played
    first_slot: int = 0
    root: str = "outputs/datasets/ldp_nav"
    repo_id: str = "ldp-hub/ldp_nav"
    workers: int = 1
    num_shards: int = 1
    shard_index: int = 0
    keep: str = "success"  # "success": replace failed attempts; "all": keep attempt 0 with its outcome
    max_attempts: int = 50  # attempts per slot before giving up (keep=success)
    expert: str = "mppi"
    # options of the expert (MPPIConfig fields), e.g. {arrival_radius: 0.3} (the shipped checkpoint's data)
    expert_options: dict = field(default_factory=dict)
    resume: bool = False
    overwrite: bool = False
    progress: bool = True
    card: bool = True  # render the dataset card into README.md
    # a LeRobot checkpoint (a benchmark policy spec) that drives while the expert's action is
    # recorded (DAgger relabelling, recorder.py); needs --keep=all, as its failures are the point
    driver: str | None = None
    # simulator options (SimParams fields) of every episode, e.g. the original's
    # {n_beams: 2000, n_substeps: 1}; recorded with the content options. Empty: the defaults
    sim_options: dict = field(default_factory=dict)
    merge: list[str] | None = None  # instead of generating: merge these shard roots (in order) into --root
    # --merge of datasets generated with different options (expert and driver data, say);
    # without it every root must be a shard of one generation
    merge_mixed: bool = False
    # metres: play only episodes that start with an obstacle this close to the front or rear
    # bumper (in the footprint's swath, from the first laser scan); attempts with open starts
    # are skipped like failures, so a slot keeps the first attempt with a tight start (and, with
    # --keep=success, a success). None: every start
    start_gap_below: float | None = None

    def validate(self) -> None:
        if not self.scenarios:
            raise GenerateError("--scenarios is empty; give at least one of " + str(list(SCENARIOS)))
        for s in self.scenarios:
            if s not in SCENARIOS:
                raise GenerateError(f"unknown scenario {s!r}; valid scenarios: {list(SCENARIOS)}")
        if not self.preferences:
            raise GenerateError("--preferences is empty; give at least one of " + str(list(PREFERENCES)))
        for p in self.preferences:
            if p not in PREFERENCES:
                raise GenerateError(f"unknown preference {p!r}; valid preferences: {list(PREFERENCES)}")
        if len(set(self.scenarios)) != len(self.scenarios) or len(set(self.preferences)) != len(self.preferences):
            raise GenerateError(f"duplicate scenario or preference in {self.scenarios} / {self.preferences}")
        for name in ("episodes", "workers", "num_shards", "max_attempts"):
            value = getattr(self, name)
            if not isinstance(value, int) or value <= 0:
                raise GenerateError(f"--{name} must be a positive integer, got {value!r}")
        if not isinstance(self.first_slot, int) or self.first_slot < 0:
            raise GenerateError(f"--first_slot must be a non-negative integer, got {self.first_slot!r}")
        if self.first_slot + self.episodes >= ATTEMPT_STRIDE:
            raise GenerateError(f"--first_slot + --episodes must be below {ATTEMPT_STRIDE}, "
                                f"got {self.first_slot} + {self.episodes}")
        if not 0 <= self.shard_index < self.num_shards:
            raise GenerateError(f"--shard_index must be in [0, {self.num_shards}), got {self.shard_index}")
        if self.start_gap_below is not None and not 0 < self.start_gap_below <= GAP_CAP:
            raise GenerateError(f"--start_gap_below must be in (0, {GAP_CAP}] metres (the gaps are capped at "
                                f"{GAP_CAP} m), got {self.start_gap_below!r}")
        if self.keep not in KEEP_MODES:
            raise GenerateError(f"unknown --keep={self.keep!r}; valid: {list(KEEP_MODES)}")
        if self.resume and self.overwrite:
            raise GenerateError("--resume and --overwrite exclude each other")
        from .experts import make_expert

        try:
            make_expert(self.expert, PREFERENCES[0], **self.expert_options)
        except ValueError as err:
            raise GenerateError(str(err)) from None
        from .recorder import check_sim_options

        try:
            check_sim_options(self.sim_options)
        except ValueError as err:
            raise GenerateError(str(err)) from None
        if self.driver is not None:
            if self.keep != "all":
                raise GenerateError(f"--driver={self.driver!r} needs --keep=all (got --keep={self.keep}): "
                                    "the states where the driving policy fails are the ones its data is for")
            from .recorder import PolicyDriver

            try:
                PolicyDriver(self.driver)
            except ValueError as err:
                raise GenerateError(f"--driver: {err}") from None

    def content_options(self) -> dict:
        """The options that decide the dataset's content (a resume must match them)."""
        return {
            "scenarios": list(self.scenarios), "preferences": list(self.preferences),
            "episodes": self.episodes, "repo_id": self.repo_id, "num_shards": self.num_shards,
            "shard_index": self.shard_index, "keep": self.keep, "max_attempts": self.max_attempts,
            "expert": self.expert,
            # only when set, so that datasets written before the field existed still resume
            **({"expert_options": dict(self.expert_options)} if self.expert_options else {}),
            **({"driver": self.driver} if self.driver else {}),
            **({"first_slot": self.first_slot} if self.first_slot else {}),
            **({"sim_options": dict(self.sim_options)} if self.sim_options else {}),
            **({"start_gap_below": self.start_gap_below} if self.start_gap_below is not None else {}),
        }


# --------------------------------------------------------------------------- slots
def episode_index(preference: str, slot: int, attempt: int) -> int:
    """Train-split episode played by attempt `attempt` of slot `slot` (module docstring)."""
    return PREFERENCE_ID[preference] + 2 * (slot + attempt * ATTEMPT_STRIDE)


def all_slots(cfg: GenerateConfig) -> list[tuple[str, str, int]]:
    slots = range(cfg.first_slot, cfg.first_slot + cfg.episodes)
    return [(s, p, k) for s in cfg.scenarios for p in cfg.preferences for k in slots]


def shard_range(total: int, num_shards: int, shard_index: int) -> tuple[int, int]:
    return total * shard_index // num_shards, total * (shard_index + 1) // num_shards


def shard_slots(cfg: GenerateConfig) -> list[tuple[int, str, str, int]]:
    """(global slot number, scenario, preference, k) of this shard, in dataset order."""
    slots = all_slots(cfg)
    lo, hi = shard_range(len(slots), cfg.num_shards, cfg.shard_index)
    return [(g, *slots[g]) for g in range(lo, hi)]


def task_string(scenario: str, preference: str) -> str:
    return f"navigate to the goal in the {scenario} scenario with the {preference} preference"


# --------------------------------------------------------------------------- features
def dataset_features(sim_options: dict | None = None) -> dict:
    from lerobot_env_ldp import STATE_NAMES, SimParams
    from lerobot_env_ldp.observation import path_names

    p = SimParams.from_options(**(sim_options or {}))  # the costmap size and path points set the shapes
    n = p.costmap_size
    return {
        COSTMAP_KEY: {"dtype": "image", "shape": (n, n, 3), "names": ["height", "width", "channel"]},
        "observation.state": {"dtype": "float32", "shape": (len(STATE_NAMES),), "names": list(STATE_NAMES)},
        "observation.environment_state": {"dtype": "float32", "shape": (2 * len(p.path_keep),), "names": list(path_names(p.path_keep))},
        "action": {"dtype": "float32", "shape": (2,), "names": ["speed", "steering"]},
        "scenario": {"dtype": "string", "shape": (1,), "names": None},
        "preference": {"dtype": "string", "shape": (1,), "names": None},
        "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
        "next.done": {"dtype": "bool", "shape": (1,), "names": None},
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
    }


def encode_png(image: np.ndarray) -> bytes:
    """PNG exactly as LeRobot's add_frame writes it (PIL, compress_level 6)."""
    import PIL.Image

    buf = io.BytesIO()
    PIL.Image.fromarray(image).save(buf, format="PNG", compress_level=6)
    return buf.getvalue()


# --------------------------------------------------------------------------- worker
_WORKER: dict = {}


def _worker_init() -> None:
    logging.getLogger().setLevel(logging.WARNING)


def slot_job(cfg: GenerateConfig, g: int, scenario: str, preference: str, k: int, staging: Path) -> tuple:
    """The picklable job of one slot for compute_slot."""
    return (g, scenario, preference, k, cfg.keep, cfg.max_attempts, (cfg.expert, cfg.expert_options), cfg.driver,
            cfg.sim_options, cfg.start_gap_below, str(staging))


def played_attempts(attempts: list[dict]) -> list[dict]:
    """The attempts that were played (not skipped by --start_gap_below): the expert's success
    rate counts these only."""
    return [a for a in attempts if a["outcome"] != OPEN_START]


def tight_start(env, episode_index: int, gap_below: float) -> tuple | None:
    """Reset to episode `episode_index`. Returns the reset's (obs, info) if it starts with an
    obstacle closer than `gap_below` metres to the front or rear bumper, else None."""
    start = env.reset(seed=int(episode_index))
    base = env.unwrapped
    gap = min(base.bumper_gaps())
    return start if gap < gap_below else None


def compute_slot(job: tuple) -> dict:
    """Play the attempts of one slot and stage the kept episode. Returns its summary."""
    (g, scenario, preference, k, keep, max_attempts, (expert_kind, expert_options), driver_spec, sim_options,
     start_gap_below, staging) = job
    from .experts import make_expert
    from .recorder import PolicyDriver, make_env, run_episode

    if driver_spec is not None and _WORKER.get("driver_spec") != driver_spec:
        _WORKER.update(driver_spec=driver_spec, driver=PolicyDriver(driver_spec))  # loaded once per worker
    driver = _WORKER.get("driver") if driver_spec is not None else None
    key = (scenario, preference, expert_kind, repr(sorted(expert_options.items())), repr(sorted(sim_options.items())))
    if _WORKER.get("key") != key:
        _WORKER.update(key=key, env=make_env(scenario, "train", **sim_options),
                       expert=make_expert(expert_kind, preference, **expert_options))
    env, expert = _WORKER["env"], _WORKER["expert"]
    attempts = []
    for j in range(max_attempts if keep == "success" or start_gap_below is not None else 1):
        idx = episode_index(preference, k, j)
        start = None
        if start_gap_below is not None:
            start = tight_start(env, idx, start_gap_below)
            if start is None:
                attempts.append({"episode_index": idx, "outcome": OPEN_START, "steps": 0})
                continue
        rec = run_episode(env, expert, scenario, preference, idx, record=True, driver=driver, start=start)
        attempts.append({"episode_index": idx, "outcome": rec.outcome, "steps": rec.length})
        if keep == "all" or rec.outcome == "success":
            break
    else:
        wanted = "success" if keep == "success" else "episode"
        if start_gap_below is not None:
            wanted += f" with a start gap below {start_gap_below} m"
        raise RuntimeError(
            f"slot {k} of ({scenario}, {preference}): no {wanted} in {max_attempts} attempts "
            f"(episodes {[a['episode_index'] for a in attempts]}); raise --max_attempts"
            + (" or use --keep=all" if keep == "success" else ""))
    meta = {
        "slot": g, "scenario": scenario, "preference": preference, "k": k,
        "env_episode_index": rec.episode_index, "outcome": rec.outcome, "length": len(rec.frames["action"]),
        "elapsed_time": rec.elapsed_time, "path_length": rec.path_length,
        "shortest_path_length": rec.shortest_path_length, "spl": rec.spl, "attempts": attempts,
    }
    f = rec.frames
    pngs = [encode_png(img) for img in f["costmap"]]
    offsets = np.cumsum([0] + [len(b) for b in pngs]).astype(np.int64)
    final = Path(staging) / f"slot-{g:07d}.npz"
    tmp = final.with_name(final.name + f".tmp{os.getpid()}")
    with open(tmp, "wb") as fh:
        np.savez(fh, png=np.frombuffer(b"".join(pngs), dtype=np.uint8), png_offsets=offsets,
                 state=f["state"], path=f["path"], action=f["action"], reward=f["reward"],
                 done=f["done"], success=f["success"], meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, final)
    return meta


def load_staged(path: Path) -> tuple[dict, dict]:
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    meta = json.loads(data.pop("meta").tobytes().decode())
    return meta, data


# --------------------------------------------------------------------------- writer
@contextlib.contextmanager
def fast_lerobot_writer():
    """Speed-ups of LeRobot's DatasetWriter that leave the data files unchanged:
    - image bytes are embedded in one batched call instead of one `datasets.map` call per
      row (about 1 s per 80-frame episode otherwise);
    - per-episode image statistics decode the PNG bytes handed over in the episode buffer
      instead of reloading PNG files (the same sample indices and the same pixels);
    - the histogram and quantile loops of the statistics are vectorized and image means
      are exact (`fast_stats`);
    - the throw-away `datasets.Dataset` built per episode gets a random fingerprint
      instead of a hash of its content (46 ms per episode; it is never cached)."""
    from datasets import arrow_dataset
    from datasets.fingerprint import generate_random_fingerprint
    from datasets.table import embed_table_storage
    from lerobot.datasets import compute_stats, dataset_writer

    original_embed = dataset_writer.embed_images
    original_sample = compute_stats.sample_images
    original_fingerprint = arrow_dataset.generate_fingerprint

    def embed_batched(dataset):
        fmt = dataset.format
        out = dataset.with_format("arrow").map(embed_table_storage, batched=True, batch_size=100_000)
        return out.with_format(**fmt)

    def sample_images(images):
        if images and isinstance(images[0], dict):
            import PIL.Image

            idx = compute_stats.sample_indices(len(images))
            arrays = [np.asarray(PIL.Image.open(io.BytesIO(images[i]["bytes"])).convert("RGB")) for i in idx]
            return np.stack(arrays).transpose(0, 3, 1, 2)
        return original_sample(images)

    import datasets

    datasets.disable_progress_bars()
    dataset_writer.embed_images = embed_batched
    compute_stats.sample_images = sample_images
    arrow_dataset.generate_fingerprint = lambda dataset: generate_random_fingerprint()
    try:
        with exact_fast_stats():
            yield
    finally:
        dataset_writer.embed_images = original_embed
        compute_stats.sample_images = original_sample
        arrow_dataset.generate_fingerprint = original_fingerprint


def append_episode(ds, meta: dict, data: dict) -> None:
    """Append one staged episode through LeRobot's writer (save_episode with a buffer)."""
    n = int(meta["length"])
    png, off = data["png"], data["png_offsets"]
    images = [{"bytes": png[off[i]:off[i + 1]].tobytes(), "path": f"frame-{i:06d}.png"} for i in range(n)]
    task = task_string(meta["scenario"], meta["preference"])
    values = {
        "episode_index": ds.meta.total_episodes,
        "frame_index": list(range(n)),
        "timestamp": [i / ds.meta.fps for i in range(n)],
        COSTMAP_KEY: images,
        "observation.state": list(data["state"]),
        "observation.environment_state": list(data["path"]),
        "action": list(data["action"]),
        "scenario": [meta["scenario"]] * n,
        "preference": [meta["preference"]] * n,
        "next.reward": list(data["reward"].reshape(n, 1)),
        "next.done": list(data["done"].reshape(n, 1)),
        "next.success": list(data["success"].reshape(n, 1)),
        "index": [],
        "task_index": [],
    }
    # Same key order as LeRobot's own episode buffer, so that even the column order of the
    # per-episode metadata matches what add_frame would have produced.
    buffer = {"size": n, "task": [task] * n, **{key: values[key] for key in ds.meta.features}}
    ds.writer.save_episode(episode_data=buffer)


# --------------------------------------------------------------------------- root state
def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise GenerateError(f"{path} is corrupt ({err}); move it away or use --overwrite=true") from err


def _write_json_atomic(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2))
    os.replace(tmp, path)


def prepare_root(cfg: GenerateConfig) -> tuple[Path, bool]:
    """Check ROOT against --resume/--overwrite. Returns (root, already_complete)."""
    root = Path(cfg.root)
    options = cfg.content_options()
    state_path = root / STAGING / "state.json"
    if root.exists() and not root.is_dir():
        raise GenerateError(f"--root={root} exists and is not a directory")
    entries = sorted(p.name for p in root.iterdir()) if root.is_dir() else []
    if entries and not (cfg.resume or cfg.overwrite):
        raise GenerateError(
            f"--root={root} already exists and is not empty; pass --resume=true to continue a "
            f"generation or --overwrite=true to replace it")
    ours = (root / SIDECAR).exists() or state_path.exists() or (root / BUILD).exists()
    if entries and cfg.overwrite:
        if not ours:
            raise GenerateError(
                f"--overwrite=true refused: {root} holds {entries[:5]} but no ldp-hub generation "
                f"({SIDECAR} or {STAGING}/state.json); delete it yourself if it is disposable")
        shutil.rmtree(root)
        entries = []
    if entries and cfg.resume:
        sidecar = _read_json(root / SIDECAR)
        state = _read_json(state_path)
        recorded = (sidecar or {}).get("options") or (state or {}).get("options")
        if recorded is None:
            raise GenerateError(
                f"--resume=true: {root} is not an ldp-hub generation root (no {SIDECAR} and no "
                f"{STAGING}/state.json); it holds {entries[:5]}")
        diff = {k: (recorded.get(k), options.get(k)) for k in sorted(options.keys() | recorded.keys())
                if recorded.get(k) != options.get(k)}  # a key on one side only differs too
        if diff:
            raise GenerateError(f"--resume=true with options that differ from the recorded run "
                                f"(recorded, given): {diff}")
        if sidecar is not None and sidecar.get("status") == "complete" and not (root / STAGING).exists():
            if not (root / "meta" / "info.json").exists():
                raise GenerateError(f"{root}: the sidecar says complete but meta/info.json is missing (partial root)")
            shutil.rmtree(root / BUILD, ignore_errors=True)  # a kill between the last two clean-ups
            return root, True
    (root / STAGING).mkdir(parents=True, exist_ok=True)
    _write_json_atomic(state_path, {"generator_version": GENERATOR_VERSION, "options": options})
    return root, False


def _quarantine(path: Path, why: str) -> None:
    bad = path.parent / "corrupt"
    bad.mkdir(exist_ok=True)
    log.warning("staged file %s is unreadable (%s); moved to %s and recomputed", path.name, why, bad)
    os.replace(path, bad / path.name)


# --------------------------------------------------------------------------- run
def generate(cfg: GenerateConfig) -> Path:
    cfg.validate()
    root, complete = prepare_root(cfg)
    if complete:
        log.info("%s is already complete; nothing to do", root)
        return root
    staging, build = root / STAGING, root / BUILD
    if (build / BUILD_DONE).exists():
        _install_build(root)
        return root
    slots = shard_slots(cfg)
    staged = {}
    for g, *_ in slots:
        path = staging / f"slot-{g:07d}.npz"
        if path.exists():
            staged[g] = path
    todo = [slot_job(cfg, g, s, p, k, staging) for g, s, p, k in slots if g not in staged]
    log.info("%d slots in this shard: %d staged, %d to compute with %d worker(s)", len(slots), len(staged), len(todo), cfg.workers)

    if build.exists():
        shutil.rmtree(build)  # the LeRobot part is rebuilt from the staging files
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset.create(cfg.repo_id, fps=FPS, features=dataset_features(cfg.sim_options), root=build, use_videos=False)
    from tqdm.auto import tqdm

    bar = tqdm(total=len(slots), desc=f"generate {cfg.repo_id}", unit="ep", disable=not cfg.progress, smoothing=0.05)
    records: list[dict] = []
    stats = {"attempts": 0, "successes": 0}
    t0 = time.perf_counter()
    pool = None
    if todo and cfg.workers > 1:
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")
        pool = mp.get_context("spawn").Pool(cfg.workers, initializer=_worker_init)
        computed = pool.imap(compute_slot, todo, chunksize=1)
    else:
        computed = map(compute_slot, todo)
    try:
        with fast_lerobot_writer():
            for g, *_ in slots:
                if g in staged:
                    try:
                        meta, data = load_staged(staged[g])
                    except Exception as err:  # noqa: BLE001 - any unreadable file is recomputed
                        _quarantine(staged[g], repr(err))
                        s, p, k = next(slot[1:] for slot in slots if slot[0] == g)
                        compute_slot(slot_job(cfg, g, s, p, k, staging))
                        meta, data = load_staged(staging / f"slot-{g:07d}.npz")
                else:
                    next(computed)
                    meta, data = load_staged(staging / f"slot-{g:07d}.npz")
                append_episode(ds, meta, data)
                records.append(meta)
                played = played_attempts(meta["attempts"])
                stats["attempts"] += len(played)
                stats["successes"] += sum(a["outcome"] == "success" for a in played)
                bar.update(1)
                bar.set_postfix(success=f"{stats['successes'] / stats['attempts']:.1%}",
                                ep_per_min=f"{60 * bar.n / max(time.perf_counter() - t0, 1e-9):.1f}")
        ds.finalize()
    finally:
        bar.close()
        if pool is not None:
            pool.terminate()
            pool.join()
    sidecar = {
        "generator": "ldp_hub.generate",
        "generator_version": GENERATOR_VERSION,
        "status": "complete",
        "options": cfg.content_options(),
        "episode_index_rule": "index = PREFERENCE_ID[preference] + 2 * (k + attempt * 2**20); "
                              "PREFERENCE_ID = {local: 0, global: 1}; train split",
        "fps": FPS,
        "attempts_total": stats["attempts"],
        "successes_total": stats["successes"],
        "episodes": [{"dataset_episode_index": i, **m} for i, m in enumerate(records)],
    }
    _write_json_atomic(build / SIDECAR, sidecar)
    if cfg.card:
        from .cards import write_card

        write_card(build)
    (build / BUILD_DONE).write_text("ok\n")
    _install_build(root)
    return root


def _install_build(root: Path) -> None:
    """Move the finished dataset from ROOT/.build into ROOT; restartable at any point."""
    build = root / BUILD
    for item in sorted(build.rglob("*")):
        if item.is_dir() or item.name == BUILD_DONE:
            continue
        rel = item.relative_to(build)
        target = root / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(item, target)
    # The sidecar moved last? It moved with the rest; drop the scaffolding now.
    shutil.rmtree(root / STAGING, ignore_errors=True)
    shutil.rmtree(build, ignore_errors=True)


def merge_shards(shard_roots: list[str | Path], repo_id: str, root: str | Path, card: bool = True,
                 mixed: bool = False) -> Path:
    """Merge shard datasets (in shard order) with LeRobot's aggregate_datasets, and merge
    their sidecars (episodes renumbered in order). With `mixed`, the roots may come from
    different generations (complete ones, any options); the sidecar then lists each part's
    options under options["parts"] and tags every episode with its part."""
    from lerobot.datasets.aggregate import aggregate_datasets

    roots = [Path(r) for r in shard_roots]
    sidecars = []
    for r in roots:
        sc = _read_json(r / SIDECAR)
        if sc is None or sc.get("status") != "complete":
            raise GenerateError(f"shard {r} is not a complete ldp-hub dataset (no complete {SIDECAR})")
        sidecars.append(sc)
    base = {k: v for k, v in sidecars[0]["options"].items() if k != "shard_index"}
    if not mixed:
        for r, sc in zip(roots, sidecars):
            other = {k: v for k, v in sc["options"].items() if k != "shard_index"}
            if other != base:
                raise GenerateError(f"shard {r} was generated with other options: {other} vs {base}; "
                                    "to merge different generations pass --merge_mixed=true")
        indices = [sc["options"]["shard_index"] for sc in sidecars]
        if indices != list(range(base["num_shards"])):
            raise GenerateError(f"shards must be given in order 0..{base['num_shards'] - 1}, got shard indices {indices}")
    root = Path(root)
    if root.exists():
        raise GenerateError(f"merge target {root} already exists")
    aggregate_datasets([sc["options"]["repo_id"] for sc in sidecars], repo_id, roots=roots, aggr_root=root)
    options = {**base, "num_shards": 1, "shard_index": 0, "repo_id": repo_id}
    episodes = [dict(e) for sc in sidecars for e in sc["episodes"]]
    if mixed:  # a root that is itself a mixed merge contributes its parts (a flat list)
        parts, first_part = [], []
        for sc in sidecars:
            first_part.append(len(parts))
            parts.extend(sc["options"].get("parts", [sc["options"]]))
        options = {"repo_id": repo_id, "parts": parts}
        episodes = [{**e, "part": first + e.get("part", 0)} for first, sc in zip(first_part, sidecars) for e in sc["episodes"]]
    for i, e in enumerate(episodes):
        e["dataset_episode_index"] = i
    merged = {**sidecars[0], "options": options,
              "merged_from_shards": len(roots), "episodes": episodes,
              "attempts_total": sum(sc["attempts_total"] for sc in sidecars),
              "successes_total": sum(sc["successes_total"] for sc in sidecars)}
    _write_json_atomic(root / SIDECAR, merged)
    if card:
        from .cards import write_card

        write_card(root)
    return root


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        cfg = draccus.parse(GenerateConfig, args=argv)
    except SystemExit as err:  # draccus/argparse report bad flags themselves
        return EXIT_USAGE if err.code else EXIT_OK
    try:
        if cfg.merge:
            root = merge_shards(cfg.merge, cfg.repo_id, cfg.root, card=cfg.card, mixed=cfg.merge_mixed)
        else:
            root = generate(cfg)
    except GenerateError as err:
        print(f"ldp-hub generate: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except (RuntimeError, OSError) as err:
        print(f"ldp-hub generate: failed: {err}; finished episodes are kept in {cfg.root}/{STAGING}, "
              f"rerun with --resume=true", file=sys.stderr)
        return EXIT_FAILURE
    print(f"dataset written to {root}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
