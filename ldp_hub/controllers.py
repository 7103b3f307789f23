"""Batched controllers for the benchmark: anything that drives a SyncVectorEnv.

A policy spec (the benchmark's --policies entries) names one of:
    pure_pursuit                  the reference controller
    expert:<preference>[@k=v;...] the privileged MPPI expert, preference local or global, with
                                  optional MPPIConfig options, e.g. expert:global@arrival_radius=0.3
    <folder or Hub id>[@k=v;...]  a LeRobot checkpoint (any policy type whose plugin is
                                  installed), with optional config overrides separated by
                                  ';' (a ',' would split the --policies list), e.g.
                                  ldp_hub/pretrained/ldp@sampler=DDIM;num_inference_steps=5;n_action_steps=1
"""

from __future__ import annotations

import ast
import json
import time
from pathlib import Path

import numpy as np
import yaml

from .flags import decode_options


class BatchController:
    """Drives all envs of a vector env; records the time of every planning call."""

    label: str
    settings: dict
    streams = False  # True: supports start_episode/act_slots (see LeRobotController)

    def __init__(self):
        self.plan_times: list[float] = []  # seconds per planning call (the whole batch)
        self.plan_batch: list[int] = []

    def reset(self, vec, seeds) -> None: ...

    def act(self, obs: dict, info: dict, vec, active: np.ndarray | None = None) -> np.ndarray: ...

    def _timed(self, fn, batch: int):
        t0 = time.perf_counter()
        out = fn()
        self.plan_times.append(time.perf_counter() - t0)
        self.plan_batch.append(batch)
        return out


class PurePursuitController(BatchController):
    def __init__(self):
        super().__init__()
        from .experts.pure_pursuit import PurePursuit

        self.inner = PurePursuit()
        self.label = "pure_pursuit"
        self.settings = {"kind": "reference controller", "lookahead_m": self.inner.lookahead}

    def reset(self, vec, seeds):
        self.inner.reset()

    def act(self, obs, info, vec, active=None):
        return self._timed(lambda: self.inner.act(obs, info), len(obs["agent_pos"]))


class ExpertController(BatchController):
    """One privileged expert per env; it reads each env's true state."""

    def __init__(self, spec: str):
        super().__init__()
        from .experts import make_expert

        preference, _, option_text = spec.removeprefix("expert:").partition("@")
        options = _parse_overrides(option_text)
        self.experts = []
        self._make = lambda: make_expert("mppi", preference, **options)
        self._make()  # validates the preference and the options now
        self.label = spec
        self.settings = {"kind": "MPPI expert", "preference": preference, **options}

    def reset(self, vec, seeds):
        self.experts = [self._make() for _ in seeds]
        for e, env, seed in zip(self.experts, vec.envs, seeds):
            e.reset(env.unwrapped.privileged(), int(seed))

    def act(self, obs, info, vec, active=None):
        """`active` (bool per env): envs already done get a zero action without planning."""
        def plan():
            out = []
            for i, (e, env) in enumerate(zip(self.experts, vec.envs)):
                if active is not None and not active[i]:
                    out.append(np.zeros(2, dtype=np.float32))
                    continue
                o = {"pixels": {"costmap": obs["pixels"]["costmap"][i]}, "agent_pos": obs["agent_pos"][i],
                     "environment_state": obs["environment_state"][i]}
                inf = {k: v[i] for k, v in info.items() if not k.startswith("_") and isinstance(v, np.ndarray)}
                out.append(e.act(o, inf, env.unwrapped.privileged()))
            return np.stack(out)

        return self._timed(plan, len(self.experts) if active is None else int(np.sum(active)))


def _parse_overrides(text: str) -> dict:
    out = {}
    for item in filter(None, text.split(";")):
        if "=" not in item:
            raise ValueError(f"bad override {item!r} in a policy spec; expected key=value")
        k, v = item.split("=", 1)
        out[k.strip()] = _read_value(v.strip())
    return out


