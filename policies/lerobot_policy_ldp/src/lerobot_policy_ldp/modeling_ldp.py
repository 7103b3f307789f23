"""LDP: local diffusion planner (Yu et al.), as a LeRobot policy.

The costmap, goal and global-path encodings of the To observation steps form the global
conditioning of lerobot's 1-D conditional U-Net (DiffusionConditionalUnet1d, FiLM), which
denoises a (T, A) action sequence. Sampling uses classifier-free guidance exactly as the
paper's Algorithm 1 (both branches in one batched U-Net call), and the sample scale beta
multiplies the covariance of the initial and of every step's noise.

The U-Net, SpatialSoftmax, the ResNet encoder, the noise-scheduler factory and populate_queues
are imported from lerobot (pinned to 0.6.1: they are not declared public API).
"""

from __future__ import annotations

import math
from collections import deque
from types import SimpleNamespace

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from diffusers.utils.torch_utils import randn_tensor
from lerobot.policies.diffusion.modeling_diffusion import (
    DiffusionConditionalUnet1d,
    DiffusionRgbEncoder,
    SpatialSoftmax,
    _make_noise_scheduler,
)
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.policies.utils import populate_queues
from lerobot.utils.constants import ACTION

from .candidates import FootprintChecker, choose_candidates
from .configuration_ldp import LdpConfig
from .fast_loader import install_fast_loader, install_requested
from .gap_targets import GAP_SIDES, CostmapGaps

ACTION_IS_PAD = "action_is_pad"


class GemmConv1d(nn.Conv1d):
    """nn.Conv1d computed as unfold + one matmul (same weights, same result to float rounding).

    On the CPU, torch runs a Conv1d on these short sequences (T = 8, 4, 2) through its generic
    im2col path with a fixed cost of about 0.1-0.2 ms per layer, which dominates a U-Net call at
    batch 1; one matmul over the unfolded input is 2-3x faster for the whole U-Net there.
    Used at inference only (training keeps torch's kernel).
    """

    def _conv_forward(self, x: Tensor, weight: Tensor, bias: Tensor | None) -> Tensor:
        if self.training or self.groups != 1 or self.dilation[0] != 1 or self.padding_mode != "zeros":
            return super()._conv_forward(x, weight, bias)
        k, stride, pad = self.kernel_size[0], self.stride[0], self.padding[0]
        if pad:
            x = F.pad(x, (pad, pad))
        cols = x.unfold(2, k, stride)  # (B, C, L_out, k)
        cols = cols.permute(0, 2, 1, 3).reshape(x.shape[0], cols.shape[2], -1)  # (B, L_out, C*k)
        y = torch.matmul(cols, weight.reshape(weight.shape[0], -1).t())
        if bias is not None:
            y = y + bias
        return y.transpose(1, 2)


def use_gemm_conv1d(module: nn.Module) -> int:
    """Switch every plain nn.Conv1d in `module` to GemmConv1d in place (state dict unchanged)."""
    n = 0
    for m in module.modules():
        if type(m) is nn.Conv1d:
            m.__class__ = GemmConv1d
            n += 1
    return n


def _groups(channels: int, preferred: int = 8) -> int:
    return preferred if channels % preferred == 0 else 1


