"""Dataset cards: rendered from measured data, valid YAML front matter, configs that resolve."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from data_fixtures import make_dataset, read_tables, sidecar

from ldp_hub.cards import CardError, measure, render_card, validate_card


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("card") / "ds", scenarios=["dynamic"], episodes=2)


def test_card_written_and_valid(dataset):
    text = (dataset / "README.md").read_text()
    meta = validate_card(text)
    assert "LeRobot" in meta["tags"] and meta["task_categories"] == ["robotics"]
    assert meta["license"] == "apache-2.0"
    assert meta["configs"] == [{"config_name": "default", "data_files": "data/*/*.parquet"}]
    assert list(dataset.glob(meta["configs"][0]["data_files"])), "configs must point at the parquet files"
    for needle in ("lerobot-train", "LeRobotDataset(", "@misc{yu2024ldp", "0 obstacle", "heading"):
        assert needle in text, needle


def test_card_statistics_are_measured(dataset):
    text = render_card(dataset)
    t = read_tables(dataset, "data")
    m = measure(dataset)
    assert m["frames"] == t.num_rows and m["episodes"] == 4
    for pref in ("local", "global"):
        frames = sum(e["length"] for e in sidecar(dataset)["episodes"] if e["preference"] == pref)
        row = re.search(rf"\| dynamic \| {pref} \| (\d+) \| (\d+) \|", text)
        assert row and row.group(1) == "2" and int(row.group(2)) == frames
    assert f"{t.num_rows} frames at 2.5 frames per second" in text


@pytest.mark.parametrize("mutate, needle", [
    (lambda t: t.replace("- LeRobot\n", ""), "lack 'LeRobot'"),
    (lambda t: t.replace("- robotics\n", "- text-generation\n"), "lack 'robotics'"),
    (lambda t: t.replace("configs:\n- config_name: default\n  data_files: data/*/*.parquet\n", ""), "configs"),
    (lambda t: t.replace("license: apache-2.0\n", ""), "license"),
    (lambda t: t[4:], "front matter"),
])
def test_invalid_cards_are_rejected(dataset, mutate, needle):
    with pytest.raises(CardError, match=re.escape(needle)):
        validate_card(mutate((dataset / "README.md").read_text()))


def test_third_party_reader_with_card_configs(dataset):
    import datasets

    meta = validate_card((dataset / "README.md").read_text())
    files = sorted(str(p) for p in dataset.glob(meta["configs"][0]["data_files"]))
    ds = datasets.load_dataset("parquet", data_files=files, split="train")
    assert ds.num_rows == measure(dataset)["frames"]
    row = ds[0]
    assert row["scenario"] == "dynamic" and len(row["observation.state"]) == 5
    assert row["observation.images.costmap"].size == (84, 84)
