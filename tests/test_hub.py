"""`ldp-hub push` up to the requests that would leave the machine, and loading as a user."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from unittest import mock

import pytest
from data_fixtures import make_dataset, read_tables

from ldp_hub import hub


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("hub") / "ds", scenarios=["dynamic"], preferences=["global"], episodes=2)


class _Recorder:
    """Stands in for the network: HfApi, the card's YAML validation POST and upload_file."""

    def __init__(self):
        self.api = mock.MagicMock(name="HfApi()")
        self.validated: list[dict] = []
        self.uploaded_cards: list[dict] = []

    def post(self, url, json=None, headers=None):
        self.validated.append({"url": url, "json": json})
        response = mock.MagicMock(status_code=200)
        response.json.return_value = {"errors": [], "warnings": []}
        return response

    def upload_file(self, path_or_fileobj, path_in_repo, repo_id, **kw):
        self.uploaded_cards.append({"text": Path(path_or_fileobj).read_text(), "path_in_repo": path_in_repo,
                                    "repo_id": repo_id, **kw})
        return f"https://huggingface.co/datasets/{repo_id}/blob/main/{path_in_repo}"

    def patches(self):
        session = mock.MagicMock()
        session.post.side_effect = self.post
        return [
            mock.patch("lerobot.datasets.lerobot_dataset.HfApi", return_value=self.api),
            mock.patch("huggingface_hub.repocard.get_session", return_value=session),
            mock.patch("huggingface_hub.repocard.hf_raise_for_status", lambda r: None),
            mock.patch("huggingface_hub.repocard.upload_file", side_effect=self.upload_file),
        ]


def _run(rec: _Recorder, argv: list[str]) -> int:
    ps = rec.patches()
    for p in ps:
        p.start()
    try:
        return hub.main(argv)
    finally:
        for p in reversed(ps):
            p.stop()


def test_push_sends_our_card_and_the_folder(dataset):
    rec = _Recorder()
    code = _run(rec, [f"--root={dataset}", "--repo_id=someone/ldp_nav", "--token=hf_test_token"])
    assert code == 0
    rec.api.create_repo.assert_called_once_with(repo_id="someone/ldp_nav", private=False, repo_type="dataset", exist_ok=True)
    (call,) = rec.api.upload_folder.call_args_list
    assert call.kwargs["folder_path"] == dataset and call.kwargs["repo_type"] == "dataset"
    assert call.kwargs["repo_id"] == "someone/ldp_nav"
    ours = (dataset / "README.md").read_text()
    assert [c["text"] for c in rec.uploaded_cards] == [ours]  # LeRobot's default card never sent
    assert rec.uploaded_cards[0]["path_in_repo"] == "README.md"
    assert "lerobot-train" in ours and "This dataset was created using [LeRobot]" not in ours
    assert rec.validated and rec.validated[0]["json"]["content"] == ours
    rec.api.create_tag.assert_called_once()
    assert rec.api.create_tag.call_args.kwargs["tag"] == "v3.0"


def test_push_without_token_fails_cleanly(dataset, monkeypatch, capsys):
    monkeypatch.delenv("HF_TOKEN", raising=False)
    monkeypatch.setattr("huggingface_hub.get_token", lambda: None)
    rec = _Recorder()
    before = sorted(p.name for p in dataset.rglob("*"))
    assert _run(rec, [f"--root={dataset}"]) == hub.EXIT_NO_TOKEN
    assert "no Hugging Face token" in capsys.readouterr().err
    rec.api.create_repo.assert_not_called()
    rec.api.upload_folder.assert_not_called()
    assert sorted(p.name for p in dataset.rglob("*")) == before


@pytest.mark.parametrize("damage, needle", [
    (lambda r: (r / "meta/info.json").unlink(), "meta/info.json is missing"),
    (lambda r: (r / "meta/info.json").write_text("{oops"), "is corrupt"),
    (lambda r: [p.unlink() for p in (r / "data").glob("*/*.parquet")], "is missing (partial root)"),
    (lambda r: next((r / "data").glob("*/*.parquet")).write_bytes(b"not parquet"), "is corrupt"),
    (lambda r: (r / "meta/ldp_generation.json").unlink(), "ldp_generation.json is missing"),
    (lambda r: (r / ".staging").mkdir(), "unfinished generation"),
    (lambda r: (r / "README.md").unlink(), "README.md"),
])
def test_push_refuses_partial_or_corrupt_roots(dataset, tmp_path, capsys, damage, needle):
    root = tmp_path / "copy"
    shutil.copytree(dataset, root)
    damage(root)
    rec = _Recorder()
    assert _run(rec, [f"--root={root}", "--token=t"]) == hub.EXIT_USAGE
    assert needle in capsys.readouterr().err
    rec.api.upload_folder.assert_not_called()


def test_push_missing_root(tmp_path, capsys):
    assert hub.main([f"--root={tmp_path / 'nope'}", "--token=t"]) == hub.EXIT_USAGE
    assert "does not exist" in capsys.readouterr().err


