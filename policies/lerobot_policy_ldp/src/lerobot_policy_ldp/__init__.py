"""LDP (local diffusion planner) as a LeRobot policy plugin: `--policy.type=ldp`.

Importing the package registers the config; lerobot's factory then finds
`modeling_ldp.LdpPolicy` and `processor_ldp.make_ldp_pre_post_processors` by naming convention.
"""

from .configuration_ldp import LdpConfig

__version__ = "0.1.0"


def __getattr__(name: str):
    # Lazy: plugin discovery imports this package; torch/diffusers load only when the policy is used.
    if name == "LdpPolicy":
        from .modeling_ldp import LdpPolicy

        return LdpPolicy
    if name == "make_ldp_pre_post_processors":
        from .processor_ldp import make_ldp_pre_post_processors

        return make_ldp_pre_post_processors
    raise AttributeError(f"module 'lerobot_policy_ldp' has no attribute {name!r}")


__all__ = ["LdpConfig", "LdpPolicy", "make_ldp_pre_post_processors"]
