"""`ldp-hub push`: publish a generated dataset with LeRobot's push_to_hub and our card.

LeRobot's push_to_hub uploads the root, then writes a card of its own (from
lerobot/datasets/card_template.md) over README.md. Here the card factory it calls is
swapped, for the duration of the push, for one that returns the card rendered from our
template (ldp_hub.cards), so the README that lands on the Hub is ours; everything else
(repo creation, upload_folder, the v3.0 tag) is LeRobot's own code.

Loading, as a user would:
    LeRobotDataset(repo_id)                  online: downloads into $HF_LEROBOT_HOME/hub
    LeRobotDataset(repo_id, root=DIR)        a local copy, no network call
    LeRobotDataset(repo_id, revision="main") offline (HF_HUB_OFFLINE=1) from the Hub cache:
        LeRobot 0.6.1 resolves the default revision ("v3.0") by listing the repo's refs on
        the Hub even when the files are cached, which fails offline; a branch name or a
        cached branch name skips that lookup. `load_dataset(repo_id)` below finds the cached
        snapshot itself (any ref), so the same call works online and offline.

Exit codes: 0 pushed; 2 bad input (missing, partial or corrupt dataset root); 3 no token.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import draccus

log = logging.getLogger(__name__)

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_NO_TOKEN = 0, 1, 2, 3


class HubError(Exception):
    def __init__(self, message: str, code: int = EXIT_USAGE):
        super().__init__(message)
        self.code = code


@dataclass
class PushConfig:
    root: str = "outputs/datasets/ldp_nav"
    repo_id: str | None = None  # default: the repo id the dataset was generated with
    token: str | None = None  # default: $HF_TOKEN or the token stored by `hf auth login`
    private: bool = False
    branch: str | None = None
    license: str = "apache-2.0"


def _read_json(path: Path, missing: str) -> dict:
    """JSON of path; HubError(missing) if absent, HubError naming the file if corrupt."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise HubError(missing) from None
    except json.JSONDecodeError as err:
        raise HubError(f"{path} is corrupt: {err}") from None


def check_dataset_root(root: str | Path) -> dict:
    """A complete LeRobot v3 dataset written by ldp-hub: info.json, every data and episode
    file it lists, a complete sidecar. Returns info.json. Raises HubError otherwise."""
    root = Path(root)
    if not root.is_dir():
        raise HubError(f"dataset root {root} does not exist or is not a directory")
    info_path = root / "meta" / "info.json"
    info = _read_json(info_path, f"{root} is not a LeRobot dataset: {info_path} is missing (partial root?)")
    if info.get("codebase_version") != "v3.0":
        raise HubError(f"{root}: codebase_version {info.get('codebase_version')!r}, expected 'v3.0'")
    sidecar_path = root / "meta" / "ldp_generation.json"
    sidecar = _read_json(sidecar_path, f"{root}: {sidecar_path.name} is missing; finish the generation with `ldp-hub generate --resume=true`")
    if sidecar.get("status") != "complete" or (root / ".staging").exists() or (root / ".build").exists():
        raise HubError(f"{root} holds an unfinished generation; run `ldp-hub generate --resume=true` first")
    import pyarrow.parquet as pq

    episodes_files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not episodes_files:
        raise HubError(f"{root}: no episode metadata under meta/episodes (partial root)")
    needed: set[str] = set()
    n_episodes = 0
    for f in episodes_files:
        try:
            t = pq.read_table(f, columns=["data/chunk_index", "data/file_index"])
        except Exception as err:  # noqa: BLE001 - any unreadable parquet is corrupt
            raise HubError(f"{f} is corrupt: {err}") from None
        n_episodes += t.num_rows
        for c, i in zip(t["data/chunk_index"].to_pylist(), t["data/file_index"].to_pylist()):
            needed.add(info["data_path"].format(chunk_index=c, file_index=i))
    if n_episodes != info.get("total_episodes"):
        raise HubError(f"{root}: info.json lists {info.get('total_episodes')} episodes, meta/episodes holds {n_episodes}")
    for rel in sorted(needed):
        path = root / rel
        if not path.exists():
            raise HubError(f"{root}: data file {rel} is missing (partial root)")
        try:
            pq.read_metadata(path)
        except Exception as err:  # noqa: BLE001
            raise HubError(f"{path} is corrupt: {err}") from None
    if not (root / "README.md").exists():
        raise HubError(f"{root}/README.md (the dataset card) is missing; render it with ldp_hub.cards.write_card")
    return info


