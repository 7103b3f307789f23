"""`ldp-hub <command> [--flag=value ...]`: one entry point, one module per command.

Each command module exposes `main(argv: list[str]) -> int` and parses its flags with draccus
from a config dataclass, as LeRobot's scripts do.
"""

from __future__ import annotations

import importlib
import logging
import sys

from draccus.utils import DecodingError

from .flags import use_strict_numbers

COMMANDS = {
    "demo": ("ldp_hub.demo", "the main job: data, evaluation and a report on embedded defaults"),
    "generate": ("ldp_hub.generate", "generate the expert dataset (LeRobotDataset v3)"),
    "push": ("ldp_hub.hub", "publish a generated dataset to the Hugging Face Hub"),
    "benchmark": ("ldp_hub.benchmark", "evaluate policies with the paper's metrics and protocol"),
    "combine": ("ldp_hub.combine", "one table from several benchmark runs on the same seeds"),
    "bench-env": ("ldp_hub.bench_env", "time env.step per scenario, split by component"),
    "bench-planner": ("ldp_hub.bench_planner", "time LDP planning per sampler and U-Net size"),
    "bench-generate": ("ldp_hub.bench_generate", "time dataset generation (episodes/min, peak memory)"),
    "label-gaps": ("ldp_hub.label_gaps", "the gap table of a generated dataset's labels, by replaying its episodes"),
    "probe-costmap": ("ldp_hub.probe_costmap", "linear probes: does a checkpoint's costmap feature tell the bumper gaps"),
}


def _usage() -> str:
    lines = ["usage: ldp-hub <command> [--flag=value ...]", "", "commands:"]
    lines += [f"  {name:<14} {help_}" for name, (_, help_) in COMMANDS.items()]
    lines.append("\n`ldp-hub <command> --help` lists a command's flags.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"ldp-hub: unknown command {name!r}; valid commands: {sorted(COMMANDS)}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    use_strict_numbers()
    try:
        return int(module.main(rest) or 0)
    except DecodingError as err:  # a flag's value of the wrong type: one line, not a traceback
        print(f"ldp-hub {name}: --{'.'.join(map(str, err.key_path))}: {err.message.strip()}", file=sys.stderr)
        return 2
    except ValueError as err:  # bad input the command refused (an unknown scenario, a bad value)
        print(f"ldp-hub {name}: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
