"""The console scripts: `lerobot-train --policy.type=ldp` with periodic evaluation, then `lerobot-eval`
on its checkpoint, on a small LDP dataset (fps 2.5) built here; a stock LeRobot policy trained and
benchmarked; lerobot-eval on the shipped checkpoint."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from policy_fixtures import build_ldp_dataset_in_subprocess

BIN = Path(sys.executable).parent
REPO_ID = "local/ldp_policy_cli"


def _env(tmp: Path) -> dict[str, str]:
    env = dict(os.environ)
    env.update(
        HF_HUB_OFFLINE="1",
        HF_HOME=str(tmp / "hf"),
        HF_LEROBOT_HOME=str(tmp / "hf" / "lerobot"),
        WANDB_MODE="disabled",
        # One thread: on a shared 2-core machine, two OpenMP threads per process can stall for seconds.
        OMP_NUM_THREADS="1",
        MKL_NUM_THREADS="1",
    )
    return env


def _run(args: list[str], env: dict, timeout: int) -> subprocess.CompletedProcess:
    proc = subprocess.run(args, env=env, capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        tail = (proc.stdout + proc.stderr)[-6000:]
        pytest.fail(f"{Path(args[0]).name} exited with {proc.returncode}:\n{tail}")
    return proc


@pytest.mark.slow
def test_lerobot_train_with_periodic_eval_then_lerobot_eval(tmp_path):
    env = _env(tmp_path)
    root = tmp_path / "dataset"
    build_ldp_dataset_in_subprocess(root, env, repo_id=REPO_ID, n_episodes=3, steps=12, scenario="dynamic", seed=0)
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["fps"] == 2.5 and info["total_episodes"] == 3

    out = tmp_path / "train"
    train = _run(
        [
            str(BIN / "lerobot-train"),
            f"--dataset.repo_id={REPO_ID}",
            f"--dataset.root={root}",
            "--policy.type=ldp",
            "--env.type=ldp",
            "--env.task=static",
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            # a fast sampler and tiny episodes keep the periodic evaluations short
            "--policy.sampler=DDIM",
            "--policy.num_inference_steps=2",
            "--env.episode_length=4",
            "--steps=4",
            "--env_eval_freq=2",
            "--save_freq=2",
            "--eval.n_episodes=1",
            "--eval.batch_size=1",
            "--batch_size=4",
            "--num_workers=0",
            "--log_freq=2",
            "--seed=0",
            f"--output_dir={out}",
        ],
        env,
        timeout=300,
    )
    log = train.stdout + train.stderr
    assert "Eval policy at step 2" in log and "Eval policy at step 4" in log  # periodic evaluation
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    assert (out / "checkpoints" / "000002" / "pretrained_model" / "model.safetensors").is_file()
    for name in ("config.json", "model.safetensors", "train_config.json", "README.md",
                 "policy_preprocessor.json", "policy_postprocessor.json"):
        assert (ckpt / name).is_file(), name
    cfg = json.loads((ckpt / "config.json").read_text())
    assert cfg["type"] == "ldp" and cfg["sampler"] == "DDIM"
    train_cfg = json.loads((ckpt / "train_config.json").read_text())
    assert train_cfg["env"]["fps"] == 2.5  # the float fps survives the saved train config
    # the EMA step counter went up once per optimizer step
    from safetensors.torch import load_file

    weights = load_file(str(ckpt / "model.safetensors"))
    assert int(weights["ema_step"]) == 4 and any(k.startswith("ema_model.unet.") for k in weights)

    eval_dir = tmp_path / "eval"
    _run(
        [
            str(BIN / "lerobot-eval"),
            f"--policy.path={ckpt}",
            "--env.type=ldp",
            "--env.task=static",
            "--env.episode_length=4",
            "--eval.n_episodes=2",
            "--eval.batch_size=1",
            "--policy.device=cpu",
            "--seed=0",
            f"--output_dir={eval_dir}",
        ],
        env,
        timeout=180,
    )
    info = json.loads((eval_dir / "eval_info.json").read_text())
    overall = info["overall"]
    assert overall["n_episodes"] == 2
    assert 0.0 <= overall["pc_success"] <= 100.0
    assert all(isinstance(r, float) for r in info["per_task"][0]["metrics"]["sum_rewards"])


@pytest.mark.slow
def test_a_stock_lerobot_policy_trains_on_the_dataset_and_runs_in_the_benchmark(tmp_path):
    """The journey for any LeRobot policy: lerobot-train --policy.type=diffusion on an LDP dataset
    (the costmap as its camera, environment_state as its env state), then ldp-hub benchmark on
    that checkpoint, which loads it through LeRobot's factory and its saved processors."""
    env = _env(tmp_path)
    root = tmp_path / "dataset"
    build_ldp_dataset_in_subprocess(root, env, repo_id=REPO_ID, n_episodes=2, steps=12, scenario="static", seed=1)
    out = tmp_path / "train"
    _run(
        [
            str(BIN / "lerobot-train"),
            f"--dataset.repo_id={REPO_ID}",
            f"--dataset.root={root}",
            "--policy.type=diffusion",
            "--policy.n_obs_steps=2",
            "--policy.horizon=8",
            "--policy.n_action_steps=4",
            # offline: no ImageNet weights to download; small dims keep the test short
            "--policy.pretrained_backbone_weights=null",
            "--policy.use_group_norm=true",
            "--policy.down_dims=[32,64]",
            "--policy.diffusion_step_embed_dim=32",
            "--policy.num_inference_steps=2",
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            "--env.type=ldp",
            "--env.task=static",
            "--env_eval_freq=0",
            "--steps=2",
            "--save_freq=2",
            "--batch_size=4",
            "--num_workers=0",
            "--seed=0",
            f"--output_dir={out}",
        ],
        env,
        timeout=300,
    )
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    assert json.loads((ckpt / "config.json").read_text())["type"] == "diffusion"

    bench = tmp_path / "bench"
    _run(
        [
            str(BIN / "ldp-hub"),
            "benchmark",
            f"--policies=[{ckpt}]",
            "--scenarios=[static]",
            "--episodes=2",
            "--batch_size=2",
            "--gif_seeds=[]",
            f"--output_dir={bench}",
        ],
        env,
        timeout=300,
    )
    data = json.loads((bench / "results.json").read_text())
    row = data["results"][str(ckpt)]["static"]
    assert row["episodes"] == 2 and row["plans"] > 0
    assert abs(row["success"] + row["collision"] + row["stuck"] - 1.0) < 1e-9
    assert row["settings"]["type"] == "diffusion" and row["settings"]["num_inference_steps"] == 2
    assert f"| {ckpt} |" in (bench / "table.md").read_text()


@pytest.mark.slow
def test_lerobot_eval_runs_the_shipped_folder(tmp_path):
    """`lerobot-eval --policy.path=ldp_hub/pretrained/ldp` (a fast sampler and short episodes keep it brief)."""
    from ldp_hub.pretrained import PRETRAINED_LDP

    out = tmp_path / "eval"
    _run(
        [
            str(BIN / "lerobot-eval"),
            f"--policy.path={PRETRAINED_LDP}",
            "--env.type=ldp",
            "--env.task=maze",
            "--env.episode_length=5",
            "--eval.n_episodes=2",
            "--eval.batch_size=2",
            "--policy.device=cpu",
            "--policy.sampler=DDIM",
            "--policy.num_inference_steps=2",
            "--seed=0",
            f"--output_dir={out}",
        ],
        _env(tmp_path),
        timeout=300,
    )
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2 and 0.0 <= info["overall"]["pc_success"] <= 100.0
    rewards = info["per_task"][0]["metrics"]["sum_rewards"]
    assert len(rewards) == 2 and all(math.isfinite(r) for r in rewards)  # the shipped weights drove 2 episodes