def resolve_token(token: str | None) -> str:
    if token:
        return token
    from huggingface_hub import get_token

    found = os.environ.get("HF_TOKEN") or get_token()
    if not found:
        raise HubError("no Hugging Face token: pass --token=..., set HF_TOKEN, or run `hf auth login`", EXIT_NO_TOKEN)
    return found


@contextlib.contextmanager
def our_card(text: str):
    """Make LeRobot's push_to_hub publish `text` as the card instead of its default one."""
    from huggingface_hub import DatasetCard
    from lerobot.datasets import lerobot_dataset

    original = lerobot_dataset.create_lerobot_dataset_card
    lerobot_dataset.create_lerobot_dataset_card = lambda **_: DatasetCard(text)
    try:
        yield
    finally:
        lerobot_dataset.create_lerobot_dataset_card = original


@contextlib.contextmanager
def _env(name: str, value: str):
    old = os.environ.get(name)
    os.environ[name] = value
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = old


def push(cfg: PushConfig) -> str:
    root = Path(cfg.root)
    check_dataset_root(root)
    sidecar = json.loads((root / "meta" / "ldp_generation.json").read_text())
    repo_id = cfg.repo_id or sidecar["options"]["repo_id"]
    if repo_id.count("/") != 1:
        raise HubError(f"--repo_id must look like 'owner/name', got {repo_id!r}")
    token = resolve_token(cfg.token)
    from .cards import validate_card

    card_text = (root / "README.md").read_text()
    validate_card(card_text)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(repo_id, root=root)
    with _env("HF_TOKEN", token), our_card(card_text):
        ds.push_to_hub(branch=cfg.branch, license=cfg.license, private=cfg.private)
    return repo_id


def cached_snapshot(repo_id: str) -> Path | None:
    """The snapshot folder of the newest cached v3.x ref (or main) of `repo_id` in LeRobot's
    Hub cache ($HF_LEROBOT_HOME/hub), or None."""
    from lerobot.utils.constants import HF_LEROBOT_HUB_CACHE

    base = Path(HF_LEROBOT_HUB_CACHE) / ("datasets--" + repo_id.replace("/", "--"))
    refs = base / "refs"
    if not refs.is_dir():
        return None
    names = sorted((p.name for p in refs.iterdir() if p.name.startswith("v3.")), reverse=True) + ["main"]
    for name in names:
        if (refs / name).exists():
            snap = base / "snapshots" / (refs / name).read_text().strip()
            if (snap / "meta" / "info.json").exists():
                return snap
    return None


