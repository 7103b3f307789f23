"""`ldp-hub combine`: one table from several `ldp-hub benchmark` runs on the same split.

Expensive policies (LDP with DDPM-100) and cheap ones (experts) can run as separate benchmark
runs, on the same fixed test seeds, and still be reported in one table. The metrics are
recomputed from each run's episodes.csv with the benchmark's own formulas; wall times add up,
and planning medians are recomputed over the plans of all the runs of a row. With
--seeds_in_common=true every row keeps only the seeds that all runs played for its scenario
(a paired comparison on the same episodes). table.md opens with one success table (a row per
scenario, a column per policy, `--names` giving the columns short names), the form of the
README's and the model card's result tables. It closes with each later policy's planning time
per env in times the first policy's, at the batch sizes both played (metrics.plan_time_ratio).
Runs made with --gap_table=true give gaps.md too, summed over the runs of a row where all of
them counted gaps (like the plans, the counts are over all the seeds the runs played).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import draccus

from .benchmark import sim_options_note
from .gap_behaviour import GapCounts
from .gap_behaviour import markdown as gap_markdown
from .metrics import EpisodeResult, markdown_table, plan_medians, plan_ratio_table, summarize
from .paper import PAPER_LABEL, PAPER_LDP, PAPER_NOTE, paper_row


@dataclass
class CombineConfig:
    runs: list[str] = field(default_factory=list)  # benchmark output dirs (results.json + episodes.csv)
    output_dir: Path = Path("outputs/combined")
    seeds_in_common: bool = False
    names: list[str] = field(default_factory=list)  # column names of the policies, in order of first appearance


def _load_run(run: Path) -> tuple[dict, dict[tuple[str, str], list[EpisodeResult]]]:
    meta_path, csv_path = run / "results.json", run / "episodes.csv"
    for p in (meta_path, csv_path):
        if not p.is_file():
            raise ValueError(f"{run} is not a benchmark output: {p.name} is missing")
    meta = json.loads(meta_path.read_text())
    rows: dict[tuple[str, str], list[EpisodeResult]] = {}
    with open(csv_path, newline="") as f:
        for r in csv.DictReader(f):
            rows.setdefault((r["policy"], r["scenario"]), []).append(EpisodeResult(
                r["scenario"], int(r["seed"]), r["outcome"], float(r["time_s"]),
                float(r["path_length_m"]), float(r["shortest_path_length_m"]), r.get("first_move", "")))
    return meta, rows


def _pooled_plan_times(prev: dict, m: dict) -> dict:
    """Planning medians over the plans of both runs. Runs written before the benchmark kept every
    plan's time have only their own medians: those are listed per run, not merged into one."""
    if "plan_ms_all" in prev and "plan_ms_all" in m:
        times, batches = prev["plan_ms_all"] + m["plan_ms_all"], prev["plan_batch_all"] + m["plan_batch_all"]
        return {**plan_medians(times, batches), "plan_ms_all": times, "plan_batch_all": batches}
    pooled = {"plans": prev["plans"] + m["plans"]}
    for k in ("plan_ms_median", "plan_ms_per_env_median"):
        pooled[k] = None
        pooled[f"{k}_per_run"] = prev.get(f"{k}_per_run", [prev[k]]) + m.get(f"{k}_per_run", [m[k]])
    return pooled


def _pooled_gaps(prev: dict, m: dict) -> dict | None:
    """The gap counts of both runs summed; none where one of them ran without --gap_table."""
    if prev.get("gap_behaviour") is None or m.get("gap_behaviour") is None:
        return None
    return GapCounts.from_dict(prev["gap_behaviour"]).merged(GapCounts.from_dict(m["gap_behaviour"])).as_dict()


