"""Unit tests of the LDP policy plugin (config, shapes, alignment, guidance, samplers, I/O)."""

from __future__ import annotations

import json
import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # tests never reach the network

import pytest
import torch

from lerobot.configs import NormalizationMode
from lerobot_policy_ldp import LdpConfig
from lerobot_policy_ldp.modeling_ldp import LdpPolicy
from policy_fixtures import COSTMAP_KEY, PATH_KEY, STATE_KEY, policy_features_for_env

@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """These models are tiny: one thread is as fast, and on a shared 2-core machine two OpenMP
    threads per process can stall for seconds when the cores are oversubscribed."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


TINY = dict(unet_size="custom", down_dims=(32, 64, 128), diffusion_step_embed_dim=32, small_cnn_channels=(8, 16, 16))


def make_config(**overrides) -> LdpConfig:
    inputs, outputs = policy_features_for_env()
    kw = dict(device="cpu", input_features=inputs, output_features=outputs, push_to_hub=False, **TINY)
    kw.update(overrides)
    return LdpConfig(**kw)


def make_policy(seed: int = 0, **overrides) -> LdpPolicy:
    torch.manual_seed(seed)
    return LdpPolicy(make_config(**overrides)).eval()


def obs_batch(b: int = 2, with_time: bool = True, seed: int = 0, n_obs: int = 2) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    lead = (b, n_obs) if with_time else (b,)
    levels = torch.tensor([0.0, 100 / 255, 200 / 255, 1.0])
    costmap = levels[torch.randint(0, 4, (*lead, 1, 84, 84), generator=g)].expand(*lead, 3, 84, 84).clone()
    return {
        COSTMAP_KEY: costmap,
        STATE_KEY: torch.rand(*lead, 5, generator=g) * 2 - 1,
        PATH_KEY: torch.rand(*lead, 8, generator=g) * 2 - 1,
    }


def train_batch(b: int = 4, seed: int = 0) -> dict[str, torch.Tensor]:
    batch = obs_batch(b, seed=seed)
    g = torch.Generator().manual_seed(seed + 100)
    batch["action"] = torch.rand(b, 8, 2, generator=g) * 2 - 1
    batch["action_is_pad"] = torch.zeros(b, 8, dtype=torch.bool)
    return batch


# ---------------------------------------------------------------- config
def test_config_defaults_follow_the_original():
    c = make_config(unet_size="small", down_dims=None, diffusion_step_embed_dim=128, small_cnn_channels=(16, 32, 32))
    assert (c.n_obs_steps, c.horizon, c.n_action_steps) == (2, 8, 4)
    assert (c.num_train_timesteps, c.beta_schedule, c.clip_sample, c.prediction_type) == (
        100, "squaredcos_cap_v2", True, "epsilon"
    )
    assert c.down_dims == (64, 128, 256)
    assert make_config(unet_size="original", down_dims=None).down_dims == (256, 512, 1024)
    opt, sched = c.get_optimizer_preset(), c.get_scheduler_preset()
    assert (opt.type, opt.lr, tuple(opt.betas), opt.weight_decay) == ("adamw", 1e-4, (0.95, 0.999), 1e-6)
    assert (sched.name, sched.num_warmup_steps) == ("cosine", 500)
    assert c.normalization_mapping["VISUAL"] is NormalizationMode.IDENTITY
    assert all(c.normalization_mapping[k] is NormalizationMode.MIN_MAX for k in ("STATE", "ENV", "ACTION"))
    assert c.observation_delta_indices == [-1, 0]
    assert c.action_delta_indices == list(range(-1, 7))
    assert c.inference_steps == 100 and c.use_ema


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"guidance_scale": -0.5}, "guidance_scale (omega)=-0.5 must be >= 0"),
        ({"sample_scale": 0.0}, "sample_scale (beta)=0.0 must be > 0"),
        ({"sample_scale": -1.0}, "sample_scale (beta)=-1.0 must be > 0"),
        ({"sampler": "Euler"}, "sampler='Euler' is not one of ['DDPM', 'DDIM']"),
        ({"num_inference_steps": 0}, "num_inference_steps=0 must be in [1, num_train_timesteps=100]"),
        ({"n_action_steps": 8}, "n_action_steps=8 must be <= horizon - n_obs_steps + 1 = 7"),
        ({"horizon": 6}, "horizon=6 must be a multiple of 2**(len(down_dims)-1) = 4"),
        ({"cond_dropout_prob": 1.0}, "cond_dropout_prob=1.0 must be in [0, 1)"),
        ({"costmap_encoder": "vit"}, "costmap_encoder='vit' is not one of"),
        ({"use_costmap": False, "use_goal": False, "use_global_path": False}, "at least one condition"),
        ({"near_field_crop": -2}, "near_field_crop=-2 must be >= 0 (0: off)"),
        ({"near_field_crop": 24, "use_costmap": False}, "near_field_crop=24 needs use_costmap=true"),
    ],
)
def test_config_refuses_bad_values(overrides, message):
    with pytest.raises(ValueError) as err:
        make_config(**overrides)
    assert message in str(err.value)


def test_config_unet_size_contradiction_is_refused():
    with pytest.raises(ValueError, match=r"contradicts unet_size='small'"):
        make_config(unet_size="small", down_dims=(32, 64, 128))
    with pytest.raises(ValueError, match="unet_size='custom' needs down_dims"):
        make_config(unet_size="custom", down_dims=None)


def test_validate_features_names_missing_key():
    inputs, outputs = policy_features_for_env()
    del inputs[PATH_KEY]
    cfg = LdpConfig(device="cpu", input_features=inputs, output_features=outputs, **TINY)
    with pytest.raises(ValueError, match=r"observation.environment_state"):
        LdpPolicy(cfg)
    # the w/o GP ablation does not need the path at all
    LdpPolicy(LdpConfig(device="cpu", input_features=inputs, output_features=outputs, use_global_path=False, **TINY))


# ---------------------------------------------------------------- shapes and bad input
def test_forward_and_chunk_shapes():
    policy = make_policy(sampler="DDIM", num_inference_steps=5)
    policy.train()
    loss, _ = policy.forward(train_batch())
    assert loss.ndim == 0 and torch.isfinite(loss)
    per_sample, _ = policy.forward(train_batch(), reduction="none")
    assert per_sample.shape == (4,)
    policy.eval()
    chunk = policy.predict_action_chunk(obs_batch(3), generator=torch.Generator().manual_seed(0))
    assert chunk.shape == (3, 4, 2)
    action = policy.select_action(obs_batch(3, with_time=False))
    assert action.shape == (3, 2)


def test_missing_key_raises_naming_key_and_shape():
    policy = make_policy()
    batch = train_batch()
    del batch[STATE_KEY]
    with pytest.raises(KeyError, match=r"missing 'observation.state' \(expected shape \(B, 2, 5\)\)"):
        policy.forward(batch)
    obs = obs_batch(1, with_time=False)
    del obs[COSTMAP_KEY]
    with pytest.raises(KeyError, match=r"'observation.images.costmap' \(expected shape \(B, 3, 84, 84\)\)"):
        policy.select_action(obs)


def test_wrong_shape_raises_naming_key_and_shape():
    policy = make_policy()
    batch = train_batch()
    batch[PATH_KEY] = batch[PATH_KEY][..., :6]
    with pytest.raises(ValueError, match=r"batch\['observation.environment_state'\] has shape \(4, 2, 6\), expected \(B, 2, 8\)"):
        policy.forward(batch)
    batch = train_batch()
    batch["action"] = batch["action"][:, :5]
    with pytest.raises(ValueError, match=r"batch\['action'\] has shape \(4, 5, 2\), expected \(B, 8, 2\)"):
        policy.forward(batch)
    obs = obs_batch(2, with_time=False)
    obs[STATE_KEY] = obs[STATE_KEY][:1]
    with pytest.raises(ValueError, match=r"observation.state'\] has shape \(1, 5\), expected \(B, 5\) with B = 2"):
        policy.select_action(obs)


# ---------------------------------------------------------------- action alignment and queues
def test_select_action_alignment_and_replanning():
    """Executes plan[To-1 : To-1+Ta] in order, then replans; the first observation fills the queue."""
    policy = make_policy()
    plans, conds = [], []

    def fake_sample(global_cond, noise=None, generator=None, **kw):
        k = len(plans)
        plan = torch.arange(8, dtype=torch.float32).view(1, 8, 1).expand(global_cond.shape[0], 8, 2) + 100 * k
        plans.append(plan)
        conds.append(global_cond.clone())
        return plan

    policy.sampling_model.conditional_sample = fake_sample
    first = obs_batch(1, with_time=False, seed=1)
    got = [policy.select_action(first if i == 0 else obs_batch(1, with_time=False, seed=1 + i))[0, 0].item() for i in range(9)]
    # To = 2 -> index 1 is the current step; Ta = 4 -> indices 1..4; replans at calls 0, 4, 8
    assert got == [1, 2, 3, 4, 101, 102, 103, 104, 201]
    assert len(plans) == 3
    # first plan: the single observation copied To times -> both per-step halves identical
    half = policy.sampling_model.cond_dim_per_step
    assert torch.equal(conds[0][:, :half], conds[0][:, half:])
    assert not torch.equal(conds[1][:, :half], conds[1][:, half:])
    policy.reset()
    assert all(len(q) == 0 for q in policy._queues.values())


# ---------------------------------------------------------------- guidance
def test_guidance_omega_one_is_conditional_and_zero_unconditional():
    torch.manual_seed(0)
    policy = make_policy(guidance_scale=1.0)
    m = policy.sampling_model
    with torch.no_grad():
        m.null_cond.normal_()  # a trained-looking null embedding, different from any condition
        cond = m.global_conditioning(obs_batch(3))
        x, t = torch.randn(3, 8, 2), torch.tensor([5, 50, 99])
        eps_c = m.unet(x, t, global_cond=cond)
        eps_u = m.unet(x, t, global_cond=m.null_conditioning(3))
        assert not torch.allclose(eps_c, eps_u)
        assert torch.equal(m.guided_eps(x, t, cond, omega=1.0), eps_c)
        assert torch.equal(m.guided_eps(x, t, cond, omega=0.0), eps_u)
        # the batched two-branch formula agrees with both (up to float rounding of the batch)
        torch.testing.assert_close(m.two_branch_eps(x, t, cond, 1.0), eps_c, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(m.two_branch_eps(x, t, cond, 0.0), eps_u, atol=1e-5, rtol=1e-5)
        omega = 2.5
        torch.testing.assert_close(
            m.guided_eps(x, t, cond, omega=omega), eps_u + omega * (eps_c - eps_u), atol=1e-5, rtol=1e-5
        )


def test_guidance_runs_both_branches_in_one_unet_call():
    policy = make_policy(guidance_scale=2.0, sampler="DDIM", num_inference_steps=3)
    m = policy.sampling_model
    calls = []
    m.unet.register_forward_hook(lambda mod, args, out: calls.append(args[0].shape[0]))
    policy.predict_action_chunk(obs_batch(2), generator=torch.Generator().manual_seed(0))
    assert calls == [4, 4, 4]  # 3 steps, each one call on the 2B batch


def test_condition_dropout_uses_null_embedding_in_training():
    policy = make_policy(cond_dropout_prob=0.5)
    policy.train()
    captured = {}
    orig = policy.model.unet.forward

    def spy(x, t, global_cond=None):
        captured["cond"] = global_cond
        return orig(x, t, global_cond=global_cond)

    policy.model.unet.forward = spy
    torch.manual_seed(3)
    loss, _ = policy.forward(train_batch(64))
    null = policy.model.null_cond.detach()
    is_null = (captured["cond"] == null).all(dim=1)
    assert 10 < int(is_null.sum()) < 54  # about half of 64
    loss.backward()
    assert policy.model.null_cond.grad is not None and policy.model.null_cond.grad.abs().sum() > 0


# ---------------------------------------------------------------- samplers and beta
@pytest.mark.parametrize("sampler, steps", [("DDPM", 100), ("DDPM", 10), ("DDIM", 10), ("DDIM", 1)])
def test_samplers_give_finite_actions_within_limits(sampler, steps, tmp_path):
    from lerobot.policies.factory import make_pre_post_processors

    policy = make_policy(sampler=sampler, num_inference_steps=steps, guidance_scale=1.5)
    stats = {
        STATE_KEY: {"min": torch.full((5,), -3.0), "max": torch.full((5,), 3.0)},
        PATH_KEY: {"min": torch.full((8,), -6.0), "max": torch.full((8,), 6.0)},
        "action": {"min": torch.tensor([-0.6, -0.785]), "max": torch.tensor([0.6, 0.785])},
    }
    pre, post = make_pre_post_processors(policy.config, dataset_stats=stats)
    obs = obs_batch(5, with_time=False)
    torch.manual_seed(0)
    action = post(policy.select_action(pre(obs)))
    assert action.shape == (5, 2) and torch.isfinite(action).all()
    assert (action[:, 0].abs() <= 0.6 + 1e-6).all() and (action[:, 1].abs() <= 0.785 + 1e-6).all()


def test_ddpm_step_matches_diffusers_at_beta_one():
    """The written-out DDPM step (needed to scale its noise by sqrt(beta)) equals diffusers' step."""
    policy = make_policy(sampler="DDPM", num_inference_steps=20)
    m = policy.sampling_model
    s = m.sample_scheduler
    s.set_timesteps(20)
    x, eps = torch.randn(3, 8, 2), torch.randn(3, 8, 2)
    for t in (int(s.timesteps[0]), int(s.timesteps[10]), int(s.timesteps[-1])):
        ref = s.step(eps, t, x, generator=torch.Generator().manual_seed(7)).prev_sample
        ours = m._ddpm_step(eps, t, x, 1.0, torch.Generator().manual_seed(7))
        torch.testing.assert_close(ours, ref, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("sampler", ["DDPM", "DDIM"])
def test_tiny_beta_makes_sampling_deterministic(sampler):
    policy = make_policy(sampler=sampler, num_inference_steps=10, sample_scale=1e-16, ddim_eta=1.0)
    obs = obs_batch(2)
    a = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(0))
    b = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(12345))
    torch.testing.assert_close(a, b, atol=1e-4, rtol=0)
    # with beta = 1 the seed matters, and the same seed reproduces exactly
    policy.config.sample_scale = 1.0
    c = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(0))
    d = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(12345))
    e = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(0))
    assert not torch.allclose(c, d, atol=1e-3)
    assert torch.equal(c, e)


