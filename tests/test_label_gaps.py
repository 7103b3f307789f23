"""`ldp-hub label-gaps`: a mixed merge's expert part is replayed and counted, its driven part
skipped; bad roots and flags are refused."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from data_fixtures import make_dataset, read_tables, sidecar

from ldp_hub import cli
from ldp_hub import generate as gen
from ldp_hub.gap_behaviour import MOVING
from ldp_hub.label_gaps import LabelGapsConfig, LabelGapsError, run

SMALL = {"scenarios": ["static"], "preferences": ["local", "global"], "keep": "all", "sim_options": "{max_steps: 12}"}
DRIVER = "ldp_hub/pretrained/ldp@sampler=DDIM;num_inference_steps=2;n_action_steps=1"


@pytest.fixture(scope="module")
def mixed(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("label_gaps")
    expert = make_dataset(base / "expert", episodes=2, **SMALL)
    driven = make_dataset(base / "driven", episodes=1, driver=DRIVER, **SMALL)
    merged = base / "mixed"
    assert gen.main([f"--merge=[{expert},{driven}]", "--merge_mixed=true", f"--root={merged}",
                     "--repo_id=test/mixed"]) == 0
    return merged


def test_the_expert_part_is_replayed_and_counted_the_driven_part_skipped(mixed, tmp_path, capsys):
    result = run(LabelGapsConfig(root=mixed, output_dir=tmp_path / "out"))
    episodes = sidecar(mixed)["episodes"]
    expert_part = [e["dataset_episode_index"] for e in episodes if e["part"] == 0]
    assert result["replayed"] == len(expert_part) == 4 and result["skipped_driver"] == 2
    t = read_tables(mixed, "data")
    rows = np.isin(t["episode_index"].to_numpy(), expert_part)
    v = np.stack(t["action"].to_numpy(zero_copy_only=False))[rows, 0]
    behind, ahead = (result["gap_behaviour"]["static"][side] for side in ("behind", "ahead"))
    # every recorded label of the expert part is one counted step, on each side
    assert sum(b["steps"] for b in behind) == sum(b["steps"] for b in ahead) == rows.sum()
    assert sum(b["reversing"] for b in behind) == int((v < -MOVING).sum())
    assert sum(b["forward"] for b in ahead) == int((v > MOVING).sum())
    by_step = result["gap_behaviour"]["static"]["by_step"]
    first = t["frame_index"].to_numpy()[rows] == 0
    assert by_step[0] == {"steps": 4, "reversing": int((v[first] < -MOVING).sum()), "share": (v[first] < -MOVING).mean()}
    assert sum(b["steps"] for b in by_step) == rows.sum()
    assert json.loads((tmp_path / "out" / "label_gaps.json").read_text()) == result
    assert "| labels / static |" in (tmp_path / "out" / "gaps.md").read_text()
    assert "2 driven by a --driver skipped" in capsys.readouterr().out


def test_parallel_workers_count_the_same(mixed, tmp_path):
    one = run(LabelGapsConfig(root=mixed, output_dir=tmp_path / "one"))
    two = run(LabelGapsConfig(root=mixed, workers=2, output_dir=tmp_path / "two"))
    assert two == one
    assert (tmp_path / "two" / "gaps.md").read_text() == (tmp_path / "one" / "gaps.md").read_text()


def test_an_episode_that_does_not_replay_is_refused(mixed, tmp_path):
    broken = tmp_path / "broken"
    shutil.copytree(mixed, broken)
    sc = sidecar(broken)
    sc["episodes"][0]["env_episode_index"] += 2  # another start than the recorded frames'
    (broken / gen.SIDECAR).write_text(json.dumps(sc))
    for workers in (1, 2):  # a worker's error reaches the caller as it is
        with pytest.raises(LabelGapsError, match=r"episode 0 \(static, seed \d+\) does not replay: its state at step 0"):
            run(LabelGapsConfig(root=broken, workers=workers, output_dir=tmp_path / "out"))
    sc = sidecar(mixed)
    sc["episodes"][0]["dataset_episode_index"] = 99  # a sidecar episode with no frames
    (broken / gen.SIDECAR).write_text(json.dumps(sc))
    with pytest.raises(LabelGapsError, match=r"episode 99 \(static, seed \d+\) is in the sidecar but has no frames"):
        run(LabelGapsConfig(root=broken, output_dir=tmp_path / "out"))
    sc = sidecar(mixed)
    assert sc["episodes"][0]["length"] > 3
    sc["options"]["parts"][0]["sim_options"] = {"max_steps": 3}  # the replay would stop before the recording
    (broken / gen.SIDECAR).write_text(json.dumps(sc))
    with pytest.raises(LabelGapsError, match=r"episode 0 .* the replay ends after 3 steps, the recorded episode after \d+"):
        run(LabelGapsConfig(root=broken, output_dir=tmp_path / "out"))


def test_bad_flags_and_roots_are_refused(mixed, tmp_path, capsys):
    assert cli.main(["label-gaps"]) == 2
    assert "--root is required" in capsys.readouterr().err
    assert cli.main(["label-gaps", f"--root={tmp_path}"]) == 2
    assert f"{tmp_path} is not a LeRobot dataset" in capsys.readouterr().err
    assert cli.main(["label-gaps", f"--root={mixed}", "--scenarios=[maze]", f"--output_dir={tmp_path / 'o'}"]) == 2
    assert "--scenarios: ['maze'] not in the dataset, which holds ['static']" in capsys.readouterr().err
    assert cli.main(["label-gaps", f"--root={mixed}", "--every=0"]) == 2
    assert "--every must be at least 1, got 0" in capsys.readouterr().err
    assert cli.main(["label-gaps", f"--root={mixed}", "--workers=0"]) == 2
    assert "--workers must be at least 1, got 0" in capsys.readouterr().err
    corrupt = tmp_path / "corrupt"
    shutil.copytree(mixed, corrupt)
    (corrupt / gen.SIDECAR).write_text("{not json")
    assert cli.main(["label-gaps", f"--root={corrupt}"]) == 2
    assert "is corrupt" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def policy_counts_by_hand(root: Path, spec: str) -> dict:
    """The gap counts of `spec`'s action at each replayed state of the expert part, one episode
    at a time through the benchmark's controller."""
    import torch

    from ldp_hub.benchmark import stack_observations
    from ldp_hub.controllers import make_controller
    from ldp_hub.gap_behaviour import GapCounts
    from ldp_hub.recorder import make_env

    torch.set_num_threads(1)
    controller, counts = make_controller(spec), GapCounts()
    t = read_tables(root, "data")
    sc = sidecar(root)
    for episode in (e for e in sc["episodes"] if e["part"] == 0):
        env = make_env("static", "train", **sc["options"]["parts"][0]["sim_options"])
        obs, _ = env.reset(seed=episode["env_episode_index"])
        controller.start_episode(0, episode["env_episode_index"])
        rows = t["episode_index"].to_numpy() == episode["dataset_episode_index"]
        for label in np.stack(t["action"].to_numpy(zero_copy_only=False))[rows]:
            planned = controller.act_slots([0], stack_observations([obs]), [env.unwrapped.task_description])[0]
            counts.add(env.unwrapped, planned)
            obs, *_ = env.step(label)
        env.close()
    return counts.as_dict()


