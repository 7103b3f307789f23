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
# It lives in the policy plugin, which installs it when an LdpPolicy is built (so plain
# `lerobot-train --policy.type=ldp` uses it); re-exported here for other policies' scripts.
from lerobot_policy_ldp.fast_loader import install_fast_loader, uninstall_fast_loader  # noqa: E402,F401