@pytest.mark.parametrize("overrides", [dict(sampler="DDPM", num_inference_steps=10),
                                       dict(sampler="DDIM", num_inference_steps=3, ddim_eta=1.0),
                                       dict(sampler="DDIM", num_inference_steps=2, num_candidates=4)])
def test_one_generator_per_env_makes_a_plan_independent_of_its_batch(overrides):
    """With a generator per row (the benchmark's per-episode noise), an env's plan is the same
    whether it plans alone or beside other envs; its candidates too."""
    policy = make_policy(n_action_steps=2, **overrides)
    obs = obs_batch(3)
    if overrides.get("num_candidates"):
        obs[COSTMAP_KEY][0] = 1.0  # env 0 in free space; envs 1 and 2 see clutter and draw extra candidates
    together = policy.predict_action_chunk(obs, generator=[torch.Generator().manual_seed(s) for s in (5, 6, 7)])
    alone = policy.predict_action_chunk({k: v[2:] for k, v in obs.items()}, generator=[torch.Generator().manual_seed(7)])
    torch.testing.assert_close(together[2:], alone, atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match="2 generators for a batch of 3"):
        policy.predict_action_chunk(obs, generator=[torch.Generator(), torch.Generator()])


# ---------------------------------------------------------------- w/o GP
def test_without_global_path_removes_path_from_conditioning():
    with_gp = make_policy()
    without = make_policy(use_global_path=False)
    m1, m0 = with_gp.sampling_model, without.sampling_model
    assert m1.global_cond_dim - m0.global_cond_dim == 2 * 8  # To * path dims
    obs = obs_batch(2)
    changed = dict(obs, **{PATH_KEY: obs[PATH_KEY] + 1.0})
    with torch.no_grad():
        assert torch.equal(m0.global_conditioning(obs), m0.global_conditioning(changed))
        assert not torch.equal(m1.global_conditioning(obs), m1.global_conditioning(changed))
    no_path = {k: v for k, v in obs.items() if k != PATH_KEY}
    a = without.predict_action_chunk(no_path, generator=torch.Generator().manual_seed(0))
    assert a.shape == (2, 4, 2)
    assert PATH_KEY not in without._queues


