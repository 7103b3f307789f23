"""`ldp-hub bench-planner` runs, prints the Markdown table and writes JSON with the paper baseline
(no timing assertions: the values depend on the machine)."""

from __future__ import annotations

import json

import pytest


@pytest.mark.slow
def test_bench_planner_writes_table_and_json(tmp_path, capsys):
    from ldp_hub.bench_planner import SETTINGS, main

    out = tmp_path / "bench.json"
    rc = main([f"--output={out}", "--quick=true", "--repeats=1", "--batch=2", "--train_batch=2",
               "--train_steps=1", "--omega_one_rows=false"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "| U-Net (params) | sampler | omega |" in printed and "**(paper)**" in printed
    result = json.loads(out.read_text())
    b1 = [r for r in result["plans"] if r["batch"] == 1]
    assert {(r["unet"], r["sampler"], r["steps"]) for r in b1} == {
        (u, s, n) for u in ("small", "original") for s, n in SETTINGS
    }
    paper = [r for r in b1 if (r["unet"], r["sampler"], r["steps"]) == ("original", "DDPM", 100)]
    assert len(paper) == 1 and paper[0]["speedup_vs_paper"] == pytest.approx(1.0)
    assert all(r["ms_median"] > 0 and r["speedup_vs_paper"] > 0 for r in b1)
    b2 = [r for r in result["plans"] if r["batch"] == 2]
    assert b2 and all(r["plans_per_s"] > 0 for r in b2)
    assert {t["unet"] for t in result["training"]} == {"small", "original"}
    assert all(t["samples_per_s"] > 0 for t in result["training"])
    assert result["paper_setting"] == {"unet": "original", "sampler": "DDPM", "steps": 100, "omega": 1.5}
    assert result["markdown"].splitlines()[0] in printed


def test_bench_planner_refuses_a_grid_without_the_paper_baseline(tmp_path):
    from ldp_hub.bench_planner import main

    with pytest.raises(ValueError, match="must include 'original'"):
        main([f"--output={tmp_path / 'x.json'}", "--unet_sizes=[small]"])