def load_dataset(repo_id: str, root: str | Path | None = None, **kwargs):
    """LeRobotDataset(repo_id, ...) that also works offline from the Hub cache.

    Offline, LeRobot 0.6.1 resolves its default revision ("v3.0") through the Hub API, and
    huggingface_hub lists the repo tree for an explicit commit: both fail. A cached snapshot
    folder handed over as `root` loads with no network call, whichever ref it came from."""
    from huggingface_hub import constants
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if root is None and "revision" not in kwargs and constants.HF_HUB_OFFLINE:
        root = cached_snapshot(repo_id)
    return LeRobotDataset(repo_id, root=root, **kwargs)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        cfg = draccus.parse(PushConfig, args=argv)
    except SystemExit as err:
        return EXIT_USAGE if err.code else EXIT_OK
    try:
        repo_id = push(cfg)
    except HubError as err:
        print(f"ldp-hub push: error: {err}", file=sys.stderr)
        return err.code
    print(f"pushed {cfg.root} to https://huggingface.co/datasets/{repo_id}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())


# --------------------------------------------------------------------------- fast loader
def install_fast_loader() -> bool:
    """Speed up LeRobot's delta_timestamps queries (To = 2, T = 8 windows); items unchanged.

    LeRobot 0.6.1 answers each windowed key with `hf_dataset[key][indices]`. Every
    `hf_dataset[key]` builds a new `datasets` Column, which deep-copies the Features of all
    columns (about 12 ms here), and the rows are then formatted through the generic
    formatter: a windowed item costs 100-200 ms, against a few ms without windows. This
    replaces DatasetReader._query_hf_dataset, for the image and float-vector keys, by direct
    Arrow access: float vectors are read once into a numpy array and indexed; images are
    taken from the Arrow column and decoded with PIL + ToTensor exactly as LeRobot does.
    Other keys, filtered (index-mapped) datasets and video keys keep LeRobot's own path.
    Idempotent; returns True when it installed the patch now.
    """
    import io

    import numpy as np
    import PIL.Image
    import torch
    from lerobot.datasets import dataset_reader
    from lerobot.datasets.io_utils import pil_to_chw_tensor

    cls = dataset_reader.DatasetReader
    if getattr(cls, "_ldp_fast_loader", False):
        return False
    original = cls._query_hf_dataset

    def _columns(self) -> dict:
        cache = self.__dict__.get("_ldp_columns")
        if cache is None or cache[0] is not self.hf_dataset:
            cache = (self.hf_dataset, {})
            self.__dict__["_ldp_columns"] = cache
        return cache[1]

    def _query_hf_dataset(self, query_indices: dict[str, list[int]]) -> dict:
        hf = self.hf_dataset
        if getattr(hf, "_indices", None) is not None:
            return original(self, query_indices)
        cols = _columns(self)
        rest, result = {}, {}
        for key, q_idx in query_indices.items():
            if key in self._meta.video_keys:
                continue
            ft = self._meta.features.get(key, {})
            shape = tuple(ft.get("shape", ()))
            rel = q_idx if self._absolute_to_relative_idx is None else [self._absolute_to_relative_idx[i] for i in q_idx]
            if ft.get("dtype") == "image" and key not in self._meta.depth_keys:
                col = cols.get(key)
                if col is None:
                    col = cols[key] = hf.data.column(key)
                # Windows are short and contiguous (padding repeats the edge row): a
                # zero-copy slice is much cheaper than `take` on a many-chunk column.
                lo, hi = min(rel), max(rel)
                cells = col.slice(lo, hi - lo + 1).to_pylist()
                decoded = {i: pil_to_chw_tensor(_open_image(cells[i - lo], PIL.Image, io)) for i in set(rel)}
                result[key] = torch.stack([decoded[i] for i in rel])
            elif ft.get("dtype") in ("float32", "float64") and len(shape) == 1 and shape[0] > 1:
                arr = cols.get(key)
                if arr is None:
                    flat = hf.data.column(key).combine_chunks().flatten().to_numpy(zero_copy_only=False)
                    arr = cols[key] = np.ascontiguousarray(flat.reshape(len(hf), shape[0]))
                result[key] = torch.from_numpy(arr[rel].copy())
            else:
                rest[key] = q_idx
        if rest:
            result.update(original(self, rest))
        return result

    cls._query_hf_dataset = _query_hf_dataset
    cls._ldp_fast_loader = True
    cls._ldp_original_query = original
    return True


def _open_image(cell: dict, pil_image, io):
    img = pil_image.open(io.BytesIO(cell["bytes"]))
    img.load()
    return img


def uninstall_fast_loader() -> None:
    from lerobot.datasets import dataset_reader

    cls = dataset_reader.DatasetReader
    if getattr(cls, "_ldp_fast_loader", False):
        cls._query_hf_dataset = cls._ldp_original_query
        cls._ldp_fast_loader = False
