"""Experts that generate the LDP dataset.

`make_expert(kind, preference, **options)` builds one; kinds are listed in EXPERTS. The
pure-pursuit reference controller lives in `ldp_hub.experts.pure_pursuit` (imported only on
demand, so this package does not depend on it).
"""

from __future__ import annotations

from .base import GLOBAL_SWITCH_DISTANCE, GLOBAL_WAYPOINT, PREFERENCES, Expert, check_preference, preference_target
from .mppi import MPPIConfig, MPPIExpert

EXPERTS = {"mppi": MPPIExpert}


def make_expert(kind: str = "mppi", preference: str = "global", **options) -> Expert:
    if kind not in EXPERTS:
        raise ValueError(f"unknown expert {kind!r}; valid experts: {sorted(EXPERTS)}")
    return EXPERTS[kind](preference, **options)


__all__ = [
    "EXPERTS", "GLOBAL_SWITCH_DISTANCE", "GLOBAL_WAYPOINT", "PREFERENCES", "Expert", "MPPIConfig",
    "MPPIExpert", "check_preference", "make_expert", "preference_target",
]
