"""The benchmark harness: outputs, reproducibility, bad input."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from ldp_hub import benchmark
from ldp_hub.benchmark import BenchmarkConfig
from ldp_hub.metrics import format_times, plan_medians, plan_time_ratio


def config(tmp_path, **kw):
    base = dict(policies=["pure_pursuit"], scenarios=["dynamic"], episodes=3, batch_size=2, gif_seeds=[1], overlay_seed=0, output_dir=tmp_path)
    base.update(kw)
    return BenchmarkConfig(**base)


def test_same_seeds_give_the_same_table(tmp_path):
    a = benchmark.run(config(tmp_path / "a"))
    b = benchmark.run(config(tmp_path / "b"))
    strip = lambda s: {k: v for k, v in s["pure_pursuit"]["dynamic"].items() if k not in ("wall_s", "chunk_wall_s", "plan_ms_median", "plan_ms_per_env_median", "plan_ms_all")}  # noqa: E731
    assert strip(a) == strip(b)
    csv_a = (tmp_path / "a" / "episodes.csv").read_text()
    assert csv_a == (tmp_path / "b" / "episodes.csv").read_text() and csv_a.count("\n") == 4


def test_the_paper_row_is_only_on_the_test_split(tmp_path):
    benchmark.run(config(tmp_path, split="train", first_seed=100000, episodes=1, gif_seeds=[]))
    assert "paper's LDP" not in (tmp_path / "table.md").read_text()


def test_seed_chunks_merge_into_the_table_of_one_job(tmp_path):
    """--chunks splits each (policy, scenario) into seed ranges (one scenario on every worker);
    merged, they give the same episodes and rates as one job over all the seeds."""
    whole = benchmark.run(config(tmp_path / "whole"))
    cfg = config(tmp_path / "chunked", chunks=2)
    assert cfg.seed_chunks() == [[0, 1], [2]]
    chunked = benchmark.run(cfg)
    csv_whole = (tmp_path / "whole" / "episodes.csv").read_text()
    assert (tmp_path / "chunked" / "episodes.csv").read_text() == csv_whole
    a, b = whole["pure_pursuit"]["dynamic"], chunked["pure_pursuit"]["dynamic"]
    for key in ("success", "success_ci", "collision", "stuck", "time", "spl", "plans"):
        assert a[key] == b[key], key
    assert len(b["chunk_wall_s"]) == 2 and b["wall_s"] >= max(b["chunk_wall_s"])
    assert (tmp_path / "chunked" / "gif_pure_pursuit_dynamic_1.gif").exists()
    assert "2 seed chunks" in (tmp_path / "chunked" / "table.md").read_text()


@pytest.mark.slow
def test_two_policy_comparison_writes_every_output(tmp_path):
    cfg = config(tmp_path, policies=["pure_pursuit", "expert:global"], scenarios=["static", "maze"], episodes=2)
    benchmark.run(cfg)
    names = {p.name for p in tmp_path.iterdir()}
    expected = {"table.md", "results.json", "episodes.csv", "overlay_static.png", "overlay_maze.png"}
    expected |= {f"bar_{m}.png" for m in ("success", "collision", "stuck", "time", "spl")}
    expected |= {f"gif_{p}_{sc}_1.gif" for p in ("pure_pursuit", "expert_global") for sc in ("static", "maze")}
    assert expected <= names
    data = json.loads((tmp_path / "results.json").read_text())
    assert set(data["results"]) == {"pure_pursuit", "expert:global"}
    assert data["seeds"] == [0, 1] and data["versions"]["lerobot"] == "0.6.1"
    table = (tmp_path / "table.md").read_text()
    assert "### static" in table and "| expert:global |" in table
    # the paper's reported LDP row closes each scenario's table of the test split
    static = table[table.index("### static"):table.index("### maze")]
    assert static.rstrip().endswith("| paper's LDP (reported) | 95.7 | 1.4 | 2.9 | 23.6 | 0.654* | 1000 |")
    assert "not comparable" in table
    slow = data["results"]["expert:global"]["static"]
    fast = data["results"]["pure_pursuit"]["static"]
    ratio = plan_time_ratio(fast["plan_ms_all"], fast["plan_batch_all"], slow["plan_ms_all"], slow["plan_batch_all"])
    assert ratio is not None and slow["plan_time_ratio_to_first"] == ratio
    assert f"| expert:global | static | {format_times(ratio['median'])} |" in table
    assert "### planning time per env, in times pure_pursuit's, at equal batch sizes" in table


def test_expert_spec_options_reach_the_expert_and_the_table(tmp_path):
    from ldp_hub.controllers import make_controller

    spec = "expert:global@arrival_radius=0.3"
    controller = make_controller(spec)
    assert controller._make().cfg.arrival_radius == 0.3 and controller.settings["arrival_radius"] == 0.3
    assert make_controller("expert:global")._make().cfg.arrival_radius == 0.0
    benchmark.run(config(tmp_path, policies=[spec], scenarios=["static"], episodes=1))
    data = json.loads((tmp_path / "results.json").read_text())
    assert set(data["results"]) == {spec}
    assert f"| {spec} |" in (tmp_path / "table.md").read_text()


@pytest.mark.parametrize(
    "kw, message",
    [
        (dict(policies=["no/such/thing/here"]), "unknown policy"),
        (dict(policies=["nobody/none"]), "cannot load a LeRobot policy"),
        (dict(scenarios=["forest"]), "unknown scenario 'forest'"),
        (dict(episodes=0), "--episodes must be positive"),
        (dict(chunks=4), "--chunks=4 is more than --episodes=3"),
        (dict(policies=["expert:lazy"]), "unknown preference 'lazy'"),
        (dict(policies=["expert:global@radius=0.3"]), r"unknown MPPI option\(s\) \[.radius.\]"),
        (dict(policies=["expert:global@arrival_radius=near"]), r"arrival_radius='near' \(an MPPI option\): Couldn't parse"),
        (dict(policies=["ldp_hub/pretrained/ldp@num_candidates=true"]),
         r"num_candidates=True in spec .*: Couldn't parse 'true' into a number \(int\)"),
        (dict(policies=["ldp_hub/pretrained/ldp@guidance_scale=[1]"]), r"guidance_scale=\[1\] in spec"),
    ],
)
def test_bad_input_is_refused_before_any_episode(tmp_path, kw, message, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(ValueError, match=message):
        benchmark.run(config(tmp_path, **kw))
    assert not (tmp_path / "table.md").exists()


@pytest.mark.parametrize(
    "config_json, message",
    [
        ({"type": "nav_transformer"}, r"policy type 'nav_transformer' of .* is not available: is its plugin installed\? .*registered types: .*'ldp'"),
        (None, "a folder without config.json: not a LeRobot checkpoint"),
        ("{not json", "is not a LeRobot policy config"),
    ],
)
def test_a_checkpoint_folder_of_an_unknown_type_or_without_config_is_refused(tmp_path, config_json, message):
    folder = tmp_path / "ckpt"
    folder.mkdir()
    if config_json is not None:
        (folder / "config.json").write_text(config_json if isinstance(config_json, str) else json.dumps(config_json))
    with pytest.raises(ValueError, match=message):
        benchmark.run(config(tmp_path / "out", policies=[str(folder)]))
    assert not (tmp_path / "out" / "table.md").exists()


def test_a_hub_model_of_an_unknown_type_is_refused_naming_its_type(tmp_path, monkeypatch):
    """A Hub id whose cached config.json names a type no installed plugin registers."""
    from huggingface_hub import constants

    repo = tmp_path / "hub" / "models--someone--nav-model"
    revision = "0" * 40
    (repo / "snapshots" / revision).mkdir(parents=True)
    (repo / "snapshots" / revision / "config.json").write_text(json.dumps({"type": "nav_transformer"}))
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text(revision)
    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)
    with pytest.raises(ValueError, match=r"policy type 'nav_transformer' of 'someone/nav-model' is not available: "
                                         r"is its plugin installed\? .*registered types: .*'ldp'"):
        benchmark.run(config(tmp_path / "out", policies=["someone/nav-model"]))
    assert not (tmp_path / "out" / "table.md").exists()


def test_sim_options_reach_every_env_and_the_results(tmp_path):
    """The original's final-pose collision check and a 5-step limit: every episode ends by step 5."""
    benchmark.run(config(tmp_path, sim_options={"n_substeps": 1, "max_steps": 5}))
    payload = json.loads((tmp_path / "results.json").read_text())
    assert payload["config"]["sim_options"] == {"n_substeps": 1, "max_steps": 5}
    assert "Simulator options: max_steps=5, n_substeps=1 (the defaults otherwise)." in (tmp_path / "table.md").read_text()
    with open(tmp_path / "episodes.csv") as f:
        assert all(float(row["time_s"]) <= 5 * 0.4 + 1e-9 for row in csv.DictReader(f))
    with pytest.raises(ValueError, match=r"--sim_options: unknown simulator option\(s\) \['beams'\]"):
        benchmark.run(config(tmp_path / "bad", sim_options={"beams": 2000}))
    with pytest.raises(ValueError, match=r"--sim_options: invalid simulator option value\(s\) in \{'max_steps': 'long'\}"):
        benchmark.run(config(tmp_path / "bad", sim_options={"max_steps": "long"}))
    assert benchmark.make_bench_env(config(tmp_path, sim_options={"n_substeps": 1}), "maze").unwrapped.params.n_substeps == 1