def _fake_hub_cache(dataset: Path, repo_id: str, cache: Path) -> Path:
    """The layout snapshot_download leaves in LeRobot's Hub cache after a download."""
    commit = "0123456789abcdef0123456789abcdef01234567"
    base = cache / ("datasets--" + repo_id.replace("/", "--"))
    shutil.copytree(dataset, base / "snapshots" / commit)
    (base / "refs").mkdir(parents=True)
    for ref in ("main", "v3.0"):  # a LeRobot download leaves the v3.0 ref; the Hub's default branch is main
        (base / "refs" / ref).write_text(commit)
    return base / "snapshots" / commit


def test_load_from_hub_cache_offline_and_from_root(dataset, tmp_path, monkeypatch):
    from huggingface_hub import constants
    from lerobot.datasets import dataset_metadata, lerobot_dataset
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    cache = tmp_path / "lerobot_home" / "hub"
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)
    monkeypatch.setattr(lerobot_dataset, "HF_LEROBOT_HUB_CACHE", cache)
    monkeypatch.setattr(dataset_metadata, "HF_LEROBOT_HUB_CACHE", cache, raising=False)
    monkeypatch.setattr(dataset_metadata, "HF_LEROBOT_HOME", tmp_path / "lerobot_home", raising=False)
    monkeypatch.setattr("lerobot.utils.constants.HF_LEROBOT_HUB_CACHE", cache)
    snap = _fake_hub_cache(dataset, "someone/ldp_nav", cache)
    n = read_tables(dataset, "data").num_rows
    ds = hub.load_dataset("someone/ldp_nav")  # finds the cached snapshot itself
    assert Path(ds.root) == snap and len(ds) == n
    assert LeRobotDataset("someone/ldp_nav", revision="main").num_frames == n  # stock, offline
    local = LeRobotDataset("someone/ldp_nav", root=dataset)
    assert len(local) == n
    assert local[0]["task"] == ds[0]["task"]
    assert json.loads((snap / "meta/info.json").read_text())["fps"] == 2.5


def test_fast_loader_gives_identical_items(dataset):
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    obs = [-0.4, 0.0]
    dt = {"observation.images.costmap": obs, "observation.state": obs, "observation.environment_state": obs,
          "action": [round(0.4 * i, 1) for i in range(-1, 7)]}
    hub.uninstall_fast_loader()
    ds = LeRobotDataset("test/ldp_nav", root=dataset, delta_timestamps=dt)
    idx = list(range(0, len(ds), 7)) + [len(ds) - 1]
    stock = [ds[i] for i in idx]
    try:
        assert hub.install_fast_loader() is True
        assert hub.install_fast_loader() is False  # idempotent
        fast = [ds[i] for i in idx]
    finally:
        hub.uninstall_fast_loader()
    for a, b in zip(stock, fast):
        assert a.keys() == b.keys()
        for k in a:
            if isinstance(a[k], torch.Tensor):
                assert a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]), k
            else:
                assert a[k] == b[k], k


def _reader_in_spawned_worker(blob):
    import pickle

    from lerobot.datasets.dataset_reader import DatasetReader

    ds = pickle.loads(blob)
    return getattr(DatasetReader, "_ldp_fast_loader", False), ds[3]["action"].numpy().tolist()


def test_spawned_dataloader_workers_get_the_fast_loader(dataset):
    """lerobot-train's DataLoader workers are spawned: unpickling the dataset installs it there."""
    import multiprocessing as mp
    import pickle

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("test/ldp_nav", root=dataset, delta_timestamps={"action": [round(0.4 * i, 1) for i in range(-1, 7)]})
    hub.uninstall_fast_loader()
    stock = ds[3]["action"].numpy().tolist()
    try:
        hub.install_fast_loader()
        with mp.get_context("spawn").Pool(1) as pool:
            assert pool.apply(_reader_in_spawned_worker, (pickle.dumps(ds),)) == (True, stock)
    finally:
        hub.uninstall_fast_loader()
    with mp.get_context("spawn").Pool(1) as pool:
        assert pool.apply(_reader_in_spawned_worker, (pickle.dumps(ds),)) == (False, stock)


@pytest.mark.parametrize("flag, installed", [(None, True), ("0", False)])
def test_building_an_ldp_policy_installs_the_fast_loader(monkeypatch, flag, installed):
    """So the plain `lerobot-train --policy.type=ldp` reads batches through it."""
    from lerobot.datasets.dataset_reader import DatasetReader

    from ldp_hub.bench_planner import _make_policy

    if flag is None:
        monkeypatch.delenv("LDP_FAST_LOADER", raising=False)
    else:
        monkeypatch.setenv("LDP_FAST_LOADER", flag)
    hub.uninstall_fast_loader()
    try:
        _make_policy("small", seed=0)
        assert getattr(DatasetReader, "_ldp_fast_loader", False) is installed
    finally:
        hub.uninstall_fast_loader()
