"""The main job (`ldp-hub demo`) on its smallest setting."""

from __future__ import annotations

import pytest

from ldp_hub import demo
from ldp_hub.pretrained import PRETRAINED_LDP, pretrained_spec


@pytest.mark.slow
def test_demo_runs_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    assert demo.main([f"--output_dir={out}", "--episodes=1", "--dataset_episodes=1", "--workers=1", "--scenarios=[static,zigzag]", "--with_reference=false"]) == 0
    report = (out / "report.md").read_text()
    assert str((out / "report.md").resolve()) in capsys.readouterr().out
    assert (out / "dataset" / "README.md").exists() and (out / "dataset" / "meta" / "info.json").exists()
    assert "### scenario: static" in report and "### scenario: zigzag" in report
    assert "| expert:global |" in report
    if (PRETRAINED_LDP / "config.json").exists():
        assert f"| {pretrained_spec(fast=True)} |" in report
        assert f"| {pretrained_spec(fast=True, candidates=True)} |" in report
    for name in ("bar_success.png", "overlay_static.png", "gif_expert_global_zigzag_0.gif"):
        assert (out / "benchmark" / name).exists()