# ---------------------------------------------------------------- EMA
def test_ema_update_tracks_the_trained_weights():
    policy = make_policy()
    p_model, p_ema = policy.model.null_cond, policy.ema_model.null_cond
    with torch.no_grad():
        p_model.fill_(1.0)
    policy.update()  # first update copies (decay 0)
    assert torch.equal(p_ema, p_model)
    with torch.no_grad():
        p_model.fill_(2.0)
    for _ in range(5):
        policy.update()
    assert 1.0 < float(p_ema[0]) < 2.0
    assert int(policy.ema_step) == 6
    assert policy.ema_decay(1) == 0.0 and 0 < policy.ema_decay(100) < policy.ema_decay(10000) <= 0.9999
    # sampling uses the EMA weights, training the live ones
    assert policy.sampling_model is policy.ema_model
    assert all(not p.requires_grad for p in policy.ema_model.parameters())
    assert {id(p) for p in policy.get_optim_params()} == {id(p) for p in policy.model.parameters()}


# ---------------------------------------------------------------- save / load / hub
def test_save_load_round_trip_gives_same_actions(tmp_path):
    policy = make_policy(sampler="DDIM", num_inference_steps=5)
    policy.train()
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=1e-3)
    for _ in range(3):
        loss, _ = policy.forward(train_batch())
        loss.backward()
        opt.step()
        opt.zero_grad()
        policy.update()
    policy.eval()
    policy.save_pretrained(tmp_path / "ckpt")
    cfg = json.loads((tmp_path / "ckpt" / "config.json").read_text())
    assert cfg["type"] == "ldp" and cfg["down_dims"] == [32, 64, 128]
    loaded = LdpPolicy.from_pretrained(tmp_path / "ckpt")
    assert isinstance(loaded, LdpPolicy) and not loaded.training
    for (k, v), (k2, v2) in zip(policy.state_dict().items(), loaded.state_dict().items(), strict=True):
        assert k == k2 and torch.equal(v, v2), k
    obs = obs_batch(2, with_time=False)
    torch.manual_seed(42)
    a = [policy.select_action(obs) for _ in range(5)]
    torch.manual_seed(42)
    b = [loaded.select_action(obs) for _ in range(5)]
    for x, y in zip(a, b, strict=True):
        assert torch.equal(x, y)
    # inference settings can be overridden at load time, independent of training
    fast = LdpPolicy.from_pretrained(tmp_path / "ckpt", cli_overrides=["--sampler=DDPM", "--num_inference_steps=2"])
    assert fast.config.sampler == "DDPM" and fast.config.inference_steps == 2


