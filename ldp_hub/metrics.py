"""The paper's navigation metrics, with confidence intervals.

Per scenario: success, collision and stuck rates (they sum to 1), mean time over successful
episodes, and SPL as Anderson et al. (2018) define it: mean over episodes of
S_i * l_i / max(p_i, l_i), with l_i the shortest feasible path length and p_i the travelled
length. (The original code used the next episode's start-goal distance and over-counted p.)
Rates get Wilson 95% intervals; time and SPL get percentile-bootstrap 95% intervals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

OUTCOMES = ("success", "collision", "stuck")


@dataclass(frozen=True)
class EpisodeResult:
    scenario: str
    seed: int
    outcome: str  # one of OUTCOMES
    time: float  # seconds
    path_length: float  # travelled, m
    shortest_path_length: float  # l, m

    def __post_init__(self):
        if self.outcome not in OUTCOMES:
            raise ValueError(f"outcome must be one of {OUTCOMES}, got {self.outcome!r}")


def outcome_of(info: dict) -> str:
    return "success" if info["is_success"] else "collision" if info["is_collision"] else "stuck"


def spl_terms(results: list[EpisodeResult]) -> np.ndarray:
    s = np.array([r.outcome == "success" for r in results], dtype=float)
    l = np.array([r.shortest_path_length for r in results])
    p = np.array([r.path_length for r in results])
    return s * l / np.maximum(np.maximum(p, l), 1e-12)


def wilson(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    if n == 0:
        return (math.nan, math.nan)
    phat = successes / n
    denom = 1 + z**2 / n
    centre = (phat + z**2 / (2 * n)) / denom
    half = z * math.sqrt(phat * (1 - phat) / n + z**2 / (4 * n**2)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def bootstrap_mean(values: np.ndarray, n_boot: int = 2000, seed: int = 0) -> tuple[float, float]:
    values = np.asarray(values, dtype=float)
    if len(values) == 0:
        return (math.nan, math.nan)
    rng = np.random.default_rng(seed)
    means = values[rng.integers(0, len(values), (n_boot, len(values)))].mean(axis=1)
    return (float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5)))


def summarize(results: list[EpisodeResult]) -> dict:
    """Metrics of one scenario: values and 95% intervals."""
    n = len(results)
    if n == 0:
        raise ValueError("no episodes to summarize")
    out: dict = {"episodes": n}
    for o in OUTCOMES:
        k = sum(r.outcome == o for r in results)
        out[o] = k / n
        out[f"{o}_ci"] = wilson(k, n)
    times = np.array([r.time for r in results if r.outcome == "success"])
    out["time"] = float(times.mean()) if len(times) else math.nan
    out["time_ci"] = bootstrap_mean(times)
    spl = spl_terms(results)
    out["spl"] = float(spl.mean())
    out["spl_ci"] = bootstrap_mean(spl)
    return out


def markdown_table(rows: dict[str, dict], title: str = "method") -> str:
    """Rows {name: summarize(...)} in the paper's format: Succ, Coll, Stuck (%), Time (s), SPL."""
    lines = [f"| {title} | Succ (%) | Coll (%) | Stuck (%) | Time (s) | SPL | n |", "|---|---|---|---|---|---|---|"]
    for name, m in rows.items():
        def pct(key):
            lo, hi = m[f"{key}_ci"]
            return f"{100 * m[key]:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"
        t = "-" if math.isnan(m["time"]) else f"{m['time']:.1f} [{m['time_ci'][0]:.1f}, {m['time_ci'][1]:.1f}]"
        spl = f"{m['spl']:.3f} [{m['spl_ci'][0]:.3f}, {m['spl_ci'][1]:.3f}]"
        lines.append(f"| {name} | {pct('success')} | {pct('collision')} | {pct('stuck')} | {t} | {spl} | {m['episodes']} |")
    return "\n".join(lines)


def plan_medians(plan_ms: list[float], plan_batch: list[int]) -> dict:
    """Median time of one planning call and per env planned (a call plans for `batch` envs)."""
    plan = np.array(plan_ms, dtype=float)
    batch = np.array(plan_batch, dtype=float) if plan_batch else np.ones(len(plan))
    return {"plan_ms_median": float(np.median(plan)) if len(plan) else None,
            "plan_ms_per_env_median": float(np.median(plan / batch)) if len(plan) else None,
            "plans": len(plan)}
