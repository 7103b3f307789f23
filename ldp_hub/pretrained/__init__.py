"""The pretrained LDP shipped inside the package (see ldp/README.md, its model card).

    from lerobot_policy_ldp import LdpPolicy
    policy = LdpPolicy.from_pretrained(PRETRAINED_LDP)   # or HUB_ID when online
"""

from pathlib import Path

PRETRAINED_LDP = Path(__file__).resolve().parent / "ldp"
HUB_ID = "ldp-hub/ldp-nav"
# The fast sampler setting of the benchmark (DDIM, few steps, guided). The shipped config
# plans anew at every step (n_action_steps=1), with either sampler.
FAST_SAMPLER = {"sampler": "DDIM", "num_inference_steps": 5}
# Candidate plans, a departure from the paper and off in the shipped config: the setting chosen on
# train-split seeds (docs/results.md, Candidate plans).
CANDIDATE_PLANS = {"num_candidates": 16, "sample_scale": 2.0, "candidate_choice": "progress"}


def pretrained_spec(fast: bool = True, candidates: bool = False) -> str:
    """A benchmark policy spec for the shipped checkpoint, with the fast sampler or DDPM-100, and
    with or without candidate plans."""
    overrides = dict(FAST_SAMPLER if fast else {"sampler": "DDPM", "num_inference_steps": 100})
    if candidates:
        overrides.update(CANDIDATE_PLANS)
    return f"{PRETRAINED_LDP}@" + overrides_text(overrides)


def overrides_text(overrides: dict) -> str:
    """Config overrides as a benchmark spec writes them after its "@": key=value;key=value."""
    return ";".join(f"{k}={v}" for k, v in overrides.items())