def test_push_to_hub_writes_config_weights_processors_and_card(tmp_path, monkeypatch):
    """Everything up to the network request: the folder that would be uploaded, and the card."""
    import lerobot.policies.pretrained as pretrained_mod
    import lerobot.utils.hub as hub_mod
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.policies.factory import make_pre_post_processors

    uploads: list[dict] = []

    class FakeApi:
        def __init__(self, *a, **k):
            pass

        def create_repo(self, repo_id, **kw):
            return type("R", (), {"repo_id": repo_id})()

        def upload_folder(self, repo_id, folder_path, **kw):
            files = {
                os.path.relpath(os.path.join(d, f), folder_path): open(os.path.join(d, f), "rb").read()
                for d, _, fs in os.walk(folder_path)
                for f in fs
            }
            uploads.append({"repo_id": repo_id, "files": files})
            url = type("U", (), {"url": f"https://huggingface.co/{repo_id}"})()
            return type("C", (), {"repo_url": url})()

    monkeypatch.setattr(pretrained_mod, "HfApi", FakeApi)
    monkeypatch.setattr(hub_mod, "HfApi", FakeApi)
    policy = make_policy(repo_id="someone/ldp_test", push_to_hub=True, use_global_path=False)
    cfg = TrainPipelineConfig(dataset=DatasetConfig(repo_id="someone/ldp_nav"), policy=policy.config, steps=123, batch_size=16)
    policy.push_model_to_hub(cfg)
    pre, post = make_pre_post_processors(policy.config, dataset_stats=None)
    pre.push_to_hub("someone/ldp_test")
    post.push_to_hub("someone/ldp_test")
    files = {name for u in uploads for name in u["files"]}
    assert {"config.json", "model.safetensors", "README.md", "train_config.json"} <= files
    assert any(f.startswith("policy_preprocessor") for f in files) and any(f.startswith("policy_postprocessor") for f in files)
    card = uploads[0]["files"]["README.md"].decode()
    assert "LDP: local diffusion planner" in card and "classifier-free guidance" in card
    assert "someone/ldp_nav" in card and "123 / 16" in card and "(w/o GP ablation)" in card
    assert "cosine with 500 warm-up steps" in card and "lerobot-eval --policy.path=someone/ldp_test" in card
    assert "library_name: lerobot" in card and "- ldp" in card
    assert "| candidate plans | off: the one sample is executed, as in the paper" in card
    assert json.loads(uploads[0]["files"]["config.json"])["type"] == "ldp"
    # the plain HubMixin route (policy.push_to_hub) carries a card too
    uploads.clear()
    policy.push_to_hub("someone/ldp_plain")
    assert {"config.json", "model.safetensors", "README.md"} <= set(uploads[0]["files"])
    assert "LDP: local diffusion planner" in uploads[0]["files"]["README.md"].decode()


