"""The model card LDP writes on push_to_hub: what LDP is, its inputs, sampler and how it was trained."""

from __future__ import annotations

from typing import TYPE_CHECKING

from huggingface_hub import ModelCard, ModelCardData

from lerobot.__version__ import __version__ as LEROBOT_VERSION

if TYPE_CHECKING:
    from .configuration_ldp import LdpConfig
    from .modeling_ldp import LdpPolicy

CODE_URL = "https://github.com/WenhaoYu1998/LDP"  # the original implementation

TEMPLATE = """---
{{ card_data }}
---

# LDP: local diffusion planner{% if repo_id %} ({{ repo_id }}){% endif %}

**LDP** (W. Yu, J. Peng, H. Yang, J. Zhang, Y. Duan, J. Ji, Y. Zhang: *LDP: A Local Diffusion
Planner for Efficient Robot Navigation and Collision Avoidance*; original code {{ code_url }}) is a local motion planner for a car-like
(Ackermann) robot. A 1-D conditional U-Net denoises a sequence of {{ c.horizon }} future actions
(speed m/s, steering rad) with DDPM, conditioned on the last {{ c.n_obs_steps }} observations of
{{ conditions_prose }}.
The denoising uses classifier-free guidance,
`eps = eps(A, k) + omega * (eps(A, O, k) - eps(A, k))`, with a learned null embedding for the
unconditional branch, and a sample scale beta on the sampling noise. The robot executes
{{ c.n_action_steps }} action{{ 's' if c.n_action_steps != 1 else '' }} of every plan, then replans ({{ replan_s }} s at 0.4 s per step).

This checkpoint was trained with [LeRobot](https://github.com/huggingface/lerobot) {{ lerobot_version }}
and the `lerobot_policy_ldp` plugin (policy type `ldp`).

## Model

| item | value |
|---|---|
| conditions | {{ conditions }} |
| costmap encoder | {{ c.costmap_encoder }} -> {{ c.costmap_feature_dim }}-d feature per frame{% if c.near_field_crop %}, and the central {{ c.near_field_crop }} x {{ c.near_field_crop }} pixels through an MLP -> {{ c.near_field_dim }}-d near-field feature{% endif %}{% if c.gap_aux_weight %}; trained to carry the footprint's four gaps to the costmap's obstacles (`gap_aux_weight` {{ c.gap_aux_weight }}, a linear head used in training only){% endif %} |
| U-Net | lerobot DiffusionConditionalUnet1d, down dims {{ down_dims }}, kernel {{ c.kernel_size }}, FiLM |
| parameters | {{ n_params }} (U-Net {{ n_unet }}) |
| diffusion | {{ c.num_train_timesteps }} train steps, {{ c.beta_schedule }}, {{ c.prediction_type }} prediction, clip_sample={{ c.clip_sample }} |
| sampler (default) | {{ c.sampler }} with {{ c.inference_steps }} steps |
| guidance omega / sample scale beta | {{ c.guidance_scale }} / {{ c.sample_scale }} (condition dropout {{ c.cond_dropout_prob }} in training) |
| horizons | To = {{ c.n_obs_steps }}, T = {{ c.horizon }}, Ta = {{ c.n_action_steps }} |
| candidate plans | {{ candidates }} |
| normalisation | costmap identity (4-level image in [0, 1]); goal, path and action min-max to [-1, 1] |
| EMA | {{ ema }} |

### Inputs

{% for key, ft in input_features.items() -%}
- `{{ key }}`: {{ ft.type.value if ft.type.value is defined else ft.type }} {{ ft.shape }}
{% endfor %}
Output: {% for key, ft in output_features.items() %}`{{ key }}` {{ ft.shape }}{% endfor %}

## Training

{% if training -%}
| item | value |
|---|---|
| dataset | {{ dataset_repo_id or 'not recorded in this checkpoint' }}{% if dataset %} ({{ dataset.episodes }} episodes, {{ dataset.frames }} frames at {{ dataset.fps }} fps){% endif %} |
| steps / batch size | {{ training.steps }} / {{ training.batch_size }} |
| optimizer | {{ training.optimizer }}, lr {{ training.lr }}, betas {{ c.optimizer_betas }}, weight decay {{ c.optimizer_weight_decay }} |
| lr schedule | {{ c.scheduler_name }} with {{ c.scheduler_warmup_steps }} warm-up steps |
| seed | {{ training.seed }} |
{% else -%}
Dataset: {{ dataset_repo_id or 'not recorded in this checkpoint' }}. Optimizer preset: AdamW lr {{ c.optimizer_lr }}, betas {{ c.optimizer_betas }},
weight decay {{ c.optimizer_weight_decay }}, {{ c.scheduler_name }} schedule with {{ c.scheduler_warmup_steps }} warm-up steps.
{% endif %}
{% if dataset and dataset.tasks %}Tasks: {{ dataset.tasks | join(", ") }}.{% endif %}

## Use

```bash
# install the plugins lerobot_policy_ldp and lerobot_env_ldp (ldp-hub repository: policies/, envs/)
lerobot-eval --policy.path={{ repo_id or "<this repo>" }} --env.type=ldp --env.task=static \\
  --eval.n_episodes=10 --eval.batch_size=1 --policy.device=cpu
# a faster sampler at evaluation, independent of training:
#   --policy.sampler=DDIM --policy.num_inference_steps=5 --policy.guidance_scale=1.5
# replanning every Ta steps: --policy.n_action_steps=4 is the paper's setting
# candidate plans checked against the costmap (a departure): --policy.num_candidates=16 --policy.sample_scale=2 --policy.candidate_choice=progress
```

```python
from lerobot_policy_ldp.modeling_ldp import LdpPolicy
policy = LdpPolicy.from_pretrained("{{ repo_id or "<this repo>" }}")
```
"""