def combine(cfg: CombineConfig) -> dict:
    if not cfg.runs:
        raise ValueError("--runs is empty; give the output dirs of ldp-hub benchmark runs")
    runs = [(Path(r), *_load_run(Path(r))) for r in cfg.runs]
    splits = {meta["config"]["split"] for _, meta, _ in runs}
    if len(splits) != 1:
        raise ValueError(f"the runs use different splits {sorted(splits)}; combine runs of one split")
    sims = {str(run): meta["config"].get("sim_options") or {} for run, meta, _ in runs}
    if len({json.dumps(v, sort_keys=True) for v in sims.values()}) != 1:
        raise ValueError(f"the runs use different simulator options {sims}; combine runs of one simulator setting")
    sim_options = next(iter(sims.values()))
    episodes: dict[tuple[str, str], list[EpisodeResult]] = {}
    recorded: dict[tuple[str, str], dict] = {}
    for run, meta, rows in runs:
        for key, results in rows.items():
            m = {**meta["results"][key[0]][key[1]], "run": str(run)}
            if key in episodes:  # the same policy over more seeds: extend, never double-count
                overlap = {r.seed for r in episodes[key]} & {r.seed for r in results}
                if overlap:
                    raise ValueError(f"policy {key[0]!r} on {key[1]} played seeds {sorted(overlap)[:5]} in two runs "
                                     f"(second: {run})")
                prev = recorded[key]
                before, now = prev.get("settings") or {}, m.get("settings") or {}
                if before != now:
                    differ = sorted(k for k in before.keys() | now.keys() if before.get(k) != now.get(k))
                    raise ValueError(f"policy {key[0]!r} on {key[1]} ran with different settings {differ} in "
                                     f"{prev['run']} and {run}: a label may only merge runs of one setting")
                episodes[key] = sorted(episodes[key] + results, key=lambda r: r.seed)
                m = {**m, "run": f"{prev['run']} + {run}", "wall_s": prev["wall_s"] + m["wall_s"],
                     **_pooled_plan_times(prev, m), "gap_behaviour": _pooled_gaps(prev, m)}
            else:
                episodes[key] = results
            recorded[key] = m
    scenarios = list(dict.fromkeys(sc for _, sc in episodes))
    policies = list(dict.fromkeys(p for p, _ in episodes))
    if cfg.names and len(cfg.names) != len(policies):
        raise ValueError(f"--names has {len(cfg.names)} names for {len(policies)} policies {policies}")
    # Plans are not recorded per seed: the planning table gives the seeds that the runs played.
    played = {key: (min(r.seed for r in res), max(r.seed for r in res)) for key, res in episodes.items()}
    if cfg.seeds_in_common:
        for sc in scenarios:
            common = set.intersection(*({r.seed for r in res} for (p, s), res in episodes.items() if s == sc))
            for key in [k for k in episodes if k[1] == sc]:
                episodes[key] = [r for r in episodes[key] if r.seed in common]
    summary: dict = {}
    for (p, sc), results in episodes.items():
        m = summarize(results)
        m["seeds"] = [min(r.seed for r in results), max(r.seed for r in results)]
        m["episodes_played"] = len(results)
        for k in ("plan_ms_median", "plan_ms_per_env_median", "plan_ms_median_per_run",
                  "plan_ms_per_env_median_per_run", "plans", "wall_s", "settings", "run"):
            if k in recorded[(p, sc)]:
                m[k] = recorded[(p, sc)][k]
        if recorded[(p, sc)].get("gap_behaviour") is not None:
            m["gap_behaviour"] = recorded[(p, sc)]["gap_behaviour"]
        summary.setdefault(p, {})[sc] = m
    split = splits.pop()
    with_paper = split == "test"
    lines = [f"Split {split}; combined from {len(runs)} benchmark runs"
             + (" on the seeds all of them played" if cfg.seeds_in_common else "")
             + ". Rates: Wilson 95% intervals; time (successes only) and SPL: bootstrap 95% intervals."
             + sim_options_note(sim_options)
             + (" " + PAPER_NOTE if with_paper else ""), "",
             "### success % by scenario", "",
             success_table(summary, scenarios, policies, cfg.names or policies, with_paper), ""]
    for sc in scenarios:
        rows = {p: summary[p][sc] for p in policies if sc in summary[p]}
        reported = paper_row(sc, split)
        lines += [f"### {sc}", "", markdown_table(rows, title="policy"), *([reported] if reported else []), ""]
    lines += ["### planning time and wall time (over all the runs of a row, on all the seeds they played)", "",
              "| policy | scenario | seeds | plan ms (batch, median) | plan ms per env | wall s | run |", "|---|---|---|---|---|---|---|"]
    fmt = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731

    def plan_cell(m: dict, k: str) -> str:
        per_run = m.get(f"{k}_per_run")
        return fmt(m[k]) if per_run is None else " / ".join(map(fmt, per_run)) + " (per run)"

    for p in policies:
        for sc in scenarios:
            if sc in summary[p]:
                m = summary[p][sc]
                first, last = played[(p, sc)]
                lines.append(f"| {p} | {sc} | {first}..{last} | {plan_cell(m, 'plan_ms_median')} | "
                             f"{plan_cell(m, 'plan_ms_per_env_median')} | {fmt(m['wall_s'])} | {m['run']} |")
    ratio_table, ratios = plan_ratio_table(recorded, policies, scenarios, dict(zip(policies, cfg.names or policies)))
    for (p, sc), r in ratios.items():
        summary[p][sc]["plan_time_ratio_to_first"] = r
    if ratio_table:
        lines += ["", ratio_table]
    cfg.output_dir.mkdir(parents=True, exist_ok=True)
    (cfg.output_dir / "table.md").write_text("\n".join(lines) + "\n")
    gaps = {f"{p} / {sc}": GapCounts.from_dict(m["gap_behaviour"])
            for p in policies for sc, m in summary[p].items() if "gap_behaviour" in m}
    if gaps:
        (cfg.output_dir / "gaps.md").write_text(
            f"Split {split}; combined from {len(runs)} benchmark runs, every step of the seeds each row's runs "
            "played, measured before its action." + sim_options_note(sim_options) + "\n\n" + gap_markdown(gaps))
    (cfg.output_dir / "results.json").write_text(json.dumps({"runs": cfg.runs, "seeds_in_common": cfg.seeds_in_common,
                                                             "sim_options": sim_options,
                                                             "results": summary}, indent=2))
    return summary


def success_table(summary: dict, scenarios: list[str], policies: list[str], names: list[str],
                  with_paper: bool = False) -> str:
    """A row per scenario, a column per policy: success % [Wilson 95%], SPL and the episodes;
    `with_paper` adds the paper's reported LDP success as a last column."""
    columns = names + ([PAPER_LABEL] if with_paper else [])
    lines = ["| scenario | " + " | ".join(columns) + " |", "|---|" + "---|" * len(columns)]
    for sc in scenarios:
        cells = []
        for p in policies:
            m = summary[p].get(sc)
            if m is None:
                cells.append("-")
                continue
            lo, hi = m["success_ci"]
            cells.append(f"{100 * m['success']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}], SPL {m['spl']:.3f} (n {m['episodes']})")
        if with_paper:
            cells.append(f"{100 * PAPER_LDP[sc]['success']:.1f}" if sc in PAPER_LDP else "-")
        lines.append(f"| {sc} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    cfg = draccus.parse(CombineConfig, args=argv)
    combine(cfg)  # bad input raises ValueError: `ldp-hub` prints it, exit 2
    print((cfg.output_dir / "table.md").read_text())
    print(f"outputs in {cfg.output_dir.resolve()}")
    return 0
