"""Configuration of LDP, the local diffusion planner (policy type "ldp").

Defaults follow the original LDP implementation (DDPM-100, squaredcos_cap_v2, clip_sample,
epsilon prediction, To=2 / T=8 / Ta=4, AdamW 1e-4, cosine schedule with 500 warm-up steps,
EMA weights for evaluation) with two deliberate differences, both one flag away:
  - the U-Net is CPU-sized (`unet_size="small"`, down dims (64, 128, 256));
    `--policy.unet_size=original` gives the original (256, 512, 1024);
  - the costmap encoder is a small CNN (`costmap_encoder="small_cnn"`, grid-pooled by default);
    `--policy.costmap_encoder=resnet18` gives the original ResNet-18 with GroupNorm and spatial softmax.
Classifier-free guidance (the paper's omega and beta) is trained through condition dropout.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig, DiffuserSchedulerConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

logger = logging.getLogger(__name__)

UNET_PRESETS: dict[str, tuple[int, ...]] = {
    "small": (64, 128, 256),  # CPU-friendly default
    "original": (256, 512, 1024),  # the original LDP / Diffusion Policy U-Net
}
COSTMAP_ENCODERS = ("small_cnn", "resnet18")
SAMPLERS = ("DDPM", "DDIM")
PREDICTION_TYPES = ("epsilon", "sample")
CANDIDATE_CHOICES = ("first", "progress")


@PreTrainedConfig.register_subclass("ldp")
@dataclass
class LdpConfig(PreTrainedConfig):
    """LDP configuration.

    Inputs (keys of the LDP dataset and env; names configurable):
        costmap_key  (3, H, W) float in [0, 1]: egocentric costmap, the 3 channels identical.
        state_key    (S,): the first `goal_dim` entries are the goal vector (x, y, bearing in the
                     robot frame); the next 2 are speed and steering (used only with use_motion_state).
        path_key     (2 * n_points,): global A* path points in the robot frame, flattened.
    Output: action (A,) = (speed, steering).

    Per observation step the conditioning is [costmap feature, goal, global path] (each
    switchable: use_costmap / use_goal / use_global_path; use_global_path=false is the paper's
    "w/o GP" ablation); the To steps are concatenated into the U-Net's global conditioning.

    Guidance (paper, Algorithm 1): eps = eps(A, k) + omega * (eps(A, O, k) - eps(A, k)), where
    eps(A, k) is the U-Net run with the whole observation conditioning replaced by a learned null
    embedding; training replaces the conditioning by that embedding with probability
    `cond_dropout_prob`. omega = 1 is the plain conditional model (one U-Net pass per step),
    omega = 0 the unconditional one. `sample_scale` is the paper's beta: it multiplies the
    covariance of the initial noise and of every step's noise (A^K ~ N(0, beta I),
    A^{k-1} ~ N(mu, beta Sigma)), i.e. the noise is scaled by sqrt(beta).

    Normalisation: the costmap is IDENTITY (it is a categorical 4-level image already in [0, 1];
    the encoder maps it to [-1, 1] with the fixed affine 2x - 1; ImageNet or dataset mean/std
    would be meaningless for it); state (goal), environment state (path) and action are min-max
    to [-1, 1] as in the original.
    """

    # Horizons (Diffusion Policy alignment: actions[To-1 : To-1+Ta] are executed).
    n_obs_steps: int = 2
    horizon: int = 8
    n_action_steps: int = 4

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MIN_MAX,
            "ENV": NormalizationMode.MIN_MAX,
            "ACTION": NormalizationMode.MIN_MAX,
        }
    )
    # Sample only windows whose executed actions are real (horizon - n_action_steps - n_obs_steps + 1).
    drop_n_last_frames: int = 3

    # Conditions.
    costmap_key: str = f"{OBS_IMAGES}.costmap"
    state_key: str = OBS_STATE
    path_key: str = OBS_ENV_STATE
    use_costmap: bool = True
    use_goal: bool = True
    use_global_path: bool = True  # false: the paper's "w/o GP" ablation
    use_motion_state: bool = False  # also condition on (speed, steering); the original did not
    goal_dim: int = 3

    # Costmap encoder.
    costmap_encoder: str = "small_cnn"  # or "resnet18" (original: GroupNorm + spatial softmax)
    costmap_feature_dim: int = 16  # per frame, as the original
    small_cnn_channels: tuple[int, ...] = (16, 32, 32)
    spatial_softmax_num_keypoints: int = 32
    # How the small CNN pools its last feature map: "grid" (average over a grid x grid layout,
    # flattened, then a linear layer) or "spatial_softmax" (keypoints, as Diffusion Policy and
    # the original's ResNet). With spatial softmax the small CNN's features hardly varied
    # between costmaps after 4000 CPU steps (std 0.01-0.02 across a batch), so the planner
    # was blind to obstacles; the grid keeps where the obstacles are.
    small_cnn_pooling: str = "grid"
    small_cnn_grid: int = 6
    # Near field (a departure, off by default: 0 is the original's single costmap feature). With
    # near_field_crop = N > 0 the central N x N pixels of each costmap (the footprint and what
    # lies around it) also go, at full resolution, through a small MLP to a near_field_dim-d
    # feature, conditioned on beside the costmap feature. A linear probe on the 16-d costmap
    # feature of the stage 9 weights told whether an obstacle lies within 0.3 m behind the
    # bumper no better than always answering "no" (91.1% right, 8.9% of starts have one); one on
    # the raw 24 x 24 crop, 96.7% (`ldp-hub probe-costmap`). Warm-started from those weights
    # (stages 14 and 15), the U-Net's zero-initialised weights on the near field had hardly grown
    # after 8000 CPU steps. Trained from scratch (stage 16, 26,000 steps), the U-Net weighs it as
    # much as the costmap feature, yet the early collisions did not fall (docs/results.md).
    near_field_crop: int = 0
    near_field_dim: int = 32
    near_field_hidden: int = 128
    # Auxiliary gap loss (a departure, off by default: 0 trains on the denoising loss alone, as
    # the original). With gap_aux_weight = w > 0 a linear head reads the four gaps between the
    # footprint and the nearest obstacle pixels (behind, ahead, left, right; metres, capped at
    # 1 m; gap_targets.py) from each frame's costmap feature, and w times its mean squared error
    # is added to the loss: the feature must then carry what the probes found it lacks, in a form
    # the U-Net's FiLM layers read. The head is used in training only.
    gap_aux_weight: float = 0.0

    # U-Net (lerobot's DiffusionConditionalUnet1d).
    unet_size: str = "small"  # "small" | "original" | "custom" (then down_dims is required)
    down_dims: tuple[int, ...] | None = None
    kernel_size: int = 5
    n_groups: int = 8
    diffusion_step_embed_dim: int = 128
    use_film_scale_modulation: bool = True
    gradient_checkpointing: bool = False
    cpu_gemm_conv: bool = True  # inference-only Conv1d as unfold+matmul (2-3x faster U-Net at batch 1 on CPU)
    # torch.compile the U-Net and the costmap encoder for inference (the first plan per batch shape
    # compiles: minutes on a small CPU; then about 2x faster at batch 1). Needs a C++ compiler on CPU.
    compile_model: bool = False
    compile_mode: str = "default"

    # Noise schedule (training).
    num_train_timesteps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    beta_start: float = 0.0001
    beta_end: float = 0.02
    prediction_type: str = "epsilon"
    clip_sample: bool = True
    clip_sample_range: float = 1.0

    # Sampling (inference), independent of training.
    sampler: str = "DDPM"  # "DDPM" | "DDIM"
    num_inference_steps: int | None = None  # None: num_train_timesteps
    ddim_eta: float = 0.0  # DDIM stochasticity (0: deterministic given the initial noise)
    guidance_scale: float = 1.5  # omega; the paper uses omega > 1
    cond_dropout_prob: float = 0.1  # trains the unconditional (null-embedding) branch
    sample_scale: float = 1.0  # beta

    # Candidate plans (a departure, off by default: the paper executes its one sample). With
    # num_candidates = K > 1, K plans are sampled per observation and the first whose footprint,
    # rolled out with the bicycle model, stays clear of the latest costmap's obstacle pixels over
    # candidate_check_steps steps is executed (see candidates.py). The robot and costmap fields
    # below must describe the env and dataset (defaults: lerobot_env_ldp's); action_low/high are
    # the physical action bounds that the action's min-max normalisation maps to [-1, 1].
    num_candidates: int = 1
    candidate_check_steps: int | None = None  # plan steps checked from the current one; None: to the horizon's end
    # Metres added around the footprint (obstacle pixels dilated by it, in whole pixels). 0.1 (one
    # pixel) rejected so many plans in clutter that success fell: 57% against 78% at 0.0 (static, seeds 0-99).
    candidate_margin: float = 0.0
    candidate_substeps: int = 2  # Euler sub-steps per control period in the roll-out
    # Which clear candidate when the first plan fails: "first" (a rejection sample from the model's
    # distribution) or "progress" (the one that drives furthest: the first clear one favours slow plans).
    candidate_choice: str = "first"
    # Plans sampled in all by the end of each retry round, for the envs whose plans so far all
    # fail the check: [4, 16] samples 3 more where the first plan fails and 12 more only where
    # none of those 4 is clear; the choice is made among the plans sampled so far. None: [K],
    # the K - 1 extra plans in one round.
    candidate_rounds: list[int] | None = None
    # With "progress": a first plan that passes the check but drives less than this many metres
    # over the checked steps is resampled too, and kept only if no clear candidate drives further
    # (None: only failing first plans are). It targets the dithering in narrow gaps, where the
    # model's first plans stay clear by barely moving.
    candidate_min_progress: float | None = None
    # The medoid of several samples (a departure, off by default; the network alone, no costmap
    # check): with consensus_samples = N > 1, N plans are sampled per observation and the one with
    # the least summed distance to the others, from the current step on, is executed. It estimates
    # the distribution's most common plan, where the paper executes one random draw.
    consensus_samples: int = 1
    control_period: float = 0.4
    robot_length: float = 1.0
    robot_width: float = 0.7
    wheelbase: float = 1.0
    costmap_extent: float = 12.0  # metres across the costmap window
    action_low: tuple[float, ...] = (-0.6, -0.785)  # (speed, steering)
    action_high: tuple[float, ...] = (0.6, 0.785)
    # Loss.
    do_mask_loss_for_padding: bool = False

    # EMA of the weights (used for sampling and saved with the checkpoint).
    use_ema: bool = True
    ema_power: float = 0.75
    ema_inv_gamma: float = 1.0
    ema_min_decay: float = 0.0
    ema_max_decay: float = 0.9999
    ema_update_after_step: int = 0

    # Training presets.
    optimizer_lr: float = 1e-4
    optimizer_betas: tuple[float, float] = (0.95, 0.999)
    optimizer_eps: float = 1e-8
    optimizer_weight_decay: float = 1e-6
    optimizer_grad_clip_norm: float = 10.0
    scheduler_name: str = "cosine"
    scheduler_warmup_steps: int = 500

    def __post_init__(self):
        super().__post_init__()
        try:
            self._resolve_down_dims()
            errors = self._validation_errors()
            if errors:
                raise ValueError("Invalid LdpConfig:\n  - " + "\n  - ".join(errors))
        except ValueError as err:
            # draccus (lerobot's CLI parser) replaces a ValueError raised here by "Couldn't instantiate
            # class LdpConfig": log the reason so that `lerobot-train --policy.type=ldp ...` shows it.
            logger.error("%s", err)
            raise
        if self.guidance_scale != 1.0 and self.cond_dropout_prob == 0.0:
            logger.warning(
                "guidance_scale=%s uses the unconditional branch, but cond_dropout_prob=0 never trains it: "
                "only use this with a checkpoint trained with condition dropout.",
                self.guidance_scale,
            )

    def _resolve_down_dims(self) -> None:
        if self.unet_size == "custom":
            if not self.down_dims:
                raise ValueError("unet_size='custom' needs down_dims, e.g. --policy.down_dims='[128,256,512]'.")
            self.down_dims = tuple(int(d) for d in self.down_dims)
            return
        if self.unet_size not in UNET_PRESETS:
            raise ValueError(
                f"unet_size={self.unet_size!r} is not one of {sorted(UNET_PRESETS) + ['custom']}."
            )
        preset = UNET_PRESETS[self.unet_size]
        if self.down_dims is not None and tuple(self.down_dims) != preset:
            raise ValueError(
                f"down_dims={tuple(self.down_dims)} contradicts unet_size={self.unet_size!r} ({preset}); "
                "set unet_size='custom' to choose down_dims yourself."
            )
        self.down_dims = preset

    def _validation_errors(self) -> list[str]:
        e: list[str] = []
        for name in ("n_obs_steps", "horizon", "n_action_steps", "num_train_timesteps", "goal_dim"):
            if int(getattr(self, name)) < 1:
                e.append(f"{name}={getattr(self, name)} must be >= 1.")
        if self.n_action_steps > self.horizon - self.n_obs_steps + 1:
            e.append(
                f"n_action_steps={self.n_action_steps} must be <= horizon - n_obs_steps + 1 = "
                f"{self.horizon - self.n_obs_steps + 1} (the executed actions start at the current step)."
            )
        if self.drop_n_last_frames < 0:
            e.append(f"drop_n_last_frames={self.drop_n_last_frames} must be >= 0.")
        if not (self.use_costmap or self.use_goal or self.use_global_path or self.use_motion_state):
            e.append("at least one condition must be used (use_costmap, use_goal, use_global_path, use_motion_state).")
        if self.costmap_encoder not in COSTMAP_ENCODERS:
            e.append(f"costmap_encoder={self.costmap_encoder!r} is not one of {list(COSTMAP_ENCODERS)}.")
        if self.costmap_feature_dim < 1 or self.spatial_softmax_num_keypoints < 1:
            e.append("costmap_feature_dim and spatial_softmax_num_keypoints must be >= 1.")
        if self.small_cnn_pooling not in ("grid", "spatial_softmax"):
            e.append(f"small_cnn_pooling={self.small_cnn_pooling!r} is not one of ['grid', 'spatial_softmax'].")
        if self.near_field_crop < 0 or self.near_field_dim < 1 or self.near_field_hidden < 1:
            e.append(
                f"near_field_crop={self.near_field_crop} must be >= 0 (0: off), near_field_dim={self.near_field_dim} "
                f"and near_field_hidden={self.near_field_hidden} >= 1."
            )
        if self.near_field_crop and not self.use_costmap:
            e.append(f"near_field_crop={self.near_field_crop} needs use_costmap=true (the crop is the costmap's).")
        if not (math.isfinite(self.gap_aux_weight) and self.gap_aux_weight >= 0):
            e.append(f"gap_aux_weight={self.gap_aux_weight} must be a finite number >= 0 (0: off).")
        if self.gap_aux_weight and not self.use_costmap:
            e.append(f"gap_aux_weight={self.gap_aux_weight} needs use_costmap=true (the gaps are the costmap's).")
        if self.small_cnn_grid < 1:
            e.append(f"small_cnn_grid={self.small_cnn_grid} must be >= 1.")
        if not self.small_cnn_channels or any(c < 1 for c in self.small_cnn_channels):
            e.append(f"small_cnn_channels={self.small_cnn_channels} must be a non-empty list of positive ints.")
        if any(d < 1 or d % self.n_groups for d in self.down_dims):
            e.append(f"every down_dims entry {self.down_dims} must be a positive multiple of n_groups={self.n_groups}.")
        # The U-Net halves the time axis before every stage but the last.
        factor = 2 ** (len(self.down_dims) - 1)
        if self.horizon % factor:
            e.append(
                f"horizon={self.horizon} must be a multiple of 2**(len(down_dims)-1) = {factor} "
                f"for down_dims={self.down_dims}."
            )
        if self.prediction_type not in PREDICTION_TYPES:
            e.append(f"prediction_type={self.prediction_type!r} is not one of {list(PREDICTION_TYPES)}.")
        if self.sampler not in SAMPLERS:
            e.append(f"sampler={self.sampler!r} is not one of {list(SAMPLERS)}.")
        if self.num_inference_steps is not None and not (1 <= self.num_inference_steps <= self.num_train_timesteps):
            e.append(
                f"num_inference_steps={self.num_inference_steps} must be in [1, num_train_timesteps="
                f"{self.num_train_timesteps}] (or null for num_train_timesteps)."
            )
        if self.num_candidates < 1:
            e.append(f"num_candidates={self.num_candidates} must be >= 1 (1: the paper's single sample).")
        if self.num_candidates > 1:
            e.extend(self._candidate_errors())
        if self.consensus_samples < 1:
            e.append(f"consensus_samples={self.consensus_samples} must be >= 1 (1: the paper's single sample).")
        elif self.consensus_samples > 1 and self.num_candidates > 1:
            e.append(
                f"consensus_samples={self.consensus_samples} and num_candidates={self.num_candidates}: "
                "choose the plan by the medoid or by the footprint check, not both."
            )
        rounds = self.candidate_rounds
        if rounds is not None and (
            not rounds or rounds[-1] != self.num_candidates or rounds[0] < 2
            or any(b <= a for a, b in zip(rounds, rounds[1:]))
        ):
            e.append(
                f"candidate_rounds={rounds} must be increasing plan counts from >= 2 up to "
                f"num_candidates={self.num_candidates} (for example [4, 16] with num_candidates=16)."
            )
        if self.clip_sample_range <= 0:
            e.append(f"clip_sample_range={self.clip_sample_range} must be > 0.")
        if not self.ddim_eta >= 0:
            e.append(f"ddim_eta={self.ddim_eta} must be >= 0.")
        if not self.guidance_scale >= 0:
            e.append(f"guidance_scale (omega)={self.guidance_scale} must be >= 0 (1: conditional, 0: unconditional).")
        if not self.sample_scale > 0:
            e.append(f"sample_scale (beta)={self.sample_scale} must be > 0 (1: standard noise).")
        if not (0.0 <= self.cond_dropout_prob < 1.0):
            e.append(f"cond_dropout_prob={self.cond_dropout_prob} must be in [0, 1).")
        if not (0.0 <= self.ema_min_decay <= self.ema_max_decay < 1.0):
            e.append(
                f"EMA decays must satisfy 0 <= ema_min_decay ({self.ema_min_decay}) <= ema_max_decay "
                f"({self.ema_max_decay}) < 1."
            )
        if self.ema_power <= 0 or self.ema_inv_gamma <= 0:
            e.append(f"ema_power={self.ema_power} and ema_inv_gamma={self.ema_inv_gamma} must be > 0.")
        if self.optimizer_lr <= 0:
            e.append(f"optimizer_lr={self.optimizer_lr} must be > 0.")
        return e

    def _candidate_errors(self) -> list[str]:
        e: list[str] = []
        max_steps = self.horizon - self.n_obs_steps + 1
        if self.candidate_check_steps is not None and not (1 <= self.candidate_check_steps <= max_steps):
            e.append(
                f"candidate_check_steps={self.candidate_check_steps} must be in [1, horizon - n_obs_steps + 1 = "
                f"{max_steps}] (or null for all of them)."
            )
        for name in ("control_period", "robot_length", "robot_width", "wheelbase", "costmap_extent"):
            if not getattr(self, name) > 0:
                e.append(f"{name}={getattr(self, name)} must be > 0.")
        if self.candidate_margin < 0 or self.candidate_substeps < 1:
            e.append(
                f"candidate_margin={self.candidate_margin} must be >= 0 and candidate_substeps="
                f"{self.candidate_substeps} >= 1."
            )
        if self.candidate_choice not in CANDIDATE_CHOICES:
            e.append(f"candidate_choice={self.candidate_choice!r} is not one of {list(CANDIDATE_CHOICES)}.")
        if self.candidate_min_progress is not None and (
            self.candidate_choice != "progress" or not math.isfinite(self.candidate_min_progress)
        ):
            e.append(
                f"candidate_min_progress={self.candidate_min_progress} must be a finite number of metres and "
                f"needs candidate_choice='progress' (got {self.candidate_choice!r})."
            )
        if len(self.action_low) != 2 or len(self.action_high) != 2 or any(
            lo >= hi for lo, hi in zip(self.action_low, self.action_high, strict=False)
        ):
            e.append(
                f"action_low={tuple(self.action_low)} and action_high={tuple(self.action_high)} must be "
                "(speed, steering) pairs with low < high."
            )
        if not self.use_costmap:
            e.append("num_candidates > 1 checks the plans against the costmap: it needs use_costmap=true.")
        return e

    @property
    def candidate_totals(self) -> list[int]:
        """Plans sampled in all by the end of each retry round (candidate_rounds, else [K])."""
        return list(self.candidate_rounds or [self.num_candidates])

    @property
    def candidate_steps(self) -> int:
        """Plan steps the candidate check rolls out, from the current step."""
        return self.candidate_check_steps or self.horizon - self.n_obs_steps + 1

    # ----- features -----
    @property
    def inference_steps(self) -> int:
        return self.num_train_timesteps if self.num_inference_steps is None else self.num_inference_steps

    def required_inputs(self) -> dict[str, str]:
        """The input keys this configuration reads, with what each is used for."""
        req: dict[str, str] = {}
        if self.use_costmap:
            req[self.costmap_key] = "costmap image (C, H, W)"
        if self.use_goal or self.use_motion_state:
            req[self.state_key] = "state vector (goal first)"
        if self.use_global_path:
            req[self.path_key] = "global path points, flattened"
        return req

    def validate_features(self) -> None:
        feats = self.input_features or {}
        for key, what in self.required_inputs().items():
            if key not in feats:
                raise ValueError(
                    f"LDP needs the input feature {key!r} ({what}) but the inputs are {sorted(feats)}; "
                    "disable that condition or rename the key (costmap_key / state_key / path_key)."
                )
        if self.use_costmap:
            shape = tuple(feats[self.costmap_key].shape)
            if len(shape) != 3 or (self.costmap_encoder == "resnet18" and shape[0] != 3):
                raise ValueError(
                    f"{self.costmap_key!r} has shape {shape}; expected (C, H, W)"
                    + (" with C = 3 for the resnet18 encoder." if self.costmap_encoder == "resnet18" else ".")
                )
            if self.near_field_crop > min(shape[1:]):
                raise ValueError(
                    f"near_field_crop={self.near_field_crop} is larger than the costmap {shape[1]} x {shape[2]}."
                )
        if self.use_goal or self.use_motion_state:
            need = self.goal_dim + (2 if self.use_motion_state else 0)  # motion state follows the goal
            shape = tuple(feats[self.state_key].shape)
            if len(shape) != 1 or shape[0] < need:
                raise ValueError(
                    f"{self.state_key!r} has shape {shape}; expected (S,) with S >= {need} "
                    f"(goal_dim={self.goal_dim}{', then speed and steering' if self.use_motion_state else ''})."
                )
        if self.use_global_path:
            shape = tuple(feats[self.path_key].shape)
            if len(shape) != 1 or shape[0] % 2:
                raise ValueError(f"{self.path_key!r} has shape {shape}; expected (2 * n_points,).")
        if self.action_feature is None or len(self.action_feature.shape) != 1:
            raise ValueError(
                f"LDP needs an output feature {ACTION!r} of shape (A,); outputs are {self.output_features}."
            )

    @property
    def observation_delta_indices(self) -> list[int]:
        return list(range(1 - self.n_obs_steps, 1))

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(1 - self.n_obs_steps, 1 - self.n_obs_steps + self.horizon))

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            betas=tuple(self.optimizer_betas),
            eps=self.optimizer_eps,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> DiffuserSchedulerConfig:
        return DiffuserSchedulerConfig(name=self.scheduler_name, num_warmup_steps=self.scheduler_warmup_steps)
