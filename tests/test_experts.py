"""The privileged MPPI expert and its two preferences."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ldp_hub.experts import GLOBAL_WAYPOINT, make_expert, preference_target
from ldp_hub.experts.evaluate import EvaluateConfig, evaluate, summarize
from ldp_hub.recorder import make_env, run_episode


def _privileged(pose, goal, path):
    return SimpleNamespace(pose=np.asarray(pose, float), goal=np.asarray(goal, float), global_path=path)


def test_preference_targets():
    path = np.stack([np.linspace(0, 10, 100), np.zeros(100)], axis=1)  # 10 m straight path
    ps = _privileged([0, 0, 0], [10, 0], path)
    np.testing.assert_array_equal(preference_target("local", ps), [10, 0])
    np.testing.assert_array_equal(preference_target("global", ps), path[GLOBAL_WAYPOINT])
    short = np.stack([np.linspace(0, 3.5, 100), np.zeros(100)], axis=1)  # 3.5 m left: the goal
    np.testing.assert_array_equal(preference_target("global", _privileged([0, 0, 0], [3.5, 0], short)), [3.5, 0])
    # "farther than 4 m" is along the path: a 3 m straight-line goal behind a wall still uses the path
    detour = np.concatenate([np.stack([np.zeros(50), np.linspace(0, 3, 50)], 1), np.stack([np.linspace(0, 3, 50), np.full(50, 3.0)], 1)])
    target = preference_target("global", _privileged([0, 0, 0], [3, 3], detour))
    np.testing.assert_array_equal(target, detour[GLOBAL_WAYPOINT])
    assert preference_target("global", _privileged([0, 0, 0], [9, 9], None)).tolist() == [9, 9]
    with pytest.raises(ValueError, match="unknown preference 'fast'"):
        preference_target("fast", ps)


def test_unknown_expert_and_preference():
    with pytest.raises(ValueError, match="unknown expert 'sac'"):
        make_expert("sac", "local")
    with pytest.raises(ValueError, match="unknown preference 'middle'"):
        make_expert("mppi", "middle")


@pytest.mark.parametrize("bad, message", [
    ({"preferences": ["goal"]}, "unknown preference 'goal'"),
    ({"scenarios": ["forest"]}, "unknown scenario 'forest'"),
    ({"split": "val"}, "unknown split 'val'"),
    ({"episodes": 0}, "--episodes=0"),
    ({"expert_options": {"radius": 0.3}}, r"unknown MPPI option\(s\) \[.radius.\]"),
])
def test_evaluate_checks_its_settings_before_any_worker_starts(bad, message, tmp_path, monkeypatch):
    import ldp_hub.experts.evaluate as evaluate_module

    monkeypatch.setattr(evaluate_module.mp, "get_context", lambda *a: pytest.fail("a worker pool was started"))
    out = tmp_path / "rows.json"
    with pytest.raises(ValueError, match=message):
        evaluate(EvaluateConfig(**{"episodes": 1, "workers": 2, "output": str(out), **bad}))
    assert not out.exists()


def test_evaluate_cli_exits_2_with_the_message(capsys):
    from ldp_hub.experts.evaluate import main

    assert main(["--scenarios=[forest]", "--episodes=1"]) == 2
    assert "unknown scenario 'forest'" in capsys.readouterr().out


def test_expert_is_deterministic_and_within_limits():
    env = make_env("dynamic", "test")
    runs = []
    for _ in range(2):
        expert = make_expert("mppi", "global")
        rec = run_episode(env, expert, "dynamic", "global", 3, record=True)
        runs.append(rec)
    a, b = runs
    assert a.outcome == b.outcome and a.length == b.length
    np.testing.assert_array_equal(a.frames["action"], b.frames["action"])
    act = a.frames["action"]
    assert act.dtype == np.float32 and act.shape[1] == 2
    assert np.all(np.abs(act[:, 0]) <= 0.6 + 1e-6) and np.all(np.abs(act[:, 1]) <= 0.785 + 1e-6)
    assert a.frames["costmap"].shape == (a.length, 84, 84, 3)


def test_expert_solves_easy_episodes():
    env = make_env("static", "test")
    outcomes = [run_episode(env, make_expert("mppi", "global"), "static", "global", k, record=False).outcome for k in (0, 1)]
    assert outcomes == ["success", "success"]


@pytest.mark.slow
def test_local_expert_trapped_in_maze_where_global_succeeds():
    """Maze test episode 2: the greedy local expert stays behind a wall until the time
    limit; the global expert, following the A* path, reaches the goal."""
    env = make_env("maze", "test")
    local = run_episode(env, make_expert("mppi", "local"), "maze", "local", 2, record=False)
    glob = run_episode(env, make_expert("mppi", "global"), "maze", "global", 2, record=False)
    assert local.outcome == "stuck", local
    assert glob.outcome == "success", glob
    # (the A* "shortest feasible" length is on the 0.5 m-inflated grid: the robot may cut
    # corners and drive less than it, so only the order of magnitude is checked)
    assert 0.8 * glob.shortest_path_length < glob.path_length < 3 * glob.shortest_path_length


def test_summarize_spl():
    rows = [("success", 10.0, 5.0, 4.0, 0.8), ("stuck", 80.0, 2.0, 4.0, 0.0)]
    s = summarize(rows)
    assert s["success"] == 0.5 and s["stuck"] == 0.5 and s["collision"] == 0.0
    assert s["spl"] == pytest.approx(0.4) and s["time_s"] == 10.0


def test_arrival_radius_ends_the_slow_approach_to_the_goal():
    """With arrival_radius the cost-to-go ends on arrival, so the expert no longer slows down to
    arrive at its horizon's end; the default (0) keeps the slow approach of the earlier datasets."""
    env = make_env("static", "test")
    runs = {r: run_episode(env, make_expert("mppi", "global", arrival_radius=r), "static", "global", 0, record=True)
            for r in (0.0, 0.3)}
    near_speed = {}
    for r, rec in runs.items():
        assert rec.outcome == "success"
        dist = np.hypot(rec.frames["state"][:, 0], rec.frames["state"][:, 1])
        near_speed[r] = float(np.mean(rec.frames["action"][dist < 1.0, 0]))
    assert near_speed[0.3] > near_speed[0.0] + 0.1
    assert runs[0.3].elapsed_time < runs[0.0].elapsed_time
    with pytest.raises(ValueError, match=r"unknown MPPI option\(s\) \['arrival'\]"):
        make_expert("mppi", "global", arrival=0.3)
