"""How a policy drives next to an obstacle: the benchmark's `--gap_table=true`.

Before every step the benchmark measures the gap between each bumper and the nearest laser
hit in the footprint's swath (lerobot_env_ldp.sim.sensors.bumper_gaps) and counts, per bin of
the gap, the steps and those that drive towards it: reversing (v < -MOVING) with the rear
gap in the bin, driving forward (v > MOVING) with the front gap in it. An expert stops backing
up as the rear gap closes; a policy whose share does not fall with the gap does not see it.
It also counts the reversing steps by the step of the episode: a start faces a random heading,
so the expert backs up in about half of its first steps, and a policy must tell from its
costmap when the rear is clear.
"""

from __future__ import annotations

import numpy as np

from lerobot_env_ldp.sim.sensors import GAP_CAP

GAP_EDGES = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.7, GAP_CAP)  # m; the last bin holds the capped gaps too
MOVING = 0.05  # m/s: slower counts as standing
STEP_EDGES = (0, 1, 3, 10, 30)  # the episode's step (0: the first action); the last bin is open


def gap_bin(gap: float) -> int:
    return min(int(np.searchsorted(GAP_EDGES, gap, side="right")) - 1, len(GAP_EDGES) - 2)


def step_bin(step: int) -> int:
    return int(np.searchsorted(STEP_EDGES, step, side="right")) - 1


SIDES = ("behind", "ahead")


class GapCounts:
    """counts[side, gap bin] = (steps, steps moving towards the gap), side in SIDES order;
    by_step[step bin] = (steps, reversing steps)."""

    def __init__(self):
        self.counts = np.zeros((len(SIDES), len(GAP_EDGES) - 1, 2), dtype=np.int64)
        self.by_step = np.zeros((len(STEP_EDGES), 2), dtype=np.int64)

    def add(self, env, action: np.ndarray) -> None:
        """Count one step of `env` (a LDPNavEnv, before it steps) with `action` = (v, steering)."""
        behind, ahead = env.bumper_gaps()
        v = float(action[0])
        for k, (gap, towards) in enumerate(((behind, v < -MOVING), (ahead, v > MOVING))):
            self.counts[k, gap_bin(gap)] += (1, int(towards))
        self.by_step[step_bin(env.steps)] += (1, int(v < -MOVING))

    def merged(self, other: "GapCounts") -> "GapCounts":
        out = GapCounts()
        out.counts = self.counts + other.counts
        out.by_step = self.by_step + other.by_step
        return out

    @classmethod
    def from_dict(cls, d: dict) -> "GapCounts":
        """The inverse of as_dict (results.json "gap_behaviour"), for `ldp-hub combine`."""
        if list(d["gap_edges_m"]) != list(GAP_EDGES):
            raise ValueError(f"gap_behaviour has bin edges {d['gap_edges_m']}, expected {list(GAP_EDGES)}")
        if list(d.get("step_edges", [])) != list(STEP_EDGES):
            raise ValueError(f"gap_behaviour has step bin edges {d.get('step_edges')}, expected {list(STEP_EDGES)} "
                             "(a run of an older ldp-hub without the counts by step: rerun it)")
        out = cls()
        for k, (side, word) in enumerate(zip(SIDES, ("reversing", "forward"))):
            out.counts[k] = [(b["steps"], b[word]) for b in d[side]]
        out.by_step[:] = [(b["steps"], b["reversing"]) for b in d["by_step"]]
        return out

    def as_dict(self) -> dict:
        out = {"gap_edges_m": list(GAP_EDGES), "moving_m_s": MOVING}
        for k, (side, word) in enumerate(zip(SIDES, ("reversing", "forward"))):
            out[side] = [{"steps": int(n), word: int(m), "share": m / n if n else None} for n, m in self.counts[k]]
        out["step_edges"] = list(STEP_EDGES)
        out["by_step"] = [{"steps": int(n), "reversing": int(m), "share": m / n if n else None} for n, m in self.by_step]
        return out


def markdown(rows: dict[str, GapCounts]) -> str:
    """One table per side and one by the episode's step: a row per label (policy / scenario), a
    column per bin with the share of steps moving towards the gap (reversing, by step) and, in
    brackets, the steps in the bin."""
    gap_bins = [f"{lo:.1f}-{hi:.1f}" for lo, hi in zip(GAP_EDGES[:-1], GAP_EDGES[1:])]
    gap_bins[-1] = f"{GAP_EDGES[-2]:.1f}+"
    step_bins = [str(lo) if hi == lo + 1 else f"{lo}-{hi - 1}" for lo, hi in zip(STEP_EDGES[:-1], STEP_EDGES[1:])]
    step_bins.append(f"{STEP_EDGES[-1]}+")
    tables = (("Share of steps reversing, by the gap behind the rear bumper (m)", gap_bins, lambda c: c.counts[0]),
              ("Share of steps driving forward, by the gap ahead of the front bumper (m)", gap_bins, lambda c: c.counts[1]),
              ("Share of steps reversing, by the step of the episode (0: the first action)", step_bins,
               lambda c: c.by_step))
    parts = []
    for title, bins, counts_of in tables:
        lines = [f"#### {title}", "", "| policy / scenario | " + " | ".join(bins) + " |",
                 "|---|" + "---|" * len(bins)]
        for label, counts in rows.items():
            cells = [f"{m / n:.2f} ({n})" if n else "- (0)" for n, m in counts_of(counts)]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        parts.append("\n".join(lines))
    return "\n\n".join(parts) + "\n"