class SmallCostmapEncoder(nn.Module):
    """A CPU-cheap conv encoder: 3 strided convs (GroupNorm, Mish), then a grid average pool
    (or spatial softmax), flattened, and a linear layer.

    The costmap's channels are identical copies of one 4-level map, so their mean is the input.
    """

    def __init__(self, image_shape: tuple[int, ...], channels: tuple[int, ...], num_kp: int, feature_dim: int,
                 pooling: str = "grid", grid: int = 6):
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 1
        for i, c in enumerate(channels):
            k, stride = (5, 2) if i == 0 else (3, 2 if i < len(channels) - 1 else 1)
            layers += [nn.Conv2d(c_in, c, k, stride, k // 2), nn.GroupNorm(_groups(c), c), nn.Mish()]
            c_in = c
        self.backbone = nn.Sequential(*layers)
        with torch.no_grad():
            fmap = self.backbone(torch.zeros(1, 1, *image_shape[1:])).shape[1:]
        if pooling == "grid":
            self.pool = nn.AdaptiveAvgPool2d(grid)
            self.out = nn.Linear(fmap[0] * grid * grid, feature_dim)
        else:
            self.pool = SpatialSoftmax(tuple(fmap), num_kp=num_kp)
            self.out = nn.Linear(2 * num_kp, feature_dim)

    def forward(self, x: Tensor) -> Tensor:
        x = x.mean(dim=1, keepdim=True) * 2.0 - 1.0  # [0, 1] levels -> [-1, 1]
        return self.out(torch.flatten(self.pool(self.backbone(x)), start_dim=1))


def central_crop(size: int, crop: int) -> slice:
    """The index range of the central `crop` pixels of a `size`-pixel side (the robot's cell)."""
    start = (size - crop) // 2
    return slice(start, start + crop)


class NearFieldEncoder(nn.Module):
    """The central crop x crop pixels of the costmap (the footprint and its surroundings) at full
    resolution, flattened, through a one-hidden-layer MLP: the pooled costmap feature blurs the
    few pixels between the bumpers and a close obstacle, which decide whether a plan collides.

    The output is layer-normalised, so that its scale does not hang on the initialisation: without
    it the features started about 8 times smaller than the trained costmap feature's (stage 14),
    and Adam moves the U-Net's weights on them by about the learning rate whatever their scale."""

    def __init__(self, image_shape: tuple[int, ...], crop: int, hidden: int, feature_dim: int):
        super().__init__()
        self.rows, self.cols = (central_crop(n, crop) for n in image_shape[1:])
        self.mlp = nn.Sequential(
            nn.Linear(crop * crop, hidden), nn.Mish(), nn.Linear(hidden, feature_dim), nn.LayerNorm(feature_dim)
        )

    def forward(self, x: Tensor) -> Tensor:
        x = x[..., self.rows, self.cols].mean(dim=1) * 2.0 - 1.0  # [0, 1] levels -> [-1, 1]
        return self.mlp(torch.flatten(x, start_dim=1))


class ResNetCostmapEncoder(nn.Module):
    """The original's encoder: ResNet-18 (no pretrained weights) with GroupNorm, spatial softmax,
    then a linear projection to `feature_dim` (lerobot's DiffusionRgbEncoder, reused)."""

    def __init__(self, image_key: str, image_shape: tuple[int, ...], num_kp: int, feature_dim: int):
        super().__init__()
        enc_cfg = SimpleNamespace(
            resize_shape=None,
            crop_shape=None,
            crop_is_random=False,
            vision_backbone="resnet18",
            pretrained_backbone_weights=None,
            use_group_norm=True,
            spatial_softmax_num_keypoints=num_kp,
            image_features={image_key: SimpleNamespace(shape=tuple(image_shape))},
        )
        self.rgb = DiffusionRgbEncoder(enc_cfg)
        self.out = nn.Linear(self.rgb.feature_dim, feature_dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.out(self.rgb(x * 2.0 - 1.0))


Generators = torch.Generator | list[torch.Generator] | None


def standard_normal(shape: tuple, generator: Generators, like: Tensor) -> Tensor:
    """N(0, 1) of `shape` on `like`'s device and dtype. `generator` is one generator, or a list of
    one per row: then each row's draw depends only on its own generator, not on the batch it is
    sampled in (the benchmark gives every episode its own)."""
    if isinstance(generator, list) and len(generator) != shape[0]:
        raise ValueError(f"{len(generator)} generators for a batch of {shape[0]}: give one per row, or one for all")
    return randn_tensor(tuple(shape), generator=generator, device=like.device, dtype=like.dtype)


class LdpModel(nn.Module):
    """Observation encoders, null embedding, U-Net and the two noise schedulers."""

    def __init__(self, config: LdpConfig):
        super().__init__()
        self.config = config
        feats = config.input_features or {}
        if config.use_costmap:
            shape = tuple(feats[config.costmap_key].shape)
            if config.costmap_encoder == "small_cnn":
                self.costmap_encoder = SmallCostmapEncoder(
                    shape, tuple(config.small_cnn_channels), config.spatial_softmax_num_keypoints,
                    config.costmap_feature_dim, config.small_cnn_pooling, config.small_cnn_grid,
                )
            else:
                self.costmap_encoder = ResNetCostmapEncoder(
                    config.costmap_key, shape, config.spatial_softmax_num_keypoints, config.costmap_feature_dim
                )
            if config.near_field_crop:
                self.near_field_encoder = NearFieldEncoder(
                    shape, config.near_field_crop, config.near_field_hidden, config.near_field_dim
                )
            if config.gap_aux_weight > 0:
                self.gap_head = nn.Linear(config.costmap_feature_dim, len(GAP_SIDES))
                self.costmap_gaps = CostmapGaps(
                    int(shape[-1]), config.costmap_extent, config.robot_length, config.robot_width
                )
        per_step = sum(width for _, width in self.condition_parts())
        self.cond_dim_per_step = per_step
        self.global_cond_dim = per_step * config.n_obs_steps
        # Replaces the whole observation conditioning in the unconditional branch eps(A, k).
        self.null_cond = nn.Parameter(torch.zeros(self.global_cond_dim))
        self.unet = DiffusionConditionalUnet1d(config, global_cond_dim=self.global_cond_dim)
        if config.cpu_gemm_conv:
            use_gemm_conv1d(self.unet)

        sched_kwargs = dict(
            num_train_timesteps=config.num_train_timesteps,
            beta_start=config.beta_start,
            beta_end=config.beta_end,
            beta_schedule=config.beta_schedule,
            clip_sample=config.clip_sample,
            clip_sample_range=config.clip_sample_range,
            prediction_type=config.prediction_type,
        )
        self._sched_kwargs = sched_kwargs
        self.noise_scheduler = _make_noise_scheduler("DDPM", **sched_kwargs)  # training: always DDPM
        self._sample_schedulers: dict[str, object] = {}

    @property
    def sample_scheduler(self):
        """The sampler named by config.sampler (read at call time, so it can be changed after loading)."""
        name = self.config.sampler
        if name not in self._sample_schedulers:
            self._sample_schedulers[name] = _make_noise_scheduler(name, **self._sched_kwargs)
        return self._sample_schedulers[name]

    # ----- input checks -----
    def expected_shapes(self, with_time: bool) -> dict[str, tuple]:
        """Key -> expected shape, "B" for the batch; with_time adds the To (T for action) axis."""
        c, feats = self.config, self.config.input_features or {}
        lead = ("B", c.n_obs_steps) if with_time else ("B",)
        out: dict[str, tuple] = {}
        if c.use_costmap:
            out[c.costmap_key] = (*lead, *feats[c.costmap_key].shape)
        if c.use_goal or c.use_motion_state:
            out[c.state_key] = (*lead, *feats[c.state_key].shape)
        if c.use_global_path:
            out[c.path_key] = (*lead, *feats[c.path_key].shape)
        return out

    def check_batch(self, batch: dict[str, Tensor], with_time: bool, need_action: bool = False) -> int:
        """Raise a KeyError / ValueError naming the key and the expected shape; return B."""
        expected = self.expected_shapes(with_time)
        if need_action:
            expected[ACTION] = ("B", self.config.horizon, *self.config.action_feature.shape)
        batch_size = None
        for key, exp in expected.items():
            if key not in batch:
                raise KeyError(
                    f"LDP batch is missing {key!r} (expected shape {_fmt(exp)}); batch keys: {sorted(batch)}"
                )
            got = tuple(batch[key].shape)
            b = got[0] if got else None
            ok = len(got) == len(exp) and all(e == "B" or e == g for e, g in zip(exp, got, strict=True))
            if not ok or (batch_size is not None and b != batch_size):
                raise ValueError(
                    f"LDP batch[{key!r}] has shape {got}, expected {_fmt(exp)}"
                    + (f" with B = {batch_size}" if batch_size is not None else "")
                )
            batch_size = b
        return int(batch_size)

    # ----- conditioning -----
    def global_conditioning(self, batch: dict[str, Tensor]) -> Tensor:
        """(B, To * cond_dim_per_step): per step [costmap feature, goal, (motion), path], steps concatenated."""
        return self._conditioning(batch)[0]

    def _conditioning(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor | None]:
        """global_conditioning() and the (B, To, costmap_feature_dim) costmap features in it
        (None without the costmap), which the auxiliary gap loss reads."""
        c = self.config
        parts: list[Tensor] = []
        costmap_feature = None
        if c.use_costmap:
            img = batch[c.costmap_key]
            b, s = img.shape[:2]
            costmap_feature = self._compiled("costmap_encoder")(img.flatten(0, 1)).unflatten(0, (b, s))
            parts.append(costmap_feature)
            if c.near_field_crop:
                parts.append(self.near_field_encoder(img.flatten(0, 1)).unflatten(0, (b, s)))
        if c.use_goal:
            parts.append(batch[c.state_key][..., : c.goal_dim])
        if c.use_motion_state:
            parts.append(batch[c.state_key][..., c.goal_dim : c.goal_dim + 2])
        if c.use_global_path:
            parts.append(batch[c.path_key])
        return torch.cat(parts, dim=-1).flatten(start_dim=1), costmap_feature

    def condition_parts(self) -> list[tuple[str, int]]:
        """(name, width) of each part of one observation step's conditioning, in the order
        global_conditioning() concatenates them."""
        c, feats = self.config, self.config.input_features or {}
        parts: list[tuple[str, int]] = []
        if c.use_costmap:
            parts.append(("costmap", c.costmap_feature_dim))
            if c.near_field_crop:
                parts.append(("nearfield", c.near_field_dim))
        if c.use_goal:
            parts.append(("goal", c.goal_dim))
        if c.use_motion_state:
            parts.append(("motion", 2))
        if c.use_global_path:
            parts.append(("path", int(feats[c.path_key].shape[0])))
        return parts

    def conditioning_layout(self) -> list[str]:
        """A name per column of global_conditioning(), e.g. "step1/motion0", in its order."""
        parts = self.condition_parts()
        return [f"step{s}/{name}{i}" for s in range(self.config.n_obs_steps) for name, n in parts for i in range(n)]

    def null_conditioning(self, batch_size: int) -> Tensor:
        return self.null_cond.unsqueeze(0).expand(batch_size, -1)

    # ----- guided noise prediction -----
    def guided_eps(self, x: Tensor, t: Tensor, cond: Tensor, omega: float | None = None) -> Tensor:
        """eps = eps(A, k) + omega * (eps(A, O, k) - eps(A, k)); one U-Net call.

        omega = 1 and omega = 0 need only one branch, so they run it alone (exactly the
        conditional / unconditional prediction, half the cost); otherwise both branches go
        through the U-Net as one batch of 2B.
        """
        omega = self.config.guidance_scale if omega is None else omega
        unet = self.denoiser()
        if omega == 1.0:
            return unet(x, t, global_cond=cond)
        null = self.null_conditioning(x.shape[0]).to(cond.dtype)
        if omega == 0.0:
            return unet(x, t, global_cond=null)
        return self.two_branch_eps(x, t, cond, omega)

    def denoiser(self) -> nn.Module:
        return self._compiled("unet")

    def _compiled(self, name: str) -> nn.Module:
        """Submodule `name`, or at inference with config.compile_model its torch.compile'd version
        (built on first use, one graph per input shape; kept out of the module tree so the state
        dict is unchanged)."""
        module = getattr(self, name)
        if not self.config.compile_model or self.training:
            return module
        cache = self.__dict__.setdefault("_compiled_modules", {})
        if name not in cache:
            cache[name] = torch.compile(module, mode=self.config.compile_mode, dynamic=False)
        return cache[name]

    def two_branch_eps(self, x: Tensor, t: Tensor, cond: Tensor, omega: float) -> Tensor:
        null = self.null_conditioning(x.shape[0]).to(cond.dtype)
        out = self.denoiser()(torch.cat([x, x]), torch.cat([t, t]), global_cond=torch.cat([cond, null]))
        eps_cond, eps_uncond = out.chunk(2)
        return eps_uncond + omega * (eps_cond - eps_uncond)

    # ----- sampling -----
    def _ddpm_step(self, eps: Tensor, t: int, x: Tensor, noise_std_scale: float, generator) -> Tensor:
        """One DDPM reverse step (diffusers' DDPMScheduler.step, variance "fixed_small"), with the
        step noise scaled by sqrt(beta). diffusers' step draws its own noise, so the scaled version
        is written out here using the scheduler's schedule (alphas_cumprod, previous_timestep)."""
        s = self.sample_scheduler
        prev_t = s.previous_timestep(t)
        a_t = s.alphas_cumprod[t].to(x.dtype)
        a_prev = s.alphas_cumprod[prev_t].to(x.dtype) if prev_t >= 0 else torch.ones((), dtype=x.dtype)
        b_t, b_prev = 1 - a_t, 1 - a_prev
        cur_alpha = a_t / a_prev
        cur_beta = 1 - cur_alpha
        if self.config.prediction_type == "epsilon":
            x0 = (x - b_t.sqrt() * eps) / a_t.sqrt()
        else:
            x0 = eps
        if self.config.clip_sample:
            x0 = x0.clamp(-self.config.clip_sample_range, self.config.clip_sample_range)
        mean = (a_prev.sqrt() * cur_beta / b_t) * x0 + (cur_alpha.sqrt() * b_prev / b_t) * x
        if t > 0:
            var = torch.clamp(b_prev / b_t * cur_beta, min=1e-20)
            z = standard_normal(x.shape, generator, x)
            mean = mean + noise_std_scale * var.sqrt() * z
        return mean

    def conditional_sample(
        self,
        global_cond: Tensor,
        noise: Tensor | None = None,
        generator: Generators = None,
        omega: float | None = None,
        num_inference_steps: int | None = None,
    ) -> Tensor:
        """Algorithm 1: A^K ~ N(0, beta I); A^{k-1} ~ N(mu(A^k, eps_bar), beta Sigma_k).

        `noise` (optional) is a standard-normal draw of shape (B, T, A); it is scaled by sqrt(beta).
        """
        c = self.config
        bsz = global_cond.shape[0]
        scale = math.sqrt(c.sample_scale)
        shape = (bsz, c.horizon, c.action_feature.shape[0])
        if noise is None:
            noise = standard_normal(shape, generator, global_cond)
        elif tuple(noise.shape) != shape:
            raise ValueError(f"noise has shape {tuple(noise.shape)}, expected {shape} (B, horizon, action_dim)")
        x = noise * scale
        sched = self.sample_scheduler
        sched.set_timesteps(num_inference_steps or c.inference_steps)
        for t in sched.timesteps:
            t_int = int(t)
            t_batch = torch.full((bsz,), t_int, dtype=torch.long, device=x.device)
            eps = self.guided_eps(x, t_batch, global_cond, omega)
            if c.sampler == "DDPM":
                x = self._ddpm_step(eps, t_int, x, scale, generator)
            else:
                var_noise = None
                if c.ddim_eta > 0:
                    var_noise = scale * standard_normal(x.shape, generator, x)
                x = sched.step(eps, t_int, x, eta=c.ddim_eta, variance_noise=var_noise).prev_sample
        if c.clip_sample:
            x = x.clamp(-c.clip_sample_range, c.clip_sample_range)
        return x

    def generate_actions(self, batch: dict[str, Tensor], noise=None, generator=None, **kw) -> Tensor:
        """(B, n_action_steps, A): the executed part of the plan, starting at the current step.

        With num_candidates = K > 1 the plan is chosen among K samples by the footprint check
        (candidates.py); `noise`, if given, is then (B * K, T, A), an env's K candidates adjacent.
        """
        c = self.config
        cond = self.global_conditioning(batch)
        if c.num_candidates > 1:
            plan = self.sample_candidates(cond, batch[c.costmap_key][:, -1], noise, generator, **kw)
        elif c.consensus_samples > 1:
            plan = self.sample_medoid(cond, noise, generator, **kw)
        else:
            plan = self.conditional_sample(cond, noise=noise, generator=generator, **kw)
        start = c.n_obs_steps - 1
        return plan[:, start : start + c.n_action_steps]

    def sample_medoid(self, cond: Tensor, noise=None, generator=None, **kw) -> Tensor:
        """(B, T, A): per env, the medoid of consensus_samples = N plans (`noise`, if given,
        (B * N, T, A), an env's N samples adjacent): the plan whose normalised actions from the
        current step on have the least summed Euclidean distance to the other N - 1."""
        n, b = self.config.consensus_samples, cond.shape[0]
        gen = [g for g in generator for _ in range(n)] if isinstance(generator, list) else generator
        plans = self.conditional_sample(cond.repeat_interleave(n, dim=0), noise=noise, generator=gen, **kw)
        plans = plans.unflatten(0, (b, n))
        ahead = plans[:, :, self.config.n_obs_steps - 1 :].flatten(2)  # (B, N, steps * A)
        medoid = torch.cdist(ahead, ahead).sum(dim=-1).argmin(dim=-1)
        return plans[torch.arange(b, device=plans.device), medoid]

    # ----- candidate plans (num_candidates > 1) -----
    def sample_candidates(self, cond: Tensor, costmap: Tensor, noise=None, generator=None, **kw) -> Tensor:
        """(B, T, A): per env, the first plan if it is accepted (plans_accepted: it passes the
        footprint check, and drives candidate_min_progress if set), else the candidate that
        `candidate_choice` picks (candidates.choose_candidates) among the plans sampled by the end
        of the first retry round (config.candidate_totals) that yields an accepted one, or among
        all K.

        One plan per env is sampled first; more only for the envs whose plans so far all fail.
        With one round and "first" this is the choice among K plans sampled at once, at a
        fraction of the cost where most first plans pass (open space).
        """
        c = self.config
        k, b = c.num_candidates, cond.shape[0]
        noise = None if noise is None else noise.unflatten(0, (b, k))
        checker = self.candidate_checker()
        obstacles = checker.obstacle_map(costmap)
        first = self.conditional_sample(cond, noise=None if noise is None else noise[:, 0], generator=generator, **kw)
        first_hits = self.plan_hits(first[:, None], obstacles, checker)  # (B, 1, S)
        first_progress = self.plan_progress(first[:, None]) if c.candidate_min_progress is not None else None
        redo = (~self.plans_accepted(first_hits, first_progress))[:, 0].nonzero().flatten()
        if redo.numel() == 0:  # the common case in open space: no buffers, no copy
            return first
        plans = first.new_zeros((b, k) + tuple(first.shape[1:]))  # filled in order, round by round
        hits = first_hits.new_ones((b, k, first_hits.shape[-1]))
        plans[:, 0], hits[:, :1] = first, first_hits
        out = first.clone()
        sampled = 1
        for total in c.candidate_totals:
            if redo.numel() == 0:
                break
            extra = total - sampled
            gen = generator  # each env's extra candidates come from its own generator
            if isinstance(generator, list):
                gen = [generator[i] for i in redo.tolist() for _ in range(extra)]
            rest = self.conditional_sample(
                cond[redo].repeat_interleave(extra, dim=0),
                noise=None if noise is None else noise[redo, sampled:total].flatten(0, 1),
                generator=gen,
                **kw,
            ).unflatten(0, (-1, extra))
            plans[redo, sampled:total] = rest
            hits[redo, sampled:total] = self.plan_hits(rest, obstacles[redo], checker)
            sampled = total
            these, these_hits = plans[redo, :total], hits[redo, :total]
            progress = self.plan_progress(these) if c.candidate_choice == "progress" else None
            out[redo] = these[torch.arange(len(redo), device=plans.device), choose_candidates(these_hits, progress)]
            redo = redo[~self.plans_accepted(these_hits, progress).any(dim=-1)]  # none accepted yet: another round
        return out

    def plans_accepted(self, hits: Tensor, progress: Tensor | None) -> Tensor:
        """(B, K) whether each plan ends the search: clear over the checked steps ((B, K, S) `hits`)
        and, with candidate_min_progress, driving at least that far ((B, K) `progress`, plan_progress,
        which the progress rule has computed already)."""
        ok = ~hits.any(dim=-1)
        if self.config.candidate_min_progress is not None:
            ok &= progress >= self.config.candidate_min_progress
        return ok

    def candidate_checker(self) -> FootprintChecker:
        """The footprint check the config describes (built per plan: it is a few small tensors, and
        the config's fields may change after loading)."""
        c = self.config
        size = int((c.input_features or {})[c.costmap_key].shape[-1])
        return FootprintChecker(size, c.costmap_extent, c.robot_length, c.robot_width, c.wheelbase,
                                c.control_period, c.candidate_substeps, c.candidate_margin)

    def checked_actions(self, plans: Tensor) -> Tensor:
        """(B, K, S, A) physical actions of (B, K, T, A) normalised plans over the checked steps."""
        c = self.config
        start = c.n_obs_steps - 1
        steps = plans[:, :, start : start + c.candidate_steps]
        low = torch.as_tensor(c.action_low, dtype=plans.dtype, device=plans.device)
        high = torch.as_tensor(c.action_high, dtype=plans.dtype, device=plans.device)
        return low + (steps + 1) / 2 * (high - low)  # inverse of the min-max normalisation

    def plan_hits(self, plans: Tensor, obstacles: Tensor, checker: FootprintChecker) -> Tensor:
        """(B, K, S) footprint hits of (B, K, T, A) normalised plans over the checked steps, on
        (B, H, W) obstacle maps."""
        b, k = plans.shape[:2]
        poses = checker.poses(self.checked_actions(plans).flatten(0, 1)).unflatten(0, (b, k))
        return checker.hits(obstacles, poses)

    def plan_progress(self, plans: Tensor) -> Tensor:
        """(B, K) signed metres driven over the checked steps (reversing counts negative)."""
        return self.checked_actions(plans)[..., 0].sum(dim=-1) * self.config.control_period

    # ----- training -----
    def gap_loss(self, batch: dict[str, Tensor], costmap_feature: Tensor) -> Tensor:
        """(B,) the gap head's mean squared error (m^2) over each sample's To frames and 4 sides."""
        img = batch[self.config.costmap_key]
        target = self.costmap_gaps(img.flatten(0, 1)).unflatten(0, img.shape[:2])  # (B, To, 4)
        return F.mse_loss(self.gap_head(costmap_feature), target, reduction="none").mean(dim=(1, 2))

    def compute_loss(self, batch: dict[str, Tensor], reduction: str = "mean") -> Tensor:
        """The training loss: the denoising loss, plus gap_aux_weight times gap_loss() where set."""
        return self.losses(batch, reduction)["loss"]

    def losses(self, batch: dict[str, Tensor], reduction: str = "mean") -> dict[str, Tensor]:
        """{"loss": the training loss, "denoise": its denoising part, and with gap_aux_weight
        "gap_mse": the gap head's error}: per sample (B,) for reduction "none", else means."""
        c = self.config
        if reduction not in ("mean", "none"):
            raise ValueError(f"reduction={reduction!r}; expected 'mean' or 'none'")
        cond, costmap_feature = self._conditioning(batch)
        bsz = cond.shape[0]
        if self.training and c.cond_dropout_prob > 0:
            drop = torch.rand(bsz, device=cond.device) < c.cond_dropout_prob
            cond = torch.where(drop[:, None], self.null_conditioning(bsz).to(cond.dtype), cond)
        trajectory = batch[ACTION]
        eps = torch.randn_like(trajectory)
        timesteps = torch.randint(0, c.num_train_timesteps, (bsz,), device=trajectory.device).long()
        noisy = self.noise_scheduler.add_noise(trajectory, eps, timesteps)
        pred = self.unet(noisy, timesteps, global_cond=cond)
        target = eps if c.prediction_type == "epsilon" else trajectory
        loss = F.mse_loss(pred, target, reduction="none")  # (B, T, A)
        if c.do_mask_loss_for_padding:
            if ACTION_IS_PAD not in batch:
                raise KeyError(f"do_mask_loss_for_padding=True needs {ACTION_IS_PAD!r} (B, horizon) in the batch")
            mask = (~batch[ACTION_IS_PAD]).unsqueeze(-1).to(loss.dtype)
            per_sample = (loss * mask).sum(dim=(1, 2)) / (mask.sum(dim=(1, 2)) * loss.shape[-1]).clamp_min(1)
            mean = (loss * mask).sum() / (mask.sum() * loss.shape[-1]).clamp_min(1)
        else:
            per_sample = loss.mean(dim=(1, 2))
            mean = loss.mean()
        out = {"denoise": per_sample if reduction == "none" else mean}
        out["loss"] = out["denoise"]
        if c.gap_aux_weight > 0:
            gap = self.gap_loss(batch, costmap_feature)
            out["gap_mse"] = gap if reduction == "none" else gap.mean()
            out["loss"] = out["denoise"] + c.gap_aux_weight * out["gap_mse"]
        return out


def _fmt(shape: tuple) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ")"


class LdpPolicy(PreTrainedPolicy):
    """LDP policy: owns the observation / action queues around LdpModel and its EMA copy.

    Training updates `model`; `update()` (called by lerobot-train after every optimizer step)
    moves `ema_model` towards it. Sampling always uses the EMA weights when use_ema is set, and
    both are saved in the checkpoint (so training resumes exactly and evaluation uses EMA).
    """

    config_class = LdpConfig
    name = "ldp"

    def __init__(self, config: LdpConfig, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.model = LdpModel(config)
        if config.use_ema:
            # A second LdpModel rather than deepcopy: both must share the one config object, so that
            # inference settings changed on policy.config (omega, sampler, steps) reach the EMA model.
            self.ema_model = LdpModel(config)
            self.ema_model.load_state_dict(self.model.state_dict())
            self.ema_model.requires_grad_(False)
            self.register_buffer("ema_step", torch.zeros((), dtype=torch.long))
        else:
            self.ema_model = None
        self._queues: dict[str, deque] = {}
        self.reset()
        if install_requested():  # lerobot-train builds the policy before its DataLoader
            install_fast_loader()

    @property
    def sampling_model(self) -> LdpModel:
        return self.ema_model if self.ema_model is not None else self.model

    def get_optim_params(self):
        return self.model.parameters()

    def reset(self):
        """Clear the observation and action queues; call on env.reset()."""
        n = self.config.n_obs_steps
        self._queues = {key: deque(maxlen=n) for key in self.config.required_inputs()}
        self._queues[ACTION] = deque(maxlen=self.config.n_action_steps)

    # ----- EMA -----
    def ema_decay(self, step: int) -> float:
        """Diffusion Policy's EMA warm-up: 1 - (1 + step / inv_gamma) ** -power, clamped."""
        c = self.config
        step = max(0, step - c.ema_update_after_step - 1)
        if step <= 0:
            return 0.0
        decay = 1 - (1 + step / c.ema_inv_gamma) ** -c.ema_power
        return max(c.ema_min_decay, min(decay, c.ema_max_decay))

    @torch.no_grad()
    def update(self) -> None:
        if self.ema_model is None:
            return
        self.ema_step += 1
        decay = self.ema_decay(int(self.ema_step))
        ema_p = list(self.ema_model.parameters())
        p = [q.detach().to(e.dtype) for q, e in zip(self.model.parameters(), ema_p, strict=True)]
        torch._foreach_lerp_(ema_p, p, 1.0 - decay)
        for eb, b in zip(self.ema_model.buffers(), self.model.buffers(), strict=True):
            eb.copy_(b)

    # ----- inference -----
    @torch.no_grad()
    def predict_action_chunk(
        self, batch: dict[str, Tensor], noise: Tensor | None = None, generator: Generators = None, **kw
    ) -> Tensor:
        """(B, n_action_steps, A) normalised actions.

        Online (queues filled by select_action): the queues' To latest observations.
        Offline (queues empty): the batch must carry the To axis, e.g. (B, To, 3, 84, 84).
        `generator`: one torch.Generator for the batch, or a list of one per env.
        """
        model = self.sampling_model
        if any(len(q) > 0 for k, q in self._queues.items() if k != ACTION):
            obs = {k: torch.stack(list(q), dim=1) for k, q in self._queues.items() if k != ACTION}
        else:
            obs = dict(batch)
        model.check_batch(obs, with_time=True)
        return model.generate_actions(obs, noise=noise, generator=generator, **kw)

    @torch.no_grad()
    def select_action(
        self, batch: dict[str, Tensor], noise: Tensor | None = None, generator: Generators = None
    ) -> Tensor:
        """One action (B, A) per call; plans a T-step chunk every n_action_steps calls and executes
        its steps To-1 .. To-1+Ta-1 (the step of the current observation onwards), as Diffusion Policy."""
        batch = {k: v for k, v in batch.items() if k != ACTION}
        self.sampling_model.check_batch(batch, with_time=False)
        self._queues = populate_queues(self._queues, batch)
        if len(self._queues[ACTION]) == 0:
            actions = self.predict_action_chunk(batch, noise=noise, generator=generator)
            self._queues[ACTION].extend(actions.transpose(0, 1))
        return self._queues[ACTION].popleft()

    # ----- training -----
    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict | None]:
        self.model.check_batch(batch, with_time=True, need_action=True)
        losses = self.model.losses(batch, reduction=reduction)
        if "gap_mse" not in losses:  # the denoising loss alone, as before
            return losses["loss"], None
        return losses["loss"], {k: float(v.detach().mean()) for k, v in losses.items() if k != "loss"}

    # ----- hub -----
    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        """lerobot's loading, plus: a checkpoint saved without EMA weights (use_ema=false) loaded
        with use_ema=true starts its EMA from the loaded weights instead of a random init."""
        from safetensors import safe_open

        with safe_open(model_file, "pt") as f:
            has_ema = any(k.startswith("ema_model.") for k in f.keys())
        model = super()._load_as_safetensor(model, model_file, map_location, strict)
        if model.ema_model is not None and not has_ema:
            model.ema_model.load_state_dict(model.model.state_dict())
        return model

    def _save_pretrained(self, save_directory, state_dict=None) -> None:
        """Config and weights as lerobot writes them, plus a README.md model card, so that every
        checkpoint folder (and `push_to_hub`) says what it is. lerobot-train's final push
        replaces the card by one that also carries the training run's details."""
        super()._save_pretrained(save_directory, state_dict=state_dict)
        card = self.generate_model_card(None, self.config.type, self.config.license, self.config.tags)
        card.save(str(save_directory / "README.md"))

    def generate_model_card(self, dataset_repo_id, model_type, license, tags, cfg=None, dataset_meta=None):
        from .model_card import make_model_card

        return make_model_card(self, dataset_repo_id, license, tags, cfg=cfg, dataset_meta=dataset_meta)

    def num_parameters(self) -> dict[str, int]:
        m = self.model
        count = lambda mod: sum(p.numel() for p in mod.parameters()) if mod is not None else 0  # noqa: E731
        return {
            "unet": count(m.unet),
            "costmap_encoder": count(getattr(m, "costmap_encoder", None)),
            "total_trainable": count(m),
        }


__all__ = ["GemmConv1d", "LdpModel", "LdpPolicy", "ResNetCostmapEncoder", "SmallCostmapEncoder", "use_gemm_conv1d"]