def test_cli_exit_code_on_bad_input(tmp_path, capsys):
    from ldp_hub import cli

    assert cli.main(["benchmark", "--scenarios=[forest]", f"--output_dir={tmp_path}"]) == 2
    assert "ldp-hub benchmark: unknown scenario" in capsys.readouterr().err


@pytest.mark.slow
def test_ldp_streams_every_seed_once_and_reproducibly(tmp_path):
    """LDP runs on env slots that start the next seed when an episode ends: every seed is
    played once, on the same env episode as in waves, and the same command gives the same CSV."""
    from ldp_hub.pretrained import PRETRAINED_LDP

    spec = f"{PRETRAINED_LDP}@sampler=DDIM;num_inference_steps=2"
    runs = {}
    for name in ("a", "b"):
        runs[name] = benchmark.run(config(tmp_path / name, policies=[spec, "pure_pursuit"], episodes=3, batch_size=2))
    csv_a = (tmp_path / "a" / "episodes.csv").read_text()
    assert csv_a == (tmp_path / "b" / "episodes.csv").read_text()
    rows = [line.split(",") for line in csv_a.splitlines()[1:]]
    ldp = {int(r[2]): r for r in rows if r[0] == spec}
    wave = {int(r[2]): r for r in rows if r[0] == "pure_pursuit"}
    assert sorted(ldp) == [0, 1, 2]
    for seed in ldp:  # the same env episode: same shortest path
        assert ldp[seed][6] == wave[seed][6]
    m = runs["a"][spec]["dynamic"]
    assert m["plans"] > 0 and m["settings"]["num_inference_steps"] == 2
    # the weights behind the path are recorded, so runs of replaced weights cannot merge
    assert m["settings"]["weights_sha256"] == runs["b"][spec]["dynamic"]["settings"]["weights_sha256"]
    assert len(m["settings"]["weights_sha256"]) == 16
    assert (tmp_path / "a" / f"gif_{benchmark._slug(spec)}_dynamic_1.gif").exists()
    # Each episode draws its own noise: seed 2 alone plays as it did beside seeds 0 and 1
    # (up to the float rounding of a different batch size, which these few steps do not show).
    benchmark.run(config(tmp_path / "c", policies=[spec], first_seed=2, episodes=1, batch_size=1))
    alone = (tmp_path / "c" / "episodes.csv").read_text().splitlines()[1].split(",")
    assert alone[3:5] == ldp[2][3:5]  # outcome, time
    assert float(alone[5]) == pytest.approx(float(ldp[2][5]), rel=1e-3)  # path length
    assert m["success"] + m["collision"] + m["stuck"] == pytest.approx(1.0)