def test_policy_is_found_by_lerobot_factory():
    from lerobot.policies.factory import get_policy_class, make_policy_config

    assert get_policy_class("ldp") is LdpPolicy
    cfg = make_policy_config("ldp", device="cpu")
    assert isinstance(cfg, LdpConfig)


def test_resnet18_encoder_option_builds_and_runs():
    policy = make_policy(costmap_encoder="resnet18")
    assert any(isinstance(m, torch.nn.GroupNorm) for m in policy.model.costmap_encoder.modules())
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in policy.model.costmap_encoder.modules())
    chunk = policy.predict_action_chunk(obs_batch(1), generator=torch.Generator().manual_seed(0))
    assert chunk.shape == (1, 4, 2) and torch.isfinite(chunk).all()


def test_gemm_conv1d_matches_torch_conv1d():
    from lerobot_policy_ldp.modeling_ldp import GemmConv1d

    torch.manual_seed(0)
    for k, stride, pad, length in [(5, 1, 2, 8), (3, 2, 1, 8), (1, 1, 0, 4), (5, 1, 2, 2)]:
        ref = torch.nn.Conv1d(16, 24, k, stride, pad).eval()
        fast = GemmConv1d(16, 24, k, stride, pad).eval()
        fast.load_state_dict(ref.state_dict())
        x = torch.randn(3, 16, length)
        with torch.no_grad():
            torch.testing.assert_close(fast(x), ref(x), atol=1e-5, rtol=1e-5)
    # the policy's U-Net gives the same prediction with and without it
    a, b = make_policy(seed=1, cpu_gemm_conv=True), make_policy(seed=1, cpu_gemm_conv=False)
    assert any(isinstance(m, GemmConv1d) for m in a.sampling_model.unet.modules())
    assert not any(isinstance(m, GemmConv1d) for m in b.sampling_model.unet.modules())
    x, t, c = torch.randn(2, 8, 2), torch.tensor([3, 70]), torch.randn(2, a.sampling_model.global_cond_dim)
    with torch.no_grad():
        torch.testing.assert_close(
            a.sampling_model.unet(x, t, global_cond=c), b.sampling_model.unet(x, t, global_cond=c), atol=1e-5, rtol=1e-5
        )


