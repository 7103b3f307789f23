"""The paper's reported LDP results, shown beside measured rows on the test split.

Table "Performance of Different Methods" of the paper, LDP trained on the mixed-scenario data
(the last value of each triple; zigzag is unseen in training), evaluated there on 1000 episodes
per scenario. The paper gives no intervals. Its SPL came from the original implementation's
defective formula (the next episode's start-goal distance, the path over-counted by 12%), so it
is not comparable with the SPL measured here.
"""

from __future__ import annotations

PAPER_LDP = {
    "static": {"success": 0.957, "collision": 0.014, "stuck": 0.029, "time": 23.636, "spl": 0.654},
    "dynamic": {"success": 0.755, "collision": 0.238, "stuck": 0.007, "time": 20.943, "spl": 0.536},
    "maze": {"success": 0.930, "collision": 0.058, "stuck": 0.012, "time": 19.163, "spl": 0.631},
    "zigzag": {"success": 0.720, "collision": 0.267, "stuck": 0.013, "time": 22.264, "spl": 0.510},
}
PAPER_EPISODES = 1000
PAPER_LABEL = "paper's LDP (reported)"


def paper_row(scenario: str, split: str) -> str | None:
    """A row of `metrics.markdown_table` for the paper's LDP in `scenario`; None off the test
    split (the paper's figures are test results) or for a scenario it does not report."""
    m = PAPER_LDP.get(scenario) if split == "test" else None
    if m is None:
        return None
    return (f"| {PAPER_LABEL} | {100 * m['success']:.1f} | {100 * m['collision']:.1f} | {100 * m['stuck']:.1f} | "
            f"{m['time']:.1f} | {m['spl']:.3f}* | {PAPER_EPISODES} |")


PAPER_NOTE = ("The paper's LDP row is reported, not measured here (no intervals); its SPL (*) came from the "
              "original's defective formula and is not comparable.")
