"""`ldp-hub probe-costmap`: does a checkpoint's costmap feature tell how close the obstacles are?

At episode starts (train split, fresh seeds) it labels each costmap with the gap between the
bumpers and the nearest obstacle straight behind and straight ahead (from the laser, within the
footprint's width plus 0.1 m, capped at 1 m), and fits a ridge regression (a linear probe) from
  - the checkpoint's costmap feature of that frame,
  - its near-field feature, when the checkpoint has one (near_field_crop > 0),
  - the raw central crop of the costmap (its obstacle pixels), the reference,
on 70% of the frames. On the other 30% it reports R^2 and the accuracy of "gap below
--threshold", beside the share of such frames (the accuracy of always answering "no").

A feature the encoder computes is used only as far as the U-Net weighs it, so it also reports the
mean absolute input weight of the U-Net's FiLM layers on each conditioning part (costmap,
near field, goal, path): the columns of a part that a warm start added begin at zero. Both come
from the weights that plan (the EMA ones where the checkpoint has them). Prints Markdown tables
and writes JSON.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import numpy as np

from lerobot_env_ldp import GYM_IDS
from lerobot_env_ldp.sim.sensors import OBSTACLE, costmap_levels
from lerobot_policy_ldp.modeling_ldp import central_crop

from .recorder import make_env


@dataclass
class ProbeCostmapConfig:
    checkpoint: str = "ldp_hub/pretrained/ldp"
    scenarios: list[str] = field(default_factory=lambda: ["static", "maze"])
    episodes: int = 1500  # starts per scenario
    first_seed: int = 300000  # train-split seeds, beyond those of the shipped data and validation
    crop: int = 24  # pixels per side of the raw-crop reference
    threshold: float = 0.3  # m
    ridge: float = 1.0
    output: Path = Path("outputs/probe_costmap.json")

    def validate(self) -> None:
        unknown = [s for s in self.scenarios if s not in GYM_IDS]
        if unknown:
            raise ValueError(f"unknown scenario(s) {unknown}; valid: {sorted(GYM_IDS)}")
        if self.episodes < 10:
            raise ValueError(f"--episodes must be at least 10 (a 70/30 split), got {self.episodes}")
        if self.crop < 1:
            raise ValueError(f"--crop must be at least 1 pixel, got {self.crop}")


def linear_probe(features: np.ndarray, target: np.ndarray, threshold: float, ridge: float) -> dict:
    """Ridge regression fitted on the first 70% of rows, scored on the rest (R^2 is None where
    the scored rows' target does not vary)."""
    n = len(features)
    split = int(0.7 * n)
    a = np.hstack([features, np.ones((n, 1))])
    w = np.linalg.solve(a[:split].T @ a[:split] + ridge * np.eye(a.shape[1]), a[:split].T @ target[:split])
    pred, truth = a[split:] @ w, target[split:]
    spread = float(((truth - truth.mean()) ** 2).sum())
    r2 = 1.0 - float(((pred - truth) ** 2).sum()) / spread if spread > 0 else None  # None: constant target
    return {
        "r2": r2,
        "accuracy": float(((pred < threshold) == (truth < threshold)).mean()),
        "share_below": float((truth < threshold).mean()),
    }


def collect(cfg: ProbeCostmapConfig) -> tuple[np.ndarray, np.ndarray]:
    """Costmaps (N, 84, 84, 3) uint8 and gaps (N, 2) at the starts of the chosen episodes."""
    images, gaps = [], []
    for scenario in cfg.scenarios:
        env = make_env(scenario, split="train").unwrapped
        size = env.observation_space["pixels"]["costmap"].shape[0]
        if cfg.crop > size:  # refused before any reset or model load
            raise ValueError(f"--crop={cfg.crop} is larger than the costmap ({size} x {size} pixels)")
        for seed in range(cfg.first_seed, cfg.first_seed + cfg.episodes):
            obs, _ = env.reset(seed=seed)
            images.append(obs["pixels"]["costmap"])
            gaps.append(env.bumper_gaps())
        env.close()
    return np.stack(images), np.array(gaps)


def load_sampling_model(checkpoint: str):
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    from lerobot_policy_ldp import LdpPolicy

    return LdpPolicy.from_pretrained(checkpoint).eval().sampling_model


def conditioning_weights(model) -> dict[str, float]:
    """Mean |weight| of the FiLM layers' inputs per conditioning part ("costmap", "goal", ...),
    over every layer, observation step and feature of the part."""
    parts = [name.split("/")[1].rstrip("0123456789") for name in model.conditioning_layout()]
    sums: dict[str, float] = {}
    counts: dict[str, int] = {}
    import torch

    film = [layer for name, block in model.unet.named_modules() if name.endswith("cond_encoder")
            for layer in block.modules() if isinstance(layer, torch.nn.Linear)]  # lerobot's Mish, Linear
    if not film:
        raise ValueError("no FiLM layers (cond_encoder) in the U-Net: not lerobot's DiffusionConditionalUnet1d?")
    for layer in film:
        weight = layer.weight.detach()
        cond = weight[:, weight.shape[1] - len(parts) :].abs()  # the diffusion-step embedding comes first
        for column, part in enumerate(parts):
            sums[part] = sums.get(part, 0.0) + float(cond[:, column].sum())
            counts[part] = counts.get(part, 0) + cond.shape[0]
    return {part: sums[part] / counts[part] for part in sums}


def checkpoint_features(model, images: np.ndarray) -> dict[str, np.ndarray]:
    import torch

    x = torch.from_numpy(images).permute(0, 3, 1, 2).float() / 255.0  # as LeRobot feeds images
    encoders = {"costmap feature": model.costmap_encoder}
    if model.config.near_field_crop:
        encoders["near-field feature"] = model.near_field_encoder
    with torch.no_grad():
        return {name: torch.cat([enc(x[i : i + 256]) for i in range(0, len(x), 256)]).numpy()
                for name, enc in encoders.items()}


def _cell(score: dict) -> str:
    r2 = "-" if score["r2"] is None else f"{score['r2']:.2f}"
    return f"{r2} / {100 * score['accuracy']:.1f}% / {100 * score['share_below']:.1f}%"


def run(cfg: ProbeCostmapConfig) -> dict:
    cfg.validate()
    images, gaps = collect(cfg)
    model = load_sampling_model(cfg.checkpoint)
    inputs = checkpoint_features(model, images)
    weights = conditioning_weights(model)
    rows = cols = central_crop(images.shape[1], cfg.crop)
    crop = costmap_levels(images)[:, rows, cols] == OBSTACLE
    inputs[f"raw {cfg.crop} x {cfg.crop} crop"] = crop.reshape(len(crop), -1).astype(np.float64)
    probes = {name: {side: linear_probe(x.astype(np.float64), gaps[:, j], cfg.threshold, cfg.ridge)
                     for j, side in enumerate(("behind", "ahead"))}
              for name, x in inputs.items()}
    result = {"config": {**cfg.__dict__, "output": str(cfg.output)}, "frames": len(images), "probes": probes,
              "film_input_weight": weights}
    cfg.output.parent.mkdir(parents=True, exist_ok=True)
    cfg.output.write_text(json.dumps(result, indent=2))
    print(f"Linear probes on {len(images)} starts ({', '.join(cfg.scenarios)}); gap below {cfg.threshold} m:\n")
    print("| input | behind: R^2 / accuracy / share below | ahead: R^2 / accuracy / share below |")
    print("|---|---|---|")
    for name, sides in probes.items():
        cells = [_cell(s) for s in sides.values()]
        print(f"| {name} | {cells[0]} | {cells[1]} |")
    print("\nMean |FiLM input weight| of the U-Net per conditioning part:\n")
    print("| " + " | ".join(weights) + " |")
    print("|" + "---|" * len(weights))
    print("| " + " | ".join(f"{w:.4f}" for w in weights.values()) + " |")
    print(f"\nJSON: {cfg.output}")
    return result


def main(argv: list[str]) -> int:
    run(draccus.parse(ProbeCostmapConfig, args=argv))
    return 0
