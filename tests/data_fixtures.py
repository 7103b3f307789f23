"""Helpers for the dataset tests: offline Hugging Face settings, small generated datasets,
and comparisons of two dataset roots. Datasets are built at test time in tmp dirs."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

# Offline and isolated before anything imports huggingface_hub or lerobot.
_HF = Path(tempfile.mkdtemp(prefix="ldp_test_hf_"))
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_HOME", str(_HF))
os.environ.setdefault("HF_LEROBOT_HOME", str(_HF / "lerobot"))
os.environ.setdefault("HF_DATASETS_CACHE", str(_HF / "datasets"))

import numpy as np  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

SMALL = {"scenarios": ["static", "dynamic"], "preferences": ["local", "global"], "episodes": 1}


def generate_args(root: Path, **overrides) -> list[str]:
    opts = {**SMALL, "root": str(root), "repo_id": "test/ldp_nav", "progress": False, **overrides}
    out = []
    for k, v in opts.items():
        if isinstance(v, list):
            v = "[" + ",".join(v) + "]"
        elif isinstance(v, bool):
            v = str(v).lower()
        out.append(f"--{k}={v}")
    return out


def make_dataset(root: Path, **overrides) -> Path:
    from ldp_hub.generate import main

    code = main(generate_args(root, **overrides))
    assert code == 0, f"generate exited with {code}"
    return root


def read_tables(root: Path, sub: str) -> "pq.Table":
    import pyarrow as pa

    files = sorted((Path(root) / sub).glob("*/*.parquet"))
    assert files, f"no parquet under {root}/{sub}"
    return pa.concat_tables([pq.read_table(f) for f in files])


def sidecar(root: Path) -> dict:
    return json.loads((Path(root) / "meta" / "ldp_generation.json").read_text())


def assert_same_dataset(a: Path, b: Path, *, exact_stats: bool = True) -> None:
    """Same frames (every column, bit for bit), same episode metadata, same tasks, same
    info.json, same sidecar episodes and (exactly or to float tolerance) the same stats.

    exact_stats=False is for merged shards: LeRobot's aggregate_datasets combines the
    shards' stats, and for the bookkeeping columns episode_index / index / task_index it
    combines the shard-local values (their stats are not renumbered); those three are
    skipped, every feature's stats must agree to float tolerance."""
    ta, tb = read_tables(a, "data"), read_tables(b, "data")
    assert ta.column_names == tb.column_names
    for c in ta.column_names:
        assert ta[c].equals(tb[c]), f"data column {c} differs between {a} and {b}"
    ea, eb = read_tables(a, "meta/episodes"), read_tables(b, "meta/episodes")
    for c in ("episode_index", "tasks", "length", "dataset_from_index", "dataset_to_index"):
        assert ea[c].equals(eb[c]), f"episode metadata {c} differs"
    assert pq.read_table(Path(a) / "meta/tasks.parquet").equals(pq.read_table(Path(b) / "meta/tasks.parquet"))
    ia = json.loads((Path(a) / "meta/info.json").read_text())
    ib = json.loads((Path(b) / "meta/info.json").read_text())
    for k in ("features", "fps", "total_episodes", "total_frames", "total_tasks", "codebase_version"):
        assert ia[k] == ib[k], f"info.json {k} differs"
    sa, sb = sidecar(a)["episodes"], sidecar(b)["episodes"]
    assert sa == sb
    stats_a = json.loads((Path(a) / "meta/stats.json").read_text())
    stats_b = json.loads((Path(b) / "meta/stats.json").read_text())
    if exact_stats:
        assert stats_a == stats_b
    else:
        assert stats_a.keys() == stats_b.keys()
        for key in set(stats_a) - {"episode_index", "index", "task_index"}:
            for s in ("min", "max", "mean", "count"):
                np.testing.assert_allclose(np.asarray(stats_a[key][s], float), np.asarray(stats_b[key][s], float),
                                           rtol=1e-5, atol=1e-6, err_msg=f"stats {key}/{s}")
