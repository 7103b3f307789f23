"""Dataset cards: templates in dataset_cards/, rendered with statistics measured from the data.

`render_card(root)` reads the dataset at ROOT (meta/info.json, the data parquet files, the
sidecar meta/ldp_generation.json) and fills the template; `write_card(root)` writes it to
ROOT/README.md. `validate_card(text)` checks the YAML front matter offline with
huggingface_hub's own card parser and the fields the Hub and LeRobot rely on.
"""

from __future__ import annotations

import json
import string
from collections import defaultdict
from pathlib import Path

import numpy as np

from .generate import played_attempts

TEMPLATES = Path(__file__).resolve().parents[1] / "dataset_cards"
DEFAULT_TEMPLATE = "ldp_nav.md"
REQUIRED_TAGS = ("LeRobot",)
REQUIRED_TASK = "robotics"


class CardError(Exception):
    pass


def _size_category(n: int) -> str:
    for limit, name in ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K"),
                        (1_000_000, "100K<n<1M"), (10_000_000, "1M<n<10M")):
        if n < limit:
            return name
    return "10M<n<100M"


def measure(root: str | Path) -> dict:
    """Per (scenario, preference) statistics measured from the parquet frames and the sidecar."""
    import pyarrow.parquet as pq

    root = Path(root)
    info = json.loads((root / "meta" / "info.json").read_text())
    sidecar_path = root / "meta" / "ldp_generation.json"
    sidecar = json.loads(sidecar_path.read_text()) if sidecar_path.exists() else {"episodes": []}
    files = sorted((root / "data").glob("*/*.parquet"))
    if not files:
        raise CardError(f"{root}/data holds no parquet files")
    cols = ["episode_index", "scenario", "preference", "next.success"]
    table = pq.read_table(files[0], columns=cols) if len(files) == 1 else None
    parts = [pq.read_table(f, columns=cols) for f in files] if table is None else [table]
    ep = np.concatenate([p["episode_index"].to_numpy() for p in parts])
    sc = np.concatenate([np.asarray(p["scenario"].to_pylist(), dtype=object) for p in parts])
    pr = np.concatenate([np.asarray(p["preference"].to_pylist(), dtype=object) for p in parts])
    ok = np.concatenate([p["next.success"].to_numpy(zero_copy_only=False) for p in parts])
    lengths: dict[int, int] = defaultdict(int)
    group_of: dict[int, tuple] = {}
    success_of: dict[int, bool] = defaultdict(bool)
    for e, s, p, o in zip(ep.tolist(), sc.tolist(), pr.tolist(), ok.tolist()):
        lengths[e] += 1
        group_of[e] = (s, p)
        success_of[e] |= bool(o)
    groups: dict[tuple, dict] = {}
    for e, g in group_of.items():
        d = groups.setdefault(g, {"episodes": 0, "frames": 0, "lengths": [], "success_lengths": [], "successful": 0})
        d["episodes"] += 1
        d["frames"] += lengths[e]
        d["lengths"].append(lengths[e])
        d["successful"] += success_of[e]
        if success_of[e]:
            d["success_lengths"].append(lengths[e])
    attempts = defaultdict(lambda: [0, 0])
    for rec in sidecar.get("episodes", []):
        a = attempts[(rec["scenario"], rec["preference"])]
        played = played_attempts(rec["attempts"])
        a[0] += len(played)
        a[1] += sum(x["outcome"] == "success" for x in played)
    for g, d in groups.items():
        n_att, n_ok = attempts.get(g, (0, 0))
        d["attempts"] = n_att
        d["success_rate"] = n_ok / n_att if n_att else float("nan")
        # over successful episodes only (with --keep=all or a driver some episodes fail)
        d["mean_time_s"] = float(np.mean(d["success_lengths"])) * 0.4 if d["success_lengths"] else float("nan")
    return {"info": info, "sidecar": sidecar, "groups": groups,
            "episodes": len(group_of), "frames": int(sum(lengths.values()))}