def test_the_policy_is_counted_at_the_labels_states(mixed, tmp_path):
    labels_only = run(LabelGapsConfig(root=mixed, output_dir=tmp_path / "labels"))
    one = run(LabelGapsConfig(root=mixed, policy=DRIVER, batch_size=1, output_dir=tmp_path / "one"))
    assert one["gap_behaviour"] == labels_only["gap_behaviour"] and one["policy"] == DRIVER
    planned = one["policy_gap_behaviour"]["static"]
    assert planned == policy_counts_by_hand(mixed, DRIVER)
    for side in ("behind", "ahead"):  # the same states, binned alike: only what moves towards the gap differs
        assert [b["steps"] for b in planned[side]] == [b["steps"] for b in one["gap_behaviour"]["static"][side]]
    # Planned in lockstep batches and in two processes: each episode's noise is its own.
    batched = run(LabelGapsConfig(root=mixed, policy=DRIVER, batch_size=3, workers=2, output_dir=tmp_path / "batched"))
    assert batched == one
    gaps = (tmp_path / "batched" / "gaps.md").read_text()
    assert "| labels / static |" in gaps and "| policy on the labels' states / static |" in gaps


def test_a_policy_that_cannot_plan_in_batches_is_refused(mixed, tmp_path, capsys):
    assert cli.main(["label-gaps", f"--root={mixed}", "--policy=expert:global", f"--output_dir={tmp_path / 'o'}"]) == 2
    assert "--policy must be an LDP checkpoint (folder or Hub id), got 'expert:global'" in capsys.readouterr().err
    assert cli.main(["label-gaps", f"--root={mixed}", f"--policy={tmp_path / 'nothing'}"]) == 2
    assert "--policy: unknown policy" in capsys.readouterr().err
    assert cli.main(["label-gaps", f"--root={mixed}", "--batch_size=0"]) == 2
    assert "--batch_size must be at least 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