def candidates_text(c: LdpConfig) -> str:
    """The card's row on candidate plans."""
    if c.num_candidates == 1 and c.consensus_samples > 1:
        return f"off: the medoid of {c.consensus_samples} samples is executed (`consensus_samples`; the paper executes one)"
    if c.num_candidates == 1:
        return "off: the one sample is executed, as in the paper (`num_candidates` > 1 checks several)"
    clear = f"footprint roll-out stays off the costmap's obstacles for {c.candidate_steps} steps"
    far = c.candidate_choice == "progress" and c.candidate_min_progress is not None
    rounds = ""
    if len(c.candidate_totals) > 1:
        rounds = (f" (in rounds, up to {', '.join(map(str, c.candidate_totals))} plans in all, until a round "
                  f"brings a clear one{' that drives that far' if far else ''})")
    if c.candidate_choice == "progress":
        enough = f" and it drives at least {c.candidate_min_progress:g} m" if far else ""
        return (f"{c.num_candidates} sampled per plan{rounds}; the first plan is executed if its {clear}{enough}, "
                "else the clear candidate that drives furthest")
    return f"{c.num_candidates} sampled per plan{rounds}; the first whose {clear} is executed"


def make_model_card(
    policy: LdpPolicy, dataset_repo_id: str, license: str | None, tags: list[str] | None, cfg=None, dataset_meta=None
) -> ModelCard:
    from lerobot.policies.pretrained import _build_card_context

    c = policy.config
    card_data = ModelCardData(
        license=license or "apache-2.0",
        library_name="lerobot",
        pipeline_tag="robotics",
        tags=sorted(set(tags or []) | {"robotics", "lerobot", "ldp", "diffusion-policy", "navigation"}),
        model_name="ldp",
        datasets=dataset_repo_id,
    )
    context = _build_card_context(cfg, dataset_meta, c.input_features, c.output_features)
    n = policy.num_parameters()
    conditions = [
        name
        for name, on in (
            ("costmap", c.use_costmap),
            (f"goal ({c.goal_dim}-d)", c.use_goal),
            ("speed and steering", c.use_motion_state),
            ("global path", c.use_global_path),
        )
        if on
    ]
    prose = [
        text
        for text, on in (
            ("an egocentric laser costmap", c.use_costmap),
            ("the goal in the robot frame", c.use_goal),
            ("the robot's speed and steering", c.use_motion_state),
            ("a few points of the global A* path", c.use_global_path),
        )
        if on
    ]
    conditions_prose = ", ".join(prose[:-1]) + (" and " if len(prose) > 1 else "") + prose[-1]
    if not c.use_global_path:
        conditions.append("(w/o GP ablation)")
        conditions_prose += " (no global path: the paper's w/o GP ablation)"
    card = ModelCard.from_template(
        card_data,
        template_str=TEMPLATE,
        c=c,
        repo_id=c.repo_id,
        dataset_repo_id=dataset_repo_id,
        code_url=CODE_URL,
        replan_s=round(0.4 * c.n_action_steps, 2),
        conditions=", ".join(conditions),
        conditions_prose=conditions_prose,
        down_dims=tuple(c.down_dims),
        n_params=f"{n['total_trainable']:,}",
        n_unet=f"{n['unet']:,}",
        ema=(
            f"power {c.ema_power}, max decay {c.ema_max_decay}; the EMA weights sample the actions"
            if c.use_ema
            else "off"
        ),
        candidates=candidates_text(c),
        lerobot_version=LEROBOT_VERSION,
        **context,
    )
    # No card.validate(): it is a request to the Hub's validation endpoint (the upload validates anyway),
    # and saving a checkpoint must work offline.
    return card
