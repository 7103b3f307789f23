"""Start a changed LDP architecture from a trained checkpoint: copy every weight whose name and
shape match, keep the new layers at their initialisation, and write a folder that
`lerobot-train --policy.path=...` fine-tunes.

A change of the conditioning (e.g. use_motion_state: true) widens the U-Net's FiLM layers and
the null embedding: their trained columns are moved to the new layout and the new inputs'
columns start at zero, so the warm-started network computes exactly what the checkpoint did
until training gives the new inputs a weight. A wider costmap feature (costmap_feature_dim) works
the same way: the encoder's output layer keeps its trained rows, its new rows start at their
initialisation, and the U-Net's columns for them start at zero. Fewer observation steps
(n_obs_steps: 1 from the original's 2) add the dropped older steps' FiLM columns to those of the
oldest kept step: the warm-started network computes what the checkpoint did on a history padded
with copies of that frame, as LeRobot pads an episode's start (the null embedding is approximate).

    python -m ldp_hub.pretrained.warm_start --checkpoint=outputs/train/ldp/checkpoints/last/pretrained_model \\
        --output=outputs/train/ldp_grid_init --overrides='{small_cnn_pooling: grid}'

The processors (normalisation statistics) are copied; the EMA restarts its warm-up so that it
follows the new layers from the start.
"""

from __future__ import annotations

import dataclasses
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import draccus


@dataclass
class WarmStartConfig:
    checkpoint: Path
    output: Path
    overrides: dict = field(default_factory=dict)  # LdpConfig fields to change
    # fields to set when reading the checkpoint (e.g. small_cnn_pooling: spatial_softmax for a
    # checkpoint saved before that field existed)
    source_overrides: dict = field(default_factory=dict)


def warm_start(cfg: WarmStartConfig) -> dict:
    import torch
    from lerobot_policy_ldp import LdpConfig, LdpPolicy

    unknown = [k for k in {**cfg.overrides, **cfg.source_overrides} if not hasattr(LdpConfig, k)]
    if unknown:
        raise ValueError(f"LdpConfig has no field(s) {unknown}")
    source = LdpConfig.from_pretrained(cfg.checkpoint)
    for k, v in cfg.source_overrides.items():
        setattr(source, k, v)
    trained = LdpPolicy.from_pretrained(cfg.checkpoint, config=source)
    config = dataclasses.replace(trained.config, **cfg.overrides)
    torch.manual_seed(0)
    policy = LdpPolicy(config)
    old = trained.state_dict()
    new = policy.state_dict()
    copied = {k: v for k, v in old.items() if k in new and new[k].shape == v.shape and k != "ema_step"}
    copied.update(_remapped_conditioning(old, new, trained.model, policy.model, skip=copied))
    copied.update(_widened_encoder_output(old, new, skip=copied))
    for key in new:  # a checkpoint saved without EMA weights: the EMA starts from the weights
        twin = key.removeprefix("ema_") if key.startswith("ema_model.") else None
        if twin and key not in copied and twin in copied:
            copied[key] = copied[twin]
    policy.load_state_dict({**new, **copied})
    fresh = sorted(k for k in new if k not in copied and k != "ema_step")
    policy.save_pretrained(cfg.output)
    for f in cfg.checkpoint.iterdir():
        if f.name.startswith(("policy_preprocessor", "policy_postprocessor")):
            shutil.copy2(f, cfg.output / f.name)
    report = {"copied": len(copied), "fresh": fresh}
    print(f"warm start in {cfg.output}: {len(copied)} tensors copied, new: {fresh}")
    return report


def _remapped_conditioning(old: dict, new: dict, old_model, new_model, skip: dict) -> dict:
    """The null embedding and the FiLM input weights of `old`, remapped column by column to the
    conditioning layout of `new_model`. A new column takes the old column of the same name, and
    inputs the old model lacked start at zero. With fewer observation steps, new step s takes old
    step s + dropped, and the oldest kept step also the dropped steps' columns: the FiLM weights
    are summed, the null embedding averaged."""
    import torch

    old_layout, new_layout = old_model.conditioning_layout(), new_model.conditioning_layout()
    if old_layout == new_layout:
        return {}
    dropped = max(0, old_model.config.n_obs_steps - new_model.config.n_obs_steps)
    old_index = {name: i for i, name in enumerate(old_layout)}
    merge = torch.zeros(len(new_layout), len(old_layout))  # merge[new column, old column]
    for j, name in enumerate(new_layout):
        step, part = name.split("/", 1)
        s = int(step.removeprefix("step"))
        for source in range(dropped + 1) if s == 0 else [s + dropped]:
            if (i := old_index.get(f"step{source}/{part}")) is not None:
                merge[j, i] = 1.0
    n_old, n_new = len(old_layout), len(new_layout)
    out = {}
    for key, value in old.items():
        if key in skip or key not in new:
            continue
        if key.endswith("null_cond") and value.shape[-1] == n_old:
            out[key] = (merge @ value) / merge.sum(dim=1).clamp(min=1)
        elif key.endswith("cond_encoder.1.weight") and value.shape[-1] - n_old == new[key].shape[-1] - n_new:
            emb = value.shape[-1] - n_old  # the diffusion-step embedding comes first
            out[key] = torch.cat([value[:, :emb], value[:, emb:] @ merge.T], dim=-1)
    return out


def _widened_encoder_output(old: dict, new: dict, skip: dict) -> dict:
    """The costmap encoder's output layer grown to more features: the trained rows first, the
    new rows at their initialisation (the U-Net gives them zero weight, see above)."""
    out = {}
    for key in new:
        if key in skip or key not in old or not key.endswith(("costmap_encoder.out.weight", "costmap_encoder.out.bias")):
            continue
        value, grown = old[key], new[key].clone()
        if grown.shape[1:] != value.shape[1:] or grown.shape[0] < value.shape[0]:
            continue
        grown[: value.shape[0]] = value
        out[key] = grown
    return out


def main(argv: list[str] | None = None) -> int:
    warm_start(draccus.parse(WarmStartConfig, args=argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
