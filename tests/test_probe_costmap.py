"""`ldp-hub probe-costmap`: the bumper-gap labels, the probe's scores, and a small run."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lerobot_env_ldp.sim.sensors import GAP_CAP, bumper_gaps

from ldp_hub.pretrained import PRETRAINED_LDP
from ldp_hub.probe_costmap import ProbeCostmapConfig, linear_probe, run


def test_bumper_gaps_measure_from_the_bumpers_inside_the_swath():
    ranges = np.full(360, 10.0)
    ranges[180] = 0.8  # straight behind: 0.3 m from the rear bumper of a 1.0 m robot
    ranges[90] = 0.4  # beside the robot (x = 0): neither behind nor ahead of a bumper
    ranges[5] = 1.2  # ahead, 0.105 m to the left (inside the 0.45 m half-swath): 0.7 m from the front bumper
    behind, ahead = bumper_gaps(ranges, length=1.0, width=0.7)
    assert behind == pytest.approx(0.3)
    assert ahead == pytest.approx(1.2 * np.cos(np.radians(5)) - 0.5)
    assert bumper_gaps(np.full(360, 10.0), 1.0, 0.7) == (GAP_CAP, GAP_CAP)


def test_the_env_measures_its_bumper_gaps_on_its_last_scan():
    import gymnasium as gym

    import lerobot_env_ldp  # noqa: F401

    env = gym.make("lerobot_env_ldp/Static-v0").unwrapped
    with pytest.raises(RuntimeError, match="reset"):
        env.bumper_gaps()
    env.reset(seed=3)
    p = env.params
    assert env.bumper_gaps() == bumper_gaps(env.last_ranges, p.robot_length, p.robot_width)
    env.step(np.array([0.6, 0.0], dtype=np.float32))
    assert env.bumper_gaps() == bumper_gaps(env.last_ranges, p.robot_length, p.robot_width)
    env.close()


def test_linear_probe_scores_a_linear_target_perfectly_and_noise_poorly():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(400, 5))
    exact = linear_probe(x, 0.5 + 0.1 * x[:, 0], threshold=0.5, ridge=1e-6)
    assert exact["r2"] == pytest.approx(1.0) and exact["accuracy"] == 1.0
    noise = linear_probe(x, rng.normal(size=400), threshold=0.0, ridge=1e-6)
    assert noise["r2"] < 0.1 and 0.3 < noise["share_below"] < 0.7


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match=r"unknown scenario\(s\) \['forest'\]"):
        ProbeCostmapConfig(scenarios=["forest"]).validate()
    with pytest.raises(ValueError, match=r"--episodes must be at least 10 \(a 70/30 split\), got 3"):
        ProbeCostmapConfig(episodes=3).validate()
    with pytest.raises(ValueError, match="--crop must be at least 1 pixel, got 0"):
        ProbeCostmapConfig(crop=0).validate()


@pytest.mark.skipif(not (PRETRAINED_LDP / "config.json").exists(), reason="no shipped checkpoint in this checkout")
def test_small_run_writes_every_probe(tmp_path, capsys):
    out = tmp_path / "probe.json"
    result = run(ProbeCostmapConfig(checkpoint=str(PRETRAINED_LDP), scenarios=["static"], episodes=20, output=out))
    assert json.loads(out.read_text())["frames"] == 20 == result["frames"]
    assert set(result["probes"]) == {"costmap feature", "raw 24 x 24 crop"}
    for sides in result["probes"].values():
        assert set(sides) == {"behind", "ahead"}
        assert all(0.0 <= s["accuracy"] <= 1.0 and (s["r2"] is None or np.isfinite(s["r2"])) for s in sides.values())
    assert set(result["film_input_weight"]) == {"costmap", "goal", "path"}
    assert all(w > 0 for w in result["film_input_weight"].values())
    assert "| raw 24 x 24 crop |" in capsys.readouterr().out
    assert json.loads(out.read_text())["probes"] == result["probes"]
    # the labels are the gaps at the episode starts, measured here again from fresh resets: the
    # scored rows (the last 30%) have the same share below the threshold for every input
    from ldp_hub.recorder import make_env

    env = make_env("static").unwrapped
    gaps = []
    for seed in range(ProbeCostmapConfig.first_seed, ProbeCostmapConfig.first_seed + 20):
        env.reset(seed=seed)
        gaps.append(env.bumper_gaps())
    scored = np.array(gaps)[14:]
    for j, side in enumerate(("behind", "ahead")):
        expected = float((scored[:, j] < ProbeCostmapConfig.threshold).mean())
        assert {p[side]["share_below"] for p in result["probes"].values()} == {expected}


def test_a_crop_larger_than_the_costmap_is_refused(tmp_path):
    with pytest.raises(ValueError, match=r"--crop=90 is larger than the costmap \(84 x 84 pixels\)"):
        run(ProbeCostmapConfig(scenarios=["static"], episodes=10, crop=90, output=tmp_path / "p.json"))
    assert not (tmp_path / "p.json").exists()
