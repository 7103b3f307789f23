"""The benchmark's gap table: bins, counts on hand-made scans, and a small run of both runners."""

from __future__ import annotations

import csv
import json
from types import SimpleNamespace

import numpy as np
import pytest
from lerobot_env_ldp.sim.sensors import bumper_gaps

from ldp_hub import benchmark
from ldp_hub.benchmark import BenchmarkConfig
from ldp_hub.gap_behaviour import GAP_EDGES, STEP_EDGES, GapCounts, gap_bin, markdown, step_bin


def fake_env(behind: float | None = None, ahead: float | None = None, steps: int = 0):
    """A 360-beam scan with a hit `behind` m from the rear bumper and `ahead` m from the front
    one (of a 1.0 x 0.7 m robot); None: nothing within range. `steps` taken so far."""
    ranges = np.full(360, 10.0)
    if behind is not None:
        ranges[180] = 0.5 + behind
    if ahead is not None:
        ranges[0] = 0.5 + ahead
    return SimpleNamespace(bumper_gaps=lambda: bumper_gaps(ranges, length=1.0, width=0.7), steps=steps)


def test_gap_bins_close_on_the_left_and_hold_the_capped_gaps_last():
    assert gap_bin(0.0) == 0 and gap_bin(0.099) == 0 and gap_bin(0.1) == 1
    assert gap_bin(0.69) == 5 and gap_bin(0.7) == 6 and gap_bin(GAP_EDGES[-1]) == 6
    assert len(GAP_EDGES) - 2 == 6


def test_counts_reversing_behind_and_driving_forward_ahead():
    c = GapCounts()
    c.add(fake_env(behind=0.15), np.array([-0.4, 0.0]))  # reversing with 0.15 m behind
    c.add(fake_env(behind=0.15, steps=1), np.array([0.02, 0.5]))  # standing: counted, not as moving
    c.add(fake_env(ahead=0.35, steps=40), np.array([0.6, 0.0]))  # forward with 0.35 m ahead
    d = c.as_dict()
    assert d["behind"][1] == {"steps": 2, "reversing": 1, "share": 0.5}
    assert d["behind"][6]["steps"] == 1 and d["behind"][6]["reversing"] == 0  # the open rear of step 3
    assert d["ahead"][3] == {"steps": 1, "forward": 1, "share": 1.0}
    assert d["ahead"][6] == {"steps": 2, "forward": 0, "share": 0.0}  # steps 1-2: open ahead, reversing or standing
    both = c.merged(c)
    assert both.as_dict()["behind"][1] == {"steps": 4, "reversing": 2, "share": 0.5}
    assert c.as_dict()["behind"][1]["steps"] == 2  # merged() leaves its inputs alone
    # by step: the first action reversing, step 1 standing (bin 1-2), step 40 forward (bin 30+)
    assert [(b["steps"], b["reversing"]) for b in d["by_step"]] == [(1, 1), (1, 0), (0, 0), (0, 0), (1, 0)]
    assert d["step_edges"] == list(STEP_EDGES) and step_bin(0) == 0 and step_bin(2) == 1 and step_bin(3) == 2
    assert [b["steps"] for b in both.as_dict()["by_step"]] == [2, 2, 0, 0, 2]
    assert GapCounts.from_dict(d).as_dict() == d
    table = markdown({"p / static": c})
    assert "| p / static | - (0) | 0.50 (2) |" in table and "driving forward" in table
    assert "| policy / scenario | 0 | 1-2 | 3-9 | 10-29 | 30+ |" in table
    assert "| p / static | 1.00 (1) | 0.00 (1) | - (0) | - (0) | 0.00 (1) |" in table


@pytest.mark.slow
@pytest.mark.parametrize("policies", [["expert:global"], ["ldp_hub/pretrained/ldp@sampler=DDIM;num_inference_steps=2"]])
def test_a_benchmark_run_counts_every_step_once(tmp_path, policies):
    """Waves (the expert) and streamed slots (LDP) count each step of each episode once, and
    the table and the JSON agree."""
    cfg = BenchmarkConfig(policies=policies, scenarios=["static"], episodes=3, batch_size=2, chunks=2, gif_seeds=[],
                          split="train", first_seed=100000, gap_table=True, output_dir=tmp_path,
                          sim_options={"max_steps": 12})
    summary = benchmark.run(cfg)
    m = summary[policies[0]]["static"]
    episodes = [line.split(",") for line in (tmp_path / "episodes.csv").read_text().splitlines()[1:]]
    steps = round(sum(float(r[4]) for r in episodes) / 0.4)
    g = m["gap_behaviour"]
    for side in ("behind", "ahead", "by_step"):
        assert sum(b["steps"] for b in g[side]) == steps
    assert g["by_step"][0]["steps"] == len(episodes)  # one first action per episode
    with open(tmp_path / "episodes.csv", newline="") as f:
        moves = [row["first_move"] for row in csv.DictReader(f)]
    assert set(moves) <= {"forward", "reverse", "standing"}
    assert moves.count("reverse") == g["by_step"][0]["reversing"]  # the motion agrees with the first action
    assert json.loads((tmp_path / "results.json").read_text())["results"][policies[0]]["static"]["gap_behaviour"] == g
    assert f"| {policies[0]} / static |" in (tmp_path / "gaps.md").read_text()
    assert GapCounts.from_dict(g).as_dict() == g


@pytest.mark.slow
def test_combine_sums_the_gap_counts_of_a_row(tmp_path):
    from ldp_hub import combine

    def run(name: str, first_seed: int, gap_table: bool = True) -> dict:
        cfg = BenchmarkConfig(policies=["expert:global"], scenarios=["static"], episodes=2, batch_size=2, gif_seeds=[],
                              split="train", first_seed=first_seed, gap_table=gap_table, output_dir=tmp_path / name,
                              sim_options={"max_steps": 8})
        return benchmark.run(cfg)["expert:global"]["static"]

    a, b = run("a", 100000), run("b", 100002)
    run("c", 100004, gap_table=False)
    both = combine.combine(combine.CombineConfig(runs=[str(tmp_path / "a"), str(tmp_path / "b")], output_dir=tmp_path / "ab"))
    want = GapCounts.from_dict(a["gap_behaviour"]).merged(GapCounts.from_dict(b["gap_behaviour"])).as_dict()
    assert both["expert:global"]["static"]["gap_behaviour"] == want
    assert "| expert:global / static |" in (tmp_path / "ab" / "gaps.md").read_text()
    # a run without counts leaves the row without them rather than a part passed off as the whole
    part = combine.combine(combine.CombineConfig(runs=[str(tmp_path / "a"), str(tmp_path / "c")], output_dir=tmp_path / "ac"))
    assert "gap_behaviour" not in part["expert:global"]["static"] and not (tmp_path / "ac" / "gaps.md").exists()
    with pytest.raises(ValueError, match="bin edges"):
        GapCounts.from_dict({**a["gap_behaviour"], "gap_edges_m": [0.0, 1.0]})
    older = {k: v for k, v in a["gap_behaviour"].items() if k not in ("step_edges", "by_step")}
    with pytest.raises(ValueError, match="an older ldp-hub without the counts by step"):
        GapCounts.from_dict(older)