def test_checkpoint_without_ema_loads_into_an_ema_policy(tmp_path):
    plain = make_policy(seed=3, use_ema=False)
    plain.save_pretrained(tmp_path / "no_ema")
    loaded = LdpPolicy.from_pretrained(tmp_path / "no_ema", cli_overrides=["--use_ema=true"])
    assert loaded.ema_model is not None
    for (k, v), (_, w) in zip(plain.model.state_dict().items(), loaded.ema_model.state_dict().items(), strict=True):
        assert torch.equal(v, w), k


def test_config_error_is_logged_for_the_cli(caplog):
    """lerobot's draccus parser hides a ValueError's text: the config logs it before raising."""
    import draccus

    with caplog.at_level("ERROR", logger="lerobot_policy_ldp.configuration_ldp"):
        with pytest.raises(Exception):
            draccus.parse(LdpConfig, args=["--device=cpu", "--guidance_scale=-1"])
    assert "guidance_scale (omega)=-1.0 must be >= 0" in caplog.text


def test_compile_model_keeps_the_state_dict_and_training_path():
    """compile_model only wraps at inference (compilation itself is exercised by the benchmark)."""
    policy = make_policy(compile_model=True)
    keys = set(policy.state_dict())
    policy.train()
    assert policy.model.denoiser() is policy.model.unet  # training never compiles
    loss, _ = policy.forward(train_batch())
    assert torch.isfinite(loss)
    assert set(policy.state_dict()) == keys and not any("_orig_mod" in k for k in keys)