def _read_value(text: str):
    """A Python literal (16, 2.0, None, [1, 2]), else the value as a flag reads it (true, null),
    else the string itself (DDIM)."""
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        pass
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def check_checkpoint_folder(folder: str, known_types: list[str], name: str | None = None) -> None:
    """Why a folder's policy config failed to load, as a clear error: no config.json, not a policy
    config, or a policy type that no installed plugin registers (LeRobot says "not registered").
    `name` is what the user gave (a Hub id whose config.json came from the cache)."""
    config = Path(folder) / "config.json"
    try:
        policy_type = json.loads(config.read_text())["type"]
    except FileNotFoundError:
        raise ValueError(f"{folder!r} is a folder without config.json: not a LeRobot checkpoint (pretrained_model) folder") from None
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        raise ValueError(f"{config} is not a LeRobot policy config (JSON with a 'type'): {type(err).__name__}: {err}") from None
    if policy_type not in known_types:
        raise ValueError(
            f"policy type {policy_type!r} of {name or folder!r} is not available: is its plugin installed? LeRobot "
            f"imports plugins from installed packages named lerobot_policy_<name>; registered types: {known_types}"
        )


def hub_config_folder(repo_id: str) -> str | None:
    """The folder of a Hub model's config.json (from the Hub cache offline, or the Hub online),
    or None when the id does not resolve."""
    from huggingface_hub import hf_hub_download

    try:
        return str(Path(hf_hub_download(repo_id, "config.json")).parent)
    except Exception:  # noqa: BLE001 - not found, offline without a cache entry, bad id
        return None


