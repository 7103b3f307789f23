"""Start a changed LDP architecture from a trained checkpoint: copy every weight whose name and
shape match, keep the new layers at their initialisation, and write a folder that
`lerobot-train --policy.path=...` fine-tunes.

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
    policy.load_state_dict({**new, **copied})
    fresh = sorted(k for k in new if k not in copied and k != "ema_step")
    policy.save_pretrained(cfg.output)
    for f in cfg.checkpoint.iterdir():
        if f.name.startswith(("policy_preprocessor", "policy_postprocessor")):
            shutil.copy2(f, cfg.output / f.name)
    report = {"copied": len(copied), "fresh": fresh}
    print(f"warm start in {cfg.output}: {len(copied)} tensors copied, new: {fresh}")
    return report


def main(argv: list[str] | None = None) -> int:
    warm_start(draccus.parse(WarmStartConfig, args=argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
