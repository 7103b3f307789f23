"""Turn a lerobot-train checkpoint into the shipped pretrained LDP (ldp_hub/pretrained/ldp).

    python -m ldp_hub.pretrained.package --checkpoint=outputs/train/ldp/checkpoints/last/pretrained_model \\
        --training_note=outputs/train/ldp/TRAINING.md --overrides='{n_action_steps: 2}'

Training checkpoints hold two weight sets (the trained one and its EMA, 2 x 18.5 MB for the
default size). The shipped folder keeps the EMA weights only (what sampling uses), with
use_ema=false, so it stays under 25 MB; processors (normalisation stats) are copied as they
are. The model card is the plugin's, followed by the training note (command, dataset, steps,
hardware, final loss) and the measured results.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import draccus

from . import PRETRAINED_LDP


@dataclass
class PackageConfig:
    checkpoint: Path
    output: Path = PRETRAINED_LDP
    training_note: Path | None = None  # Markdown appended to the model card
    results: Path | None = None  # Markdown (e.g. a benchmark table.md) appended as measured results
    # LdpConfig inference fields stored in the shipped config (e.g. {n_action_steps: 2}): the
    # setting the card's results were measured with, so lerobot-eval and from_pretrained get it
    overrides: dict = field(default_factory=dict)


INFERENCE_FIELDS = (
    "n_action_steps", "sampler", "num_inference_steps", "guidance_scale", "sample_scale", "ddim_eta",
    "num_candidates", "candidate_check_steps", "candidate_margin", "candidate_substeps",
    "candidate_choice",
)


def package(cfg: PackageConfig) -> Path:
    from lerobot_policy_ldp import LdpPolicy

    if not (cfg.checkpoint / "config.json").exists():
        raise FileNotFoundError(f"{cfg.checkpoint} is not a LeRobot checkpoint folder (no config.json)")
    not_inference = sorted(set(cfg.overrides) - set(INFERENCE_FIELDS))
    if not_inference:
        raise ValueError(f"overrides {not_inference} would change the trained network; allowed: {list(INFERENCE_FIELDS)}")
    trained = LdpPolicy.from_pretrained(cfg.checkpoint)
    config = trained.config
    config.use_ema = False
    config.pretrained_path = None  # the training run's local folder means nothing to a user
    for key, value in cfg.overrides.items():
        setattr(config, key, value)
    config.__post_init__()  # validates the new values (e.g. n_action_steps <= horizon - To + 1)
    shipped = LdpPolicy(config)
    shipped.model.load_state_dict(trained.sampling_model.state_dict())
    tmp = cfg.output.with_name(cfg.output.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    shipped.save_pretrained(tmp)
    for f in cfg.checkpoint.iterdir():
        if f.name.startswith(("policy_preprocessor", "policy_postprocessor")):
            shutil.copy2(f, tmp / f.name)
    # The card names the training dataset (from lerobot-train's train_config.json) for the Hub.
    card = str(shipped.generate_model_card(_dataset_repo_id(cfg.checkpoint), config.type, config.license, config.tags))
    for extra in (cfg.training_note, cfg.results):
        if extra is not None:
            card += "\n" + Path(extra).read_text()
    (tmp / "README.md").write_text(card)
    if cfg.output.exists():
        shutil.rmtree(cfg.output)
    tmp.rename(cfg.output)
    size = sum(f.stat().st_size for f in cfg.output.iterdir())
    if size > 25 * 2**20:
        raise RuntimeError(f"shipped checkpoint is {size / 2**20:.1f} MiB, over the 25 MiB budget")
    print(f"shipped {cfg.output} ({size / 2**20:.1f} MiB)")
    return cfg.output


def _dataset_repo_id(checkpoint: Path) -> str | None:
    train_config = checkpoint / "train_config.json"
    if not train_config.exists():
        return None
    return (json.loads(train_config.read_text()).get("dataset") or {}).get("repo_id")


def main(argv: list[str] | None = None) -> int:
    package(draccus.parse(PackageConfig, args=argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