def render_card(root: str | Path, template: str = DEFAULT_TEMPLATE, repo_id: str | None = None) -> str:
    m = measure(root)
    info, sidecar = m["info"], m["sidecar"]
    opts = sidecar.get("options", {})
    repo_id = repo_id or opts.get("repo_id", "ldp-hub/ldp_nav")
    rows = []
    order = {"static": 0, "dynamic": 1, "maze": 2, "zigzag": 3}
    for (s, p), d in sorted(m["groups"].items(), key=lambda kv: (order.get(kv[0][0], 9), kv[0][1])):
        ls = d["lengths"]
        rate = "n/a" if d["attempts"] == 0 else f"{d['success_rate']:.1%} ({d['attempts']})"
        rows.append(f"| {s} | {p} | {d['episodes']} | {d['frames']} | {rate} | "
                    f"{np.mean(ls):.1f} / {min(ls)} / {max(ls)} | {d['mean_time_s']:.1f} |")
    feats = info["features"]
    parts = opts.get("parts", [opts])  # a --merge_mixed dataset lists the options of each part
    commands = [_command(part) for part in parts]
    if len(parts) > 1:
        commands.append(f"ldp-hub generate --merge=[...] --merge_mixed=true --repo_id={repo_id}")
    drivers = [part["driver"] for part in parts if part.get("driver")]
    driver_text = ""
    if drivers:
        driver_text = (f"\nIn the episodes generated with `--driver` ({', '.join(f'`{d}`' for d in drivers)}) that policy "
                       "drove and the expert's action in each state it reached was recorded (the relabelling of "
                       "DAgger); their success rate is the driver's, and the executed action is the last action "
                       "of the next frame's `observation.state`.\n")
    first = next(iter(m["groups"]), ("static", "global"))
    values = {
        "repo_id": repo_id,
        "codebase_version": info.get("codebase_version", "v3.0").lstrip("v"),
        "expert": parts[0].get("expert", "mppi"),
        "generator_version": sidecar.get("generator_version", "unknown"),
        "command": "`, then `".join(commands),
        "driver_text": driver_text,
        "episode_count": m["episodes"],
        "frame_count": m["frames"],
        "fps": info["fps"],
        "episode_table": "\n".join(rows),
        "state_names": ", ".join(feats["observation.state"]["names"]),
        "path_names": ", ".join(feats["observation.environment_state"]["names"]),
        "task_example": f"navigate to the goal in the {first[0]} scenario with the {first[1]} preference",
        "size_category": _size_category(m["frames"]),
    }
    path = TEMPLATES / template
    if not path.exists():
        raise CardError(f"card template {path} not found (templates live in {TEMPLATES})")
    return string.Template(path.read_text()).substitute(values)


def _command(opts: dict) -> str:
    """The generate command of a sidecar's options (quoted where a shell would split it)."""
    import shlex

    def text(v) -> str:
        if isinstance(v, list):
            return f"[{','.join(map(str, v))}]"
        if isinstance(v, dict):  # as draccus reads it: {arrival_radius: 0.3}
            return "{" + ", ".join(f"{k}: {x}" for k, x in v.items()) + "}"
        return str(v)

    flags = [f"--{k}={text(v)}" for k, v in opts.items() if k not in ("num_shards", "shard_index")]
    return " ".join(["ldp-hub generate", *(shlex.quote(f) if any(c in f for c in "; {}'") else f for f in flags)])


def write_card(root: str | Path, **kwargs) -> Path:
    text = render_card(root, **kwargs)
    validate_card(text)
    out = Path(root) / "README.md"
    out.write_text(text)
    return out


def validate_card(text: str) -> dict:
    """Offline validation: huggingface_hub parses the card and its metadata; the fields the
    Hub needs for LeRobot datasets and the parquet configs are present. Returns the metadata."""
    from huggingface_hub import DatasetCard, DatasetCardData

    if not text.startswith("---\n"):
        raise CardError("the card must start with YAML front matter ('---')")
    card = DatasetCard(text)  # raises on malformed YAML
    data = card.data
    if not isinstance(data, DatasetCardData):
        raise CardError(f"card metadata parsed as {type(data).__name__}, expected DatasetCardData")
    meta = data.to_dict()
    for tag in REQUIRED_TAGS:
        if tag not in (meta.get("tags") or []):
            raise CardError(f"card tags {meta.get('tags')} lack {tag!r}")
    if REQUIRED_TASK not in (meta.get("task_categories") or []):
        raise CardError(f"card task_categories {meta.get('task_categories')} lack {REQUIRED_TASK!r}")
    if not meta.get("license"):
        raise CardError("card has no license")
    configs = meta.get("configs") or []
    if not configs or not all("data_files" in c and "config_name" in c for c in configs):
        raise CardError(f"card configs {configs} must name config_name and data_files")
    # Round trip: what huggingface_hub would write back is the same metadata.
    again = DatasetCard(card.content).data.to_dict()
    if again != meta:
        raise CardError("card metadata does not survive a huggingface_hub round trip")
    return meta