@pytest.mark.parametrize("pooling", ["grid", "spatial_softmax"])
def test_small_cnn_pooling_options(pooling):
    """Both poolings give a (B, feature_dim) costmap feature; the grid one has the layout
    (channels x grid x grid) in front of its linear layer."""
    policy = make_policy(small_cnn_pooling=pooling)
    enc = policy.model.costmap_encoder
    x = torch.rand(3, 3, 84, 84)
    assert enc(x).shape == (3, policy.config.costmap_feature_dim)
    if pooling == "grid":
        assert enc.out.in_features == policy.config.small_cnn_channels[-1] * policy.config.small_cnn_grid**2


def test_near_field_feature_sees_only_the_central_crop():
    """near_field_crop: the extra feature changes with a pixel inside the central crop and not
    with one outside it; the conditioning grows by near_field_dim per observation step."""
    base, near = make_policy(), make_policy(near_field_crop=12, near_field_dim=8)
    assert near.model.global_cond_dim == base.model.global_cond_dim + 2 * 8
    enc = near.model.near_field_encoder
    x = torch.ones(1, 3, 84, 84)
    inside, outside = x.clone(), x.clone()
    inside[..., 40, 45] = 0.0  # an obstacle pixel beside the footprint
    outside[..., 10, 10] = 0.0  # one 4 m ahead and to the left
    with torch.no_grad():
        assert not torch.equal(enc(inside), enc(x))
        assert torch.equal(enc(outside), enc(x))
    with pytest.raises(ValueError, match="near_field_crop=90 is larger than the costmap 84 x 84"):
        make_policy(near_field_crop=90)


def test_warm_start_copies_matching_weights(tmp_path):
    from ldp_hub.pretrained.warm_start import WarmStartConfig, warm_start

    old = make_policy(small_cnn_pooling="spatial_softmax")
    old.save_pretrained(tmp_path / "old")
    report = warm_start(WarmStartConfig(checkpoint=tmp_path / "old", output=tmp_path / "new",
                                        overrides={"small_cnn_pooling": "grid"},
                                        source_overrides={"small_cnn_pooling": "spatial_softmax"}))
    assert report["fresh"] == [k for k in report["fresh"] if k.endswith("costmap_encoder.out.weight")]
    new = LdpPolicy.from_pretrained(tmp_path / "new")
    assert new.config.small_cnn_pooling == "grid"
    assert torch.equal(new.model.unet.state_dict()["final_conv.1.weight"], old.model.unet.state_dict()["final_conv.1.weight"])


def assert_same_noise_prediction(old: LdpPolicy, old_batch: dict, new: LdpPolicy, new_batch: dict) -> None:
    """The two U-Nets predict the same noise on the same noisy plans, each conditioned on its batch."""
    x, t = torch.randn(3, 8, 2), torch.tensor([3, 50, 99])
    with torch.no_grad():
        for model in (old.model, new.model):
            model.eval()
        want = old.model.unet(x, t, global_cond=old.model.global_conditioning(old_batch))
        got = new.model.unet(x, t, global_cond=new.model.global_conditioning(new_batch))
    torch.testing.assert_close(got, want)


@pytest.mark.parametrize(
    ("overrides", "added_columns", "new_column"),
    [
        ({"use_motion_state": True}, 4, "step1/motion1"),
        ({"costmap_feature_dim": 40}, 48, "step1/costmap39"),
        ({"near_field_crop": 12, "near_field_dim": 8}, 16, "step1/nearfield7"),
    ],
)
def test_warm_start_to_a_wider_conditioning_keeps_the_trained_function(tmp_path, overrides, added_columns, new_column):
    """Adding (speed, steering) to the conditioning, or widening the costmap feature: the
    warm-started U-Net predicts exactly what the checkpoint predicted, whatever the new
    inputs, until training weights them."""
    from ldp_hub.pretrained.warm_start import WarmStartConfig, warm_start

    old = make_policy()
    old.save_pretrained(tmp_path / "old")
    report = warm_start(WarmStartConfig(checkpoint=tmp_path / "old", output=tmp_path / "new", overrides=overrides))
    assert all(".near_field_encoder." in k for k in report["fresh"]) and (bool(report["fresh"]) == ("near_field_crop" in overrides))
    new = LdpPolicy.from_pretrained(tmp_path / "new")
    assert all(getattr(new.config, k) == v for k, v in overrides.items())
    assert new.model.global_cond_dim == old.model.global_cond_dim + added_columns
    assert new_column in new.model.conditioning_layout()
    if "costmap_feature_dim" in overrides:  # the new features are not zero: only their weights are
        assert new.model.costmap_encoder.out.weight[old.config.costmap_feature_dim :].abs().sum() > 0
    batch = obs_batch(b=3, seed=1)
    assert_same_noise_prediction(old, batch, new, batch)
    with torch.no_grad():
        x, t = torch.randn(3, 8, 2), torch.tensor([3, 50, 99])
        null_got = new.model.unet(x, t, global_cond=new.model.null_conditioning(3))
        null_want = old.model.unet(x, t, global_cond=old.model.null_conditioning(3))
        torch.testing.assert_close(null_got, null_want)