def weights_fingerprint(policy) -> str:
    """sha256 (first 16 hex digits) of a policy's weights: tells runs of one label apart when
    the checkpoint behind a path was replaced between them."""
    import hashlib

    import torch

    digest = hashlib.sha256()
    for name, tensor in sorted(policy.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().flatten().view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()[:16]


class LeRobotController(BatchController):
    """A LeRobot checkpoint, run exactly as lerobot-eval runs it."""

    def __init__(self, spec: str, device: str = "cpu"):
        super().__init__()
        import torch
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors
        from lerobot.utils.import_utils import register_third_party_plugins

        register_third_party_plugins()
        path, _, override_text = spec.partition("@")
        overrides = _parse_overrides(override_text)
        try:
            cfg = PreTrainedConfig.from_pretrained(path)
        except Exception as err:  # noqa: BLE001 - lerobot/hf raise many kinds
            known = sorted(PreTrainedConfig.get_known_choices())
            folder = path if Path(path).is_dir() else hub_config_folder(path)
            if folder is None:
                raise ValueError(
                    f"cannot load a LeRobot policy from {path!r}: not a checkpoint folder, and not a Hub id "
                    f"that resolves offline or online ({type(err).__name__}: {err})"
                ) from err
            check_checkpoint_folder(folder, known, name=path)
            raise ValueError(f"cannot load the policy config of {path!r} ({type(err).__name__}: {err})") from err
        for k in overrides:
            if not hasattr(cfg, k):
                raise ValueError(f"policy {cfg.type!r} has no config field {k!r} (from spec {spec!r})")
        for k, v in decode_options(type(cfg), overrides, f"in spec {spec!r}").items():
            setattr(cfg, k, v)
        if overrides and hasattr(cfg, "__post_init__"):
            cfg.__post_init__()
        cfg.device = device
        try:
            policy_cls = get_policy_class(cfg.type)
        except Exception as err:  # noqa: BLE001
            raise ValueError(f"policy type {cfg.type!r} of {path!r} is not available: is its plugin installed? ({err})") from err
        self.policy = policy_cls.from_pretrained(path, config=cfg)
        self.policy.eval()
        self.pre, self.post = make_pre_post_processors(cfg, pretrained_path=path)
        self.torch = torch
        self.label = spec
        keys = ("type", "sampler", "noise_scheduler_type", "num_inference_steps", "num_train_timesteps",
                "guidance_scale", "sample_scale", "n_obs_steps", "horizon", "n_action_steps", "unet_size",
                "num_candidates", "candidate_check_steps", "candidate_margin", "consensus_samples")
        self.settings = {k: getattr(cfg, k) for k in keys if hasattr(cfg, k)}
        self.settings["path"] = path
        self.settings["weights_sha256"] = weights_fingerprint(self.policy)
        # LDP plans from an observation history given with its To axis (no internal queues
        # needed), so the benchmark can keep every env busy: a finished env starts the next
        # seed at once instead of idling until the slowest env of its wave ends.
        self.streams = cfg.type == "ldp"
        if self.streams:
            from collections import deque

            self._obs_keys = list(cfg.required_inputs())
            self.plan_every = cfg.n_action_steps
            self._history: dict[int, deque] = {}
            self._pending: dict[int, deque] = {}
            self._noise: dict[int, torch.Generator] = {}
            self._deque = deque

    def reset(self, vec, seeds):
        self.policy.reset()

    # ----- streaming (one slot per env, episodes start and end independently) -----
    def start_episode(self, slot: int, seed: int) -> None:
        """A new episode in `slot`. Its sampling noise comes from a generator seeded with the
        episode's seed, so the episode's plans do not depend on the batch it plans in."""
        self._history[slot] = self._deque(maxlen=self.policy.config.n_obs_steps)
        self._pending[slot] = self._deque()
        self._noise[slot] = self.torch.Generator().manual_seed(int(seed))

    def act_slots(self, slots: list[int], obs: dict, tasks: list[str]) -> np.ndarray:
        """Actions for the envs in `slots` (obs stacked in that order). Envs whose chunk is used
        up plan together in one batched call; the others pop their next queued action."""
        from lerobot.envs.utils import preprocess_observation

        batch = preprocess_observation(obs)
        batch["task"] = tasks
        batch = self.pre(batch)
        for row, slot in enumerate(slots):
            hist = self._history[slot]
            step = {k: batch[k][row] for k in self._obs_keys}
            while len(hist) < hist.maxlen - 1:  # a new episode: pad with its first observation
                hist.append(step)
            hist.append(step)
        planning = [s for s in slots if not self._pending[s]]
        if planning:
            stacked = {k: self.torch.stack([self.torch.stack([h[k] for h in self._history[s]]) for s in planning])
                       for k in self._obs_keys}
            t0 = time.perf_counter()
            with self.torch.inference_mode():
                chunk = self.policy.predict_action_chunk(  # (b, n_action_steps, A), normalised
                    stacked, generator=[self._noise[s] for s in planning])
            self.plan_times.append(time.perf_counter() - t0)
            self.plan_batch.append(len(planning))
            b, n, a = chunk.shape
            actions = self.post(chunk.reshape(b * n, a)).reshape(b, n, a).cpu().numpy()
            for s, acts in zip(planning, actions):
                self._pending[s].extend(acts)
        return np.stack([self._pending[s].popleft() for s in slots])

    def _queue_empty(self) -> bool:
        queues = getattr(self.policy, "_queues", None)
        if not queues or "action" not in queues:
            return True
        return len(queues["action"]) == 0

    def act(self, obs, info, vec, active=None):
        """LeRobot's eval semantics: the whole wave plans together, done envs included."""
        from lerobot.envs.utils import preprocess_observation

        batch = preprocess_observation(obs)
        batch["task"] = list(vec.call("task_description"))
        batch = self.pre(batch)
        planning = self._queue_empty()
        t0 = time.perf_counter()
        with self.torch.inference_mode():
            action = self.policy.select_action(batch)
        if planning:
            self.plan_times.append(time.perf_counter() - t0)
            self.plan_batch.append(len(obs["agent_pos"]))
        return self.post(action).cpu().numpy()


def make_controller(spec: str, device: str = "cpu") -> BatchController:
    if spec == "pure_pursuit":
        return PurePursuitController()
    if spec.startswith("expert:"):
        return ExpertController(spec)
    path = spec.partition("@")[0]
    if not Path(path).exists() and path.count("/") != 1:
        raise ValueError(
            f"unknown policy {spec!r}: expected 'pure_pursuit', 'expert:local', 'expert:global', "
            "a LeRobot checkpoint folder, or a Hub id 'owner/name'"
        )
    return LeRobotController(spec, device=device)
