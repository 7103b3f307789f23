"""Pre/post-processors of LDP (resolved by lerobot's factory as `make_ldp_pre_post_processors`).

Pre: rename -> add batch dim -> device -> normalise (costmap IDENTITY, goal/path/action min-max
to [-1, 1], from config.normalization_mapping). Post: unnormalise the action -> cpu.
"""

from __future__ import annotations

from typing import Any

import torch

from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from .configuration_ldp import LdpConfig


def make_ldp_pre_post_processors(
    config: LdpConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    return make_default_pre_post_processors(config, dataset_stats)