def test_warm_start_to_one_observation_step_computes_the_checkpoint_on_a_repeated_frame(tmp_path):
    """n_obs_steps 2 -> 1: the new U-Net on the current frame predicts what the old one predicted
    on that frame given twice (LeRobot's padding at an episode's start)."""
    from ldp_hub.pretrained.warm_start import WarmStartConfig, warm_start

    old = make_policy()
    old.save_pretrained(tmp_path / "old")
    report = warm_start(WarmStartConfig(checkpoint=tmp_path / "old", output=tmp_path / "new", overrides={"n_obs_steps": 1}))
    assert report["fresh"] == []
    new = LdpPolicy.from_pretrained(tmp_path / "new")
    assert new.config.n_obs_steps == 1 and new.model.global_cond_dim * 2 == old.model.global_cond_dim
    current = {k: v[:, -1:] for k, v in obs_batch(b=3, seed=2).items()}
    repeated = {k: v.repeat_interleave(2, dim=1) for k, v in current.items()}
    assert_same_noise_prediction(old, repeated, new, current)
    null = old.model.null_cond.detach().view(2, -1).mean(dim=0)
    torch.testing.assert_close(new.model.null_cond.detach(), null)


def test_conditioning_weights_see_the_zero_columns_of_a_warm_start(tmp_path):
    """A warm-started near field: its FiLM columns start at zero, the trained parts keep theirs."""
    from ldp_hub.pretrained.warm_start import WarmStartConfig, warm_start
    from ldp_hub.probe_costmap import conditioning_weights, load_sampling_model

    make_policy().save_pretrained(tmp_path / "old")
    warm_start(WarmStartConfig(checkpoint=tmp_path / "old", output=tmp_path / "new",
                               overrides={"near_field_crop": 12, "near_field_dim": 8}))
    weights = conditioning_weights(load_sampling_model(str(tmp_path / "new")))
    assert weights["nearfield"] == 0.0
    assert all(weights[part] > 0 for part in ("costmap", "goal", "path"))


def test_package_ships_ema_weights_and_inference_overrides(tmp_path):
    """The shipped folder: the EMA weights as the model (use_ema off), the processors, and the
    inference settings the card was measured with; network-changing overrides are refused."""
    from ldp_hub.pretrained.package import PackageConfig, package

    trained = make_policy(use_ema=True)
    with torch.no_grad():
        for p in trained.ema_model.parameters():
            p.add_(0.5)
    trained.save_pretrained(tmp_path / "ckpt")
    (tmp_path / "ckpt" / "train_config.json").write_text(json.dumps({"dataset": {"repo_id": "ldp-hub/ldp_nav"}}))
    (tmp_path / "note.md").write_text("## How this checkpoint was trained\nlerobot-train ...\n")
    out = package(PackageConfig(checkpoint=tmp_path / "ckpt", output=tmp_path / "shipped",
                                training_note=tmp_path / "note.md", overrides={"n_action_steps": 2}))
    shipped = LdpPolicy.from_pretrained(out)
    assert shipped.config.n_action_steps == 2 and not shipped.config.use_ema
    for name, p in shipped.model.named_parameters():
        assert torch.equal(p, dict(trained.ema_model.named_parameters())[name])
    card = (out / "README.md").read_text()
    assert "How this checkpoint was trained" in card
    assert "datasets: ldp-hub/ldp_nav" in card and "Dataset: ldp-hub/ldp_nav." in card  # Hub metadata and prose
    assert json.loads((out / "config.json").read_text())["pretrained_path"] is None
    with pytest.raises(ValueError, match="would change the trained network"):
        package(PackageConfig(checkpoint=tmp_path / "ckpt", output=tmp_path / "x", overrides={"horizon": 16}))
    with pytest.raises(ValueError, match="n_action_steps=8"):
        package(PackageConfig(checkpoint=tmp_path / "ckpt", output=tmp_path / "y", overrides={"n_action_steps": 8}))
