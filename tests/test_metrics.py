"""The paper's metrics on hand-made episodes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ldp_hub.metrics import (EpisodeResult, bootstrap_mean, format_times, markdown_table, plan_ratio_table, plan_time_ratio,
                             spl_terms, summarize, wilson)


def ep(outcome, time=10.0, p=10.0, l=8.0, seed=0):
    return EpisodeResult("static", seed, outcome, time, p, l)


def test_spl_is_anderson_et_al():
    results = [ep("success", p=10.0, l=8.0), ep("success", p=5.0, l=8.0), ep("collision", p=2.0, l=8.0), ep("stuck", p=30, l=8)]
    np.testing.assert_allclose(spl_terms(results), [0.8, 1.0, 0.0, 0.0])
    assert summarize(results)["spl"] == pytest.approx(0.45)


def test_time_is_over_successes_only_and_rates_sum_to_one():
    results = [ep("success", time=10), ep("success", time=20), ep("collision", time=2), ep("stuck", time=80)]
    m = summarize(results)
    assert m["time"] == pytest.approx(15.0)
    assert m["success"] + m["collision"] + m["stuck"] == pytest.approx(1.0)
    assert (m["success"], m["collision"], m["stuck"]) == (0.5, 0.25, 0.25)
    assert math.isnan(summarize([ep("stuck")])["time"])


def test_wilson_bounds():
    lo, hi = wilson(95, 100)
    assert lo == pytest.approx(0.8883, abs=1e-3) and hi == pytest.approx(0.9785, abs=1e-3)
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == pytest.approx(1.0)
    lo, hi = wilson(5, 10)
    assert lo < 0.5 < hi


def test_bootstrap_interval_brackets_the_mean_and_is_reproducible():
    values = np.random.default_rng(1).normal(20, 3, 200)
    lo, hi = bootstrap_mean(values)
    assert lo < values.mean() < hi and hi - lo < 1.5
    assert bootstrap_mean(values) == (lo, hi)


def test_bad_outcome_and_empty_input():
    with pytest.raises(ValueError, match="outcome must be one of"):
        ep("crashed")
    with pytest.raises(ValueError, match="no episodes"):
        summarize([])


def test_markdown_table_has_the_paper_columns():
    table = markdown_table({"LDP": summarize([ep("success"), ep("collision")])})
    assert table.splitlines()[0].startswith("| method | Succ (%) | Coll (%) | Stuck (%) | Time (s) | SPL")
    assert "| LDP | 50.0 [" in table


def test_plan_time_ratio_compares_equal_batch_sizes():
    # base: 5 ms per env at batch 50, 10 ms alone; the slow policy: 16x and 20x that, and most of
    # its plans alone, so its median per env over all plans (200 ms) would say 20x, not 16-20x
    base_ms, base_batch = [250.0] * 10 + [10.0] * 3, [50] * 10 + [1] * 3
    slow_ms, slow_batch = [4000.0] * 3 + [200.0] * 20 + [999.0], [50] * 3 + [1] * 20 + [7]
    r = plan_time_ratio(base_ms, base_batch, slow_ms, slow_batch)
    assert r == {"median": 18.0, "low": 16.0, "high": 20.0, "batch_sizes": 2}  # batch 7: base never played it
    assert plan_time_ratio(base_ms, base_batch, slow_ms[:2], slow_batch[:2]) is None  # 2 plans < min_plans
    table, ratios = plan_ratio_table({("fast", "static"): {"plan_ms_all": base_ms, "plan_batch_all": base_batch},
                                      ("slow", "static"): {"plan_ms_all": slow_ms, "plan_batch_all": slow_batch},
                                      ("expert", "static"): {}},  # no plans recorded: no row
                                     ["fast", "slow", "expert"], ["static"], {"fast": "F", "slow": "S", "expert": "E"})
    assert ratios == {("slow", "static"): r}
    assert "in times F's, at equal batch sizes" in table and "| S | static | 18.0 | 16.0-20.0 | 2 |" in table
    assert plan_ratio_table({}, ["fast", "slow"], ["static"], {"fast": "F", "slow": "S"}) == ("", {})
    assert (format_times(16.04), format_times(0.0071234)) == ("16.0", "0.0071")