def test_combine_recomputes_the_tables_of_separate_runs(tmp_path):
    from ldp_hub import combine

    a = benchmark.run(config(tmp_path / "a", episodes=3))
    benchmark.run(config(tmp_path / "b", policies=["expert:global"], episodes=2))
    out = combine.combine(combine.CombineConfig(runs=[str(tmp_path / "a"), str(tmp_path / "b")], output_dir=tmp_path / "c"))
    for key in ("success", "success_ci", "spl", "spl_ci", "time"):
        assert out["pure_pursuit"]["dynamic"][key] == a["pure_pursuit"]["dynamic"][key]
    assert out["expert:global"]["dynamic"]["episodes"] == 2
    paired = combine.combine(combine.CombineConfig(runs=[str(tmp_path / "a"), str(tmp_path / "b")],
                                                   output_dir=tmp_path / "d", seeds_in_common=True))
    assert paired["pure_pursuit"]["dynamic"]["episodes"] == 2 and paired["pure_pursuit"]["dynamic"]["seeds"] == [0, 1]
    # its planning times are the whole run's, and the table says which seeds that run played
    assert "| pure_pursuit | dynamic | 0..2 |" in (tmp_path / "d" / "table.md").read_text()
    assert "| expert:global |" in (tmp_path / "c" / "table.md").read_text()
    named = combine.combine(combine.CombineConfig(runs=[str(tmp_path / "a"), str(tmp_path / "b")],
                                                  output_dir=tmp_path / "k", names=["reference", "expert"]))
    rate = 100 * named["expert:global"]["dynamic"]["success"]
    lo, hi = (100 * v for v in named["expert:global"]["dynamic"]["success_ci"])
    table = (tmp_path / "k" / "table.md").read_text()
    assert "| scenario | reference | expert | paper's LDP (reported) |" in table
    assert table.split("| dynamic | ")[1].split("\n")[0].endswith("| 75.5 |")
    assert f"| dynamic | {100 * a['pure_pursuit']['dynamic']['success']:.1f} " in table
    assert f"{rate:.1f} [{lo:.1f}, {hi:.1f}], SPL" in table
    # planning against the first column's, at the batch sizes both played
    run_a, run_b = (json.loads((tmp_path / r / "results.json").read_text())["results"] for r in ("a", "b"))
    ratio = plan_time_ratio(run_a["pure_pursuit"]["dynamic"]["plan_ms_all"], run_a["pure_pursuit"]["dynamic"]["plan_batch_all"],
                            run_b["expert:global"]["dynamic"]["plan_ms_all"], run_b["expert:global"]["dynamic"]["plan_batch_all"])
    assert ratio is not None and named["expert:global"]["dynamic"]["plan_time_ratio_to_first"] == ratio
    assert f"| expert | dynamic | {format_times(ratio['median'])} |" in table.split("in times reference's, at equal batch sizes")[1]
    with pytest.raises(ValueError, match="--names has 1 names for 2 policies"):
        combine.combine(combine.CombineConfig(runs=[str(tmp_path / "a"), str(tmp_path / "b")],
                                              output_dir=tmp_path / "l", names=["one"]))
    benchmark.run(config(tmp_path / "g", policies=["expert:global"], episodes=2, first_seed=2))
    more = combine.combine(combine.CombineConfig(runs=[str(tmp_path / "b"), str(tmp_path / "g")], output_dir=tmp_path / "h"))
    assert more["expert:global"]["dynamic"]["episodes"] == 4 and more["expert:global"]["dynamic"]["seeds"] == [0, 3]
    # planning medians pool the plans of both runs (not the last run's median)
    run_b, run_g = (json.loads((tmp_path / r / "results.json").read_text())["results"]["expert:global"]["dynamic"]
                    for r in ("b", "g"))
    pooled = plan_medians(run_b["plan_ms_all"] + run_g["plan_ms_all"], run_b["plan_batch_all"] + run_g["plan_batch_all"])
    assert {k: more["expert:global"]["dynamic"][k] for k in pooled} == pooled
    assert pooled["plans"] == run_b["plans"] + run_g["plans"] > 0
    meta = json.loads((tmp_path / "g" / "results.json").read_text())
    legacy = json.loads(json.dumps(meta))  # a run written before every plan's time was kept
    del legacy["results"]["expert:global"]["dynamic"]["plan_ms_all"]
    (tmp_path / "g" / "results.json").write_text(json.dumps(legacy))
    mixed = combine.combine(combine.CombineConfig(runs=[str(tmp_path / "b"), str(tmp_path / "g")], output_dir=tmp_path / "j"))
    row = mixed["expert:global"]["dynamic"]
    assert row["plan_ms_per_env_median"] is None
    assert row["plan_ms_per_env_median_per_run"] == [run_b["plan_ms_per_env_median"], run_g["plan_ms_per_env_median"]]
    assert "(per run)" in (tmp_path / "j" / "table.md").read_text()
    meta["results"]["expert:global"]["dynamic"]["settings"] = {"horizon": 99}
    (tmp_path / "g" / "results.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"ran with different settings \['horizon'"):
        combine.combine(combine.CombineConfig(runs=[str(tmp_path / "b"), str(tmp_path / "g")], output_dir=tmp_path / "i"))
    meta["config"]["sim_options"] = {"n_substeps": 1}  # another simulator setting: never one table
    (tmp_path / "g" / "results.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"different simulator options .*'n_substeps': 1"):
        combine.combine(combine.CombineConfig(runs=[str(tmp_path / "b"), str(tmp_path / "g")], output_dir=tmp_path / "i"))
    combine.combine(combine.CombineConfig(runs=[str(tmp_path / "g")], output_dir=tmp_path / "m"))
    assert "Simulator options: n_substeps=1 (the defaults otherwise)." in (tmp_path / "m" / "table.md").read_text()
    assert json.loads((tmp_path / "m" / "results.json").read_text())["sim_options"] == {"n_substeps": 1}
    with pytest.raises(ValueError, match="in two runs"):
        combine.combine(combine.CombineConfig(runs=[str(tmp_path / "a"), str(tmp_path / "a")], output_dir=tmp_path / "e"))
    from ldp_hub import cli

    assert cli.main(["combine", f"--runs=[{tmp_path / 'nothing'}]", f"--output_dir={tmp_path / 'f'}"]) == 2


def test_progress_bar_shows_the_running_rates(tmp_path):
    import io

    from tqdm import tqdm

    from types import SimpleNamespace

    def env(first_x: float):  # heading pi/2 (+y): a first move along x is sideways
        return SimpleNamespace(trajectory=[(1.0, 2.0), (1.0 + first_x, 2.0 - 0.25)],
                               episode=SimpleNamespace(start=(1.0, 2.0, np.pi / 2)), params=SimpleNamespace(dt=0.4))

    bar = tqdm(total=3, file=io.StringIO())
    results, cfg = [], config(tmp_path)
    for outcome in ("is_success", "is_collision", "is_success"):
        info = {k: k == outcome for k in ("is_success", "is_collision", "is_stuck")}
        info.update(elapsed_time=10.0, path_length=5.0, shortest_path_length=4.0)
        benchmark._record("static", 10 + len(results), info, env(0.1), cfg, results, {}, bar)  # not the overlay seed
    assert bar.n == 3 and bar.postfix == "succ 67% coll 33% stuck 0%"
    assert [r.outcome for r in results] == ["success", "collision", "success"]
    assert [r.first_move for r in results] == ["reverse"] * 3  # 0.25 m backwards along the heading
    assert benchmark.first_move(SimpleNamespace(**{**vars(env(0.3)), "trajectory": [(1.0, 2.0), (1.3, 2.005)]})) == "standing"


def test_weights_fingerprint_tells_replaced_weights_apart():
    import torch
    from lerobot_policy_ldp import LdpPolicy

    from ldp_hub.controllers import weights_fingerprint
    from ldp_hub.pretrained import PRETRAINED_LDP

    policy = LdpPolicy.from_pretrained(PRETRAINED_LDP)
    before = weights_fingerprint(policy)
    assert weights_fingerprint(policy) == before
    with torch.no_grad():
        next(policy.parameters()).view(-1)[0] += 1e-3
    assert weights_fingerprint(policy) != before
