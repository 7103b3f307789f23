"""Overfitting a small fixed batch: the denoising loss falls well below its start."""

from __future__ import annotations

import pytest
import torch

from test_policy_ldp import make_policy, train_batch


def _eval_loss(policy, batch, seed: int = 123, repeats: int = 8) -> float:
    """Mean loss over fixed draws of noise and timesteps (the same draws before and after training)."""
    policy.eval()
    torch.manual_seed(seed)
    with torch.no_grad():
        return float(sum(policy.forward(batch)[0] for _ in range(repeats)) / repeats)


@pytest.mark.slow
def test_loss_on_a_fixed_batch_falls_well_below_its_start():
    before = torch.get_num_threads()
    torch.set_num_threads(1)  # see test_policy_ldp._one_torch_thread
    try:
        _overfit()
    finally:
        torch.set_num_threads(before)


def _overfit():
    policy = make_policy(seed=0, cond_dropout_prob=0.0, guidance_scale=1.0)
    batch = train_batch(8, seed=1)
    start = _eval_loss(policy, batch)
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=1e-3, betas=(0.95, 0.999), weight_decay=1e-6)
    torch.manual_seed(0)
    for _ in range(200):
        policy.train()
        loss, _ = policy.forward(batch)
        loss.backward()
        opt.step()
        opt.zero_grad()
        policy.update()
    end = _eval_loss(policy, batch)
    assert start > 0.5, start  # an untrained epsilon predictor is about as far off as the noise itself
    assert end < 0.3 * start, (start, end)
