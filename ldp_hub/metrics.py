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
    first_move: str = ""  # "forward", "reverse" or "standing": the first action along the start heading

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


def plan_time_ratio(base_ms: list[float], base_batch: list[int], ms: list[float], batch: list[int],
                    min_plans: int = 3) -> dict | None:
    """How many times the base's planning time per env another policy takes, at equal batch sizes.

    A median per env over all plans depends on how often each batch size came up (a wave's batch
    shrinks as its episodes end, and a small batch costs more per env), and slower policies play
    more small batches. So the ratio is taken per batch size that both played at least
    `min_plans` times, and reported as the median (and range) over those sizes. None when no
    batch size qualifies.
    """
    def per_env_by_batch(times, batches):
        grouped: dict[int, list[float]] = {}
        for t, b in zip(times, batches):
            grouped.setdefault(int(b), []).append(t / b)
        return {b: float(np.median(v)) for b, v in grouped.items() if len(v) >= min_plans}

    base, other = per_env_by_batch(base_ms, base_batch), per_env_by_batch(ms, batch)
    ratios = [other[b] / base[b] for b in sorted(base.keys() & other.keys())]
    if not ratios:
        return None
    return {"median": float(np.median(ratios)), "low": min(ratios), "high": max(ratios), "batch_sizes": len(ratios)}


def format_times(x: float) -> str:
    """A planning-time ratio as printed: one decimal from 1x up, two significant digits below
    (a controller can plan 1000x faster than the first policy)."""
    return f"{x:.1f}" if x >= 1 else f"{x:.2g}"


def plan_ratio_table(plans: dict[tuple[str, str], dict], policies: list[str], scenarios: list[str],
                     names: dict[str, str]) -> tuple[str, dict]:
    """Markdown table of plan_time_ratio against the first policy, per later policy and scenario,
    from {(policy, scenario): {"plan_ms_all": [...], "plan_batch_all": [...]}}; also the ratios
    {(policy, scenario): ratio}. Empty where no ratio can be taken (plans unrecorded, no shared batch size)."""
    base, ratios = policies[0], {}
    for p in policies[1:]:
        for sc in scenarios:
            a, b = plans.get((base, sc), {}), plans.get((p, sc), {})
            if "plan_ms_all" in a and "plan_ms_all" in b:
                r = plan_time_ratio(a["plan_ms_all"], a["plan_batch_all"], b["plan_ms_all"], b["plan_batch_all"])
                if r is not None:
                    ratios[(p, sc)] = r
    if not ratios:
        return "", ratios
    lines = [f"### planning time per env, in times {names[base]}'s, at equal batch sizes", "",
             "| policy | scenario | x (median over batch sizes) | range | batch sizes |", "|---|---|---|---|---|"]
    lines += [f"| {names[p]} | {sc} | {format_times(r['median'])} | {format_times(r['low'])}-{format_times(r['high'])} | "
              f"{r['batch_sizes']} |"
              for (p, sc), r in ratios.items()]
    return "\n".join(lines) + "\n", ratios
