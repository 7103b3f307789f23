"""The generator: keys, determinism over workers, resume after SIGKILL, shards, bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from data_fixtures import assert_same_dataset, generate_args, make_dataset, read_tables, sidecar

from ldp_hub import generate as gen


@pytest.fixture(scope="module")
def one_run(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("one") / "ds", workers=1)


# --------------------------------------------------------------------------- content
def test_keys_shapes_dtypes_and_metadata(one_run):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot_env_ldp import STATE_NAMES

    ds = LeRobotDataset("test/ldp_nav", root=one_run)
    info = ds.meta.info
    assert info["fps"] == 2.5 and ds.fps == 2.5
    f = info["features"]
    assert f["observation.images.costmap"]["dtype"] == "image"
    assert tuple(f["observation.images.costmap"]["shape"]) == (84, 84, 3)
    assert f["observation.state"]["names"] == list(STATE_NAMES)
    assert f["observation.environment_state"]["names"] == [f"path{k}_{a}" for k in (20, 40, 60, 80) for a in "xy"]
    assert f["action"]["names"] == ["speed", "steering"]
    for key in ("scenario", "preference"):
        assert f[key]["dtype"] == "string"
    for key in ("next.reward", "next.done", "next.success"):
        assert key in f
    assert ds.num_episodes == 4
    item = ds[0]
    assert item["observation.images.costmap"].shape == (3, 84, 84)
    assert item["observation.state"].shape == (5,) and item["observation.environment_state"].shape == (8,)
    assert item["action"].shape == (2,)
    assert item["scenario"] == "static" and item["preference"] == "local"
    assert item["task"] == "navigate to the goal in the static scenario with the local preference"
    # Episode order: scenarios, then preferences, then slots; all successful (keep=success).
    sc = sidecar(one_run)
    assert [(e["scenario"], e["preference"]) for e in sc["episodes"]] == [
        ("static", "local"), ("static", "global"), ("dynamic", "local"), ("dynamic", "global")]
    assert all(e["outcome"] == "success" for e in sc["episodes"])
    for e in sc["episodes"]:
        # the deterministic replacement rule: attempt j of slot k
        assert [a["episode_index"] for a in e["attempts"]] == [
            gen.episode_index(e["preference"], e["k"], j) for j in range(len(e["attempts"]))]
        assert e["env_episode_index"] == e["attempts"][-1]["episode_index"]
    # Frame-level outcomes: the last frame of a kept episode is done and successful.
    t = read_tables(one_run, "data")
    ep = t["episode_index"].to_numpy()
    done = t["next.done"].to_numpy()
    ok = t["next.success"].to_numpy()
    for i in range(4):
        idx = np.flatnonzero(ep == i)
        assert done[idx[-1]] and ok[idx[-1]] and not done[idx[:-1]].any()
    assert sc["generator_version"] == gen.GENERATOR_VERSION and sc["status"] == "complete"
    assert not (one_run / ".staging").exists() and not (one_run / ".build").exists()


def test_frames_are_what_the_env_returned(one_run):
    """Replaying the recorded actions in the env reproduces every stored observation."""
    import gymnasium as gym
    import lerobot_env_ldp  # noqa: F401
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("test/ldp_nav", root=one_run)
    e = sidecar(one_run)["episodes"][2]  # dynamic, local
    env = gym.make("lerobot_env_ldp/Dynamic-v0", split="train")
    obs, _ = env.reset(seed=e["env_episode_index"])
    start = int(ds.meta.episodes[2]["dataset_from_index"])
    for t in range(e["length"]):
        item = ds[start + t]
        image = (item["observation.images.costmap"] * 255).round().byte().permute(1, 2, 0).numpy()
        assert np.array_equal(image, obs["pixels"]["costmap"])  # lossless
        np.testing.assert_array_equal(item["observation.state"].numpy(), obs["agent_pos"])
        np.testing.assert_array_equal(item["observation.environment_state"].numpy(), obs["environment_state"])
        obs, r, term, trunc, info = env.step(item["action"].numpy())
        assert np.float32(r) == item["next.reward"].item()
    assert info["is_success"]


def test_delta_timestamps_to2_t8(one_run):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    obs = [-0.4, 0.0]
    dt = {"observation.images.costmap": obs, "observation.state": obs, "observation.environment_state": obs,
          "action": [round(0.4 * i, 1) for i in range(-1, 7)]}
    ds = LeRobotDataset("test/ldp_nav", root=one_run, delta_timestamps=dt)
    item = ds[0]  # first frame: the past is padded
    assert item["observation.images.costmap"].shape == (2, 3, 84, 84)
    assert item["observation.state"].shape == (2, 5)
    assert item["action"].shape == (8, 2)
    assert item["observation.state_is_pad"].tolist() == [True, False]
    assert item["action_is_pad"].tolist() == [True] + [False] * 7
    mid = ds[5]
    assert not mid["action_is_pad"].any()
    plain = LeRobotDataset("test/ldp_nav", root=one_run)
    np.testing.assert_array_equal(mid["action"][1].numpy(), plain[5]["action"].numpy())
    np.testing.assert_array_equal(mid["observation.state"][0].numpy(), plain[4]["observation.state"].numpy())


def test_fast_writer_equals_lerobot_add_frame(tmp_path):
    """Our writer path (buffer + batched embedding) gives the same files as add_frame."""
    import io

    import PIL.Image
    import pyarrow.parquet as pq
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    staging = tmp_path / "st"
    staging.mkdir()
    gen.compute_slot(gen.slot_job(gen.GenerateConfig(keep="all", max_attempts=1), 0, "dynamic", "global", 0, staging))
    meta, data = gen.load_staged(staging / "slot-0000000.npz")
    roots = {}
    for mode in ("stock", "fast"):
        roots[mode] = tmp_path / mode
        ds = LeRobotDataset.create("test/eq", fps=gen.FPS, features=gen.dataset_features(), root=roots[mode], use_videos=False)
        if mode == "stock":
            off = data["png_offsets"]
            for i in range(meta["length"]):
                img = np.asarray(PIL.Image.open(io.BytesIO(data["png"][off[i]:off[i + 1]].tobytes())))
                ds.add_frame({gen.COSTMAP_KEY: img, "observation.state": data["state"][i],
                              "observation.environment_state": data["path"][i], "action": data["action"][i],
                              "scenario": meta["scenario"], "preference": meta["preference"],
                              "next.reward": data["reward"][i:i + 1], "next.done": data["done"][i:i + 1],
                              "next.success": data["success"][i:i + 1],
                              "task": gen.task_string(meta["scenario"], meta["preference"])})
            ds.save_episode()
        else:
            with gen.fast_lerobot_writer():
                gen.append_episode(ds, meta, data)
        ds.finalize()
    for rel in ("data/chunk-000/file-000.parquet", "meta/tasks.parquet"):
        assert pq.read_table(roots["stock"] / rel).equals(pq.read_table(roots["fast"] / rel)), rel
    # The costmap's mean and std are exact here (pixel counts in float64), while LeRobot's
    # running float32 sums drift (its std by 8% on this episode; see ldp_hub/fast_stats.py):
    # they are checked against the pixels. Everything else is bit-identical.
    off = data["png_offsets"]
    pixels = np.stack([np.asarray(PIL.Image.open(io.BytesIO(data["png"][off[i]:off[i + 1]].tobytes())))
                       for i in range(meta["length"])]).astype(np.float64) / 255.0
    exact = {"mean": pixels.mean(axis=(0, 1, 2)), "std": pixels.std(axis=(0, 1, 2))}
    approx = {f"stats/{gen.COSTMAP_KEY}/{stat}": value for stat, value in exact.items()}
    rel = "meta/episodes/chunk-000/file-000.parquet"
    stock_eps, fast_eps = (pq.read_table(roots[m] / rel) for m in ("stock", "fast"))
    assert stock_eps.column_names == fast_eps.column_names
    for name in stock_eps.column_names:
        if name in approx:
            got = np.array(fast_eps[name].to_pylist(), float).ravel()
            np.testing.assert_allclose(got, approx[name], rtol=1e-5)
        else:
            assert stock_eps[name].equals(fast_eps[name]), name
    rel = "meta/info.json"
    assert json.loads((roots["stock"] / rel).read_text()) == json.loads((roots["fast"] / rel).read_text()), rel
    stock, fast = (json.loads((roots[m] / "meta/stats.json").read_text()) for m in ("stock", "fast"))
    assert stock.keys() == fast.keys()
    for key in stock:
        for stat in stock[key]:
            if f"stats/{key}/{stat}" in approx:
                np.testing.assert_allclose(np.ravel(fast[key][stat]), approx[f"stats/{key}/{stat}"], rtol=1e-5)
            else:
                assert fast[key][stat] == stock[key][stat], (key, stat)


def test_fast_stats_match_lerobot():
    """Histograms and quantiles bit-identical; image mean and std exact (float64 counts)."""
    from lerobot.datasets import compute_stats as cs

    from ldp_hub.fast_stats import exact_fast_stats

    rng = np.random.default_rng(0)
    cases = [(rng.standard_normal((65, 200)).astype(np.float32), 0, False),
             (rng.standard_normal((3, 2)).astype(np.float32), 0, False),
             (np.ones((40, 1), np.float32), 0, False),
             (rng.random((50, 1)) > 0.9, 0, False),
             (rng.choice(np.array([0, 100, 200, 255], np.uint8), size=(20, 3, 84, 84)), (0, 2, 3), True),
             (rng.integers(0, 256, size=(5, 3, 84, 84), dtype=np.uint8), (0, 2, 3), True)]
    for array, axis, keepdims in cases:
        ref = cs.get_feature_stats(array, axis=axis, keepdims=keepdims)
        with exact_fast_stats():
            new = cs.get_feature_stats(array, axis=axis, keepdims=keepdims)
        assert ref.keys() == new.keys()
        for stat in ref:
            assert ref[stat].dtype == new[stat].dtype and ref[stat].shape == new[stat].shape, stat
            if array.ndim == 4 and stat in ("mean", "std"):
                exact = getattr(array.astype(np.float64), stat)(axis=(0, 2, 3), keepdims=True)
                np.testing.assert_allclose(new[stat], exact, rtol=1e-6)
            else:
                np.testing.assert_array_equal(new[stat], ref[stat], err_msg=stat)
    assert cs.get_feature_stats.__module__ == "lerobot.datasets.compute_stats"  # restored


def test_keep_all_records_outcomes(tmp_path):
    root = make_dataset(tmp_path / "all", scenarios=["maze"], preferences=["local"], episodes=1, keep="all")
    e = sidecar(root)["episodes"][0]
    assert len(e["attempts"]) == 1 and e["env_episode_index"] == gen.episode_index("local", 0, 0)
    assert e["outcome"] in ("success", "collision", "stuck")
    t = read_tables(root, "data")
    assert bool(t["next.success"].to_numpy()[-1]) == (e["outcome"] == "success")


def test_first_slot_plays_the_slots_after_an_earlier_generation(tmp_path, capsys):
    """--first_slot=N continues a generation of N episodes: its slot k is the slot k that a run
    with more episodes plays (the same episode and frames), and it is a content option."""
    small = {"scenarios": ["maze"], "preferences": ["global"], "keep": "all", "sim_options": "{max_steps: 6}"}
    both = make_dataset(tmp_path / "both", episodes=2, **small)
    later = make_dataset(tmp_path / "later", episodes=1, first_slot=1, **small)
    (e,) = sidecar(later)["episodes"]
    assert e["k"] == 1 and e["env_episode_index"] == gen.episode_index("global", 1, 0)
    assert e["env_episode_index"] == sidecar(both)["episodes"][1]["env_episode_index"]
    assert sidecar(later)["options"]["first_slot"] == 1
    tb, tl = read_tables(both, "data"), read_tables(later, "data")
    n = e["length"]
    np.testing.assert_array_equal(tl["action"].to_numpy(zero_copy_only=False).tolist(),
                                  tb["action"].to_numpy(zero_copy_only=False)[-n:].tolist())
    assert gen.main(generate_args(later, episodes=1, first_slot=2, resume=True, **small)) == gen.EXIT_USAGE
    assert "first_slot" in capsys.readouterr().err


def test_start_gap_below_keeps_only_tight_starts(tmp_path):
    """--start_gap_below skips attempts whose start is open (recorded, not played, not counted
    in the expert's success rate) and keeps the first tight one, by the replacement rule."""
    import lerobot_env_ldp  # noqa: F401

    from ldp_hub.cards import render_card
    from ldp_hub.recorder import make_env

    gap = 0.5
    small = {"scenarios": ["static"], "preferences": ["global"], "keep": "all", "sim_options": "{max_steps: 4}",
             "start_gap_below": gap, "max_attempts": 60}
    root = make_dataset(tmp_path / "tight", episodes=2, **small)
    sc = sidecar(root)
    assert sc["options"]["start_gap_below"] == gap
    env = make_env("static")
    skipped = 0
    for e in sc["episodes"]:
        assert [a["episode_index"] for a in e["attempts"]] == [
            gen.episode_index("global", e["k"], j) for j in range(len(e["attempts"]))]
        *skips, kept = e["attempts"]
        assert all(a["outcome"] == gen.OPEN_START for a in skips) and kept["outcome"] != gen.OPEN_START
        assert e["env_episode_index"] == kept["episode_index"]
        for a in e["attempts"]:
            env.reset(seed=a["episode_index"])
            base = env.unwrapped
            tight = min(base.bumper_gaps()) < gap
            assert tight == (a is kept), a
        skipped += len(skips)
    assert skipped > 0  # most starts are open: the filter was exercised
    assert sc["attempts_total"] == 2  # the played attempts only
    assert "--start_gap_below=0.5" in render_card(root)
    assert "| static | global | 2 |" in render_card(root) and "(2) |" in render_card(root)


def test_tight_start_hands_its_reset_to_the_episode():
    """A played tight start is not reset twice: run_episode takes the reset tight_start made and
    records what a run that resets by itself records."""
    from ldp_hub.experts import make_expert
    from ldp_hub.recorder import make_env, run_episode

    env = make_env("static", max_steps=4)
    idx = next(i for i in range(200) if gen.tight_start(env, i, 0.5) is not None)
    start = gen.tight_start(env, idx, 0.5)
    reused = run_episode(env, make_expert("mppi", "global"), "static", "global", idx, start=start)
    fresh = run_episode(env, make_expert("mppi", "global"), "static", "global", idx)
    assert reused.outcome == fresh.outcome
    for key in fresh.frames:
        np.testing.assert_array_equal(reused.frames[key], fresh.frames[key], err_msg=key)
    assert gen.tight_start(env, idx, 0.0) is None  # no gap is below 0 m


def test_replacement_rule():
    # local even, global odd, private per-slot sequences, no collisions between slots
    seen = {(p, k, j): gen.episode_index(p, k, j) for p in ("local", "global") for k in range(50) for j in range(5)}
    assert len(set(seen.values())) == len(seen)
    assert gen.episode_index("local", 3, 0) == 6 and gen.episode_index("global", 3, 0) == 7
    assert gen.episode_index("local", 3, 1) == 6 + 2 * gen.ATTEMPT_STRIDE


# --------------------------------------------------------------------------- determinism
@pytest.mark.slow
def test_one_worker_equals_two_workers(one_run, tmp_path):
    two = make_dataset(tmp_path / "two", workers=2)
    assert_same_dataset(one_run, two)


@pytest.mark.slow
def test_sigkill_and_resume_equals_uninterrupted(one_run, tmp_path):
    root = tmp_path / "killed"
    cmd = [sys.executable, "-c", "import sys; from ldp_hub.generate import main; sys.exit(main(sys.argv[1:]))",
           *generate_args(root, workers=2)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if len(list((root / ".staging").glob("slot-*.npz"))) >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the generator finished before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)  # the writer and its workers, mid-run
    proc.wait()
    assert gen.main(generate_args(root, workers=1)) == gen.EXIT_USAGE  # no --resume: refused
    assert gen.main(generate_args(root, workers=1, resume=True)) == 0
    assert_same_dataset(one_run, root)


def test_interrupted_install_is_finished_by_resume(one_run, tmp_path, monkeypatch):
    """A kill while the finished dataset is moved into ROOT: resume completes the move."""
    root = tmp_path / "inst"
    real_replace = os.replace
    moved = {"n": 0}

    def flaky_replace(src, dst):
        if "/.build/" in str(src) and not str(src).endswith(".tmp"):
            moved["n"] += 1
            if moved["n"] == 3:
                raise KeyboardInterrupt("simulated kill")
        return real_replace(src, dst)

    monkeypatch.setattr(gen.os, "replace", flaky_replace)
    with pytest.raises(KeyboardInterrupt):
        gen.main(generate_args(root))
    monkeypatch.setattr(gen.os, "replace", real_replace)
    assert (root / gen.BUILD / gen.BUILD_DONE).exists()
    assert gen.main(generate_args(root, resume=True)) == 0
    assert_same_dataset(one_run, root)
    assert gen.main(generate_args(root, resume=True)) == 0  # complete: nothing to do


@pytest.mark.slow
def test_shards_merge_to_one_run(one_run, tmp_path):
    shards = [make_dataset(tmp_path / f"shard{i}", num_shards=2, shard_index=i) for i in range(2)]
    assert [len(sidecar(s)["episodes"]) for s in shards] == [2, 2]
    merged = tmp_path / "merged"
    assert gen.main([f"--merge=[{shards[0]},{shards[1]}]", f"--root={merged}", "--repo_id=test/ldp_nav"]) == 0
    assert_same_dataset(one_run, merged, exact_stats=False)
    assert (merged / "README.md").exists()
    assert gen.main([f"--merge=[{shards[1]},{shards[0]}]", f"--root={tmp_path / 'm2'}"]) == gen.EXIT_USAGE


def test_corrupt_staged_file_is_quarantined_and_recomputed(one_run, tmp_path):
    root = tmp_path / "corrupt"
    (root / gen.STAGING).mkdir(parents=True)
    gen.GenerateConfig(**{"root": str(root), "repo_id": "test/ldp_nav", "scenarios": ["static", "dynamic"], "episodes": 1})
    state = {"generator_version": gen.GENERATOR_VERSION, "options": gen.GenerateConfig(
        root=str(root), repo_id="test/ldp_nav", scenarios=["static", "dynamic"], episodes=1).content_options()}
    (root / gen.STAGING / "state.json").write_text(json.dumps(state))
    (root / gen.STAGING / "slot-0000001.npz").write_bytes(b"PK\x03\x04 truncated")
    assert gen.main(generate_args(root, resume=True)) == 0
    assert_same_dataset(one_run, root)


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("override, needle", [
    ({"scenarios": ["static", "forest"]}, "unknown scenario 'forest'"),
    ({"preferences": ["fast"]}, "unknown preference 'fast'"),
    ({"episodes": 0}, "--episodes must be a positive integer, got 0"),
    ({"episodes": -3}, "--episodes must be a positive integer, got -3"),
    ({"workers": 0}, "--workers must be a positive integer"),
    ({"first_slot": -1}, "--first_slot must be a non-negative integer, got -1"),
    ({"first_slot": 2**20}, "--first_slot + --episodes must be below 1048576, got 1048576 + 1"),
    ({"keep": "some"}, "unknown --keep='some'"),
    ({"start_gap_below": 0}, "--start_gap_below must be in (0, 1.0] metres (the gaps are capped at 1.0 m), got 0"),
    ({"start_gap_below": 1.5}, "--start_gap_below must be in (0, 1.0] metres"),
    ({"num_shards": 2, "shard_index": 2}, "--shard_index must be in [0, 2)"),
    ({"expert": "sac"}, "unknown expert 'sac'"),
    ({"expert_options": "{arrival: 0.3}"}, "unknown MPPI option(s) ['arrival']"),
    ({"driver": "ldp_hub/pretrained/ldp"}, "needs --keep=all (got --keep=success)"),
    ({"driver": "no/such/folder", "keep": "all"}, "--driver: unknown policy 'no/such/folder'"),
    ({"driver": "expert:global", "keep": "all"}, "a driver must be a LeRobot checkpoint"),
    ({"sim_options": "{beams: 2000}"}, "--sim_options: unknown simulator option(s) ['beams']"),
    ({"sim_options": "{max_steps: long}"}, "--sim_options: invalid simulator option value(s) in {'max_steps': 'long'}"),
])
def test_bad_options(tmp_path, capsys, override, needle):
    root = tmp_path / "ds"
    assert gen.main(generate_args(root, **override)) == gen.EXIT_USAGE
    assert needle in capsys.readouterr().err
    assert not root.exists()


def test_existing_root_needs_resume_or_overwrite(one_run, tmp_path, capsys):
    before = {p: p.stat().st_mtime_ns for p in one_run.rglob("*")}
    assert gen.main(generate_args(one_run)) == gen.EXIT_USAGE
    assert "--resume=true" in capsys.readouterr().err
    assert {p: p.stat().st_mtime_ns for p in one_run.rglob("*")} == before  # nothing touched
    # resume with other options is refused, naming the difference
    assert gen.main(generate_args(one_run, episodes=2, resume=True)) == gen.EXIT_USAGE
    assert "'episodes': (1, 2)" in capsys.readouterr().err
    assert gen.main(generate_args(one_run, resume=True, overwrite=True)) == gen.EXIT_USAGE


def test_foreign_root_is_never_deleted(tmp_path, capsys):
    root = tmp_path / "mine"
    root.mkdir()
    (root / "thesis.tex").write_text("precious")
    assert gen.main(generate_args(root, overwrite=True)) == gen.EXIT_USAGE
    assert "refused" in capsys.readouterr().err
    assert gen.main(generate_args(root, resume=True)) == gen.EXIT_USAGE
    assert "not an ldp-hub generation root" in capsys.readouterr().err
    assert (root / "thesis.tex").read_text() == "precious"


def test_corrupt_state_and_partial_root(tmp_path, capsys):
    root = tmp_path / "bad"
    (root / gen.STAGING).mkdir(parents=True)
    (root / gen.STAGING / "state.json").write_text("{not json")
    assert gen.main(generate_args(root, resume=True)) == gen.EXIT_USAGE
    assert "corrupt" in capsys.readouterr().err
    assert (root / gen.STAGING / "state.json").read_text() == "{not json"
    partial = tmp_path / "partial"
    (partial / "meta").mkdir(parents=True)
    opts = gen.GenerateConfig(root=str(partial), repo_id="test/ldp_nav", scenarios=["static", "dynamic"], episodes=1).content_options()
    (partial / gen.SIDECAR).write_text(json.dumps({"status": "complete", "options": opts}))
    assert gen.main(generate_args(partial, resume=True)) == gen.EXIT_USAGE
    assert "partial root" in capsys.readouterr().err


def test_expert_options_reach_the_expert_and_the_sidecar(one_run, tmp_path, capsys):
    """--expert_options is passed to every worker's expert and recorded with the content options
    (so a resume must match it); left empty, the options are those of datasets written before it."""
    assert "expert_options" not in gen.GenerateConfig(root=str(tmp_path / "x"), episodes=1).content_options()
    root = make_dataset(tmp_path / "arrive", workers=1, expert_options="{arrival_radius: 0.3}")
    assert sidecar(root)["options"]["expert_options"] == {"arrival_radius": 0.3}
    slow, quick = ({(e["scenario"], e["preference"]): e["elapsed_time"] for e in sidecar(r)["episodes"]} for r in (one_run, root))
    assert sum(quick.values()) < sum(slow.values())  # the expert no longer slows down at the goal
    # a resume without the options would continue another dataset: refused, naming the difference
    assert gen.main(generate_args(root, resume=True)) == gen.EXIT_USAGE
    assert "expert_options" in capsys.readouterr().err


# --------------------------------------------------------------------------- driver (DAgger)
DRIVER = "ldp_hub/pretrained/ldp@sampler=DDIM;num_inference_steps=2;n_action_steps=1"


@pytest.fixture(scope="module")
def driven(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("driven") / "ds", scenarios=["static"], preferences=["global"],
                        episodes=2, keep="all", driver=DRIVER)


def test_a_driver_drives_and_the_expert_labels(driven):
    """Replaying the driver's actions (the last action of each next frame's state) reproduces
    every frame, and an expert fed those states gives exactly the recorded actions."""
    from ldp_hub.cards import measure
    from ldp_hub.experts import make_expert
    from ldp_hub.recorder import make_env

    t = read_tables(driven, "data")
    episodes = sidecar(driven)["episodes"]
    assert sidecar(driven)["options"]["driver"] == DRIVER and len(episodes) == 2
    env, expert = make_env("static", "train"), make_expert("mppi", "global")
    drove = []
    for e in episodes:
        rows = t["episode_index"].to_numpy() == e["dataset_episode_index"]
        states = np.stack(t["observation.state"].to_numpy()[rows])
        labels = np.stack(t["action"].to_numpy()[rows])
        executed = states[1:, 3:5]
        assert e["length"] == len(states)
        obs, info = env.reset(seed=e["env_episode_index"])
        expert.reset(env.unwrapped.privileged(), seed=e["env_episode_index"])
        for i in range(len(states)):
            np.testing.assert_array_equal(obs["agent_pos"], states[i])
            np.testing.assert_array_equal(np.asarray(expert.act(obs, info, env.unwrapped.privileged()), np.float32), labels[i])
            if i + 1 < len(states):
                obs, _, _, _, info = env.step(executed[i])
        if len(states) > 10:
            drove.append(not np.allclose(executed, labels[:-1], atol=1e-3))
    assert drove and all(drove)  # the policy's actions were executed, not the expert's
    assert DRIVER in (driven / "README.md").read_text()
    times = [e["elapsed_time"] for e in episodes if e["outcome"] == "success"]  # the card's time: successes only
    np.testing.assert_allclose(measure(driven)["groups"][("static", "global")]["mean_time_s"],
                               np.mean(times) if times else np.nan)


@pytest.mark.slow
def test_a_driven_dataset_is_the_same_with_two_workers(driven, tmp_path):
    two = make_dataset(tmp_path / "two", scenarios=["static"], preferences=["global"], episodes=2, keep="all",
                       driver=DRIVER, workers=2)
    assert_same_dataset(driven, two)


def test_expert_and_driver_data_merge_with_merge_mixed(one_run, driven, tmp_path, capsys):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    merged = tmp_path / "mixed"
    args = [f"--merge=[{one_run},{driven}]", f"--root={merged}", "--repo_id=test/mixed"]
    assert gen.main(args) == gen.EXIT_USAGE
    assert "--merge_mixed=true" in capsys.readouterr().err and not merged.exists()
    assert gen.main([*args, "--merge_mixed=true"]) == 0
    sc = sidecar(merged)
    assert sc["options"]["parts"] == [sidecar(one_run)["options"], sidecar(driven)["options"]]
    n = len(sidecar(one_run)["episodes"])
    assert [e["part"] for e in sc["episodes"]] == [0] * n + [1, 1]
    assert LeRobotDataset("test/mixed", root=merged).meta.total_episodes == n + 2
    card = (merged / "README.md").read_text()
    assert "--merge_mixed=true" in card and DRIVER in card and "--expert=mppi" in card
    again = tmp_path / "again"  # a mixed merge of a mixed merge: one flat list of parts
    assert gen.main([f"--merge=[{merged},{driven}]", f"--root={again}", "--repo_id=test/mixed", "--merge_mixed=true"]) == 0
    assert len(sidecar(again)["options"]["parts"]) == 3
    assert [e["part"] for e in sidecar(again)["episodes"]] == [0] * n + [1, 1, 2, 2]
    twice = tmp_path / "twice"  # a root listed twice is copied twice: how a small part is oversampled
    assert gen.main([f"--merge=[{one_run},{driven},{driven}]", f"--root={twice}", "--repo_id=test/mixed",
                     "--merge_mixed=true"]) == 0
    assert [e["part"] for e in sidecar(twice)["episodes"]] == [0] * n + [1, 1, 2, 2]
    assert LeRobotDataset("test/mixed", root=twice).meta.total_episodes == n + 4


def test_sim_options_reach_every_episode_and_the_sidecar(tmp_path, capsys):
    """--sim_options sets the simulator of every episode (here the original's 2000 beams and a
    10-step limit) and is a content option, so a resume must repeat it."""
    root = make_dataset(tmp_path / "sim", scenarios=["maze"], preferences=["global"], episodes=2, keep="all",
                        sim_options="{n_beams: 2000, max_steps: 10}")
    sc = sidecar(root)
    assert sc["options"]["sim_options"] == {"n_beams": 2000, "max_steps": 10}
    assert all(e["length"] <= 10 for e in sc["episodes"])
    t = read_tables(root, "data")
    assert len(t) == sum(e["length"] for e in sc["episodes"])
    assert gen.main(generate_args(root, scenarios=["maze"], preferences=["global"], episodes=2, keep="all",
                                  resume=True)) == gen.EXIT_USAGE
    assert "sim_options" in capsys.readouterr().err
