"""`ldp-hub`: the entry point refuses unknown commands and flag values of the wrong type with one
line naming the flag, before the command does anything."""

from __future__ import annotations

import pytest

from ldp_hub import cli
from ldp_hub.flags import use_strict_numbers


@pytest.mark.parametrize(
    "argv, message",
    [
        (["generate", "--episodes=2.0"], "ldp-hub generate: --episodes: Couldn't parse '2.0' into an int"),
        (["generate", "--first_slot=true"], "ldp-hub generate: --first_slot: Couldn't parse 'true' into a number (int)"),
        (["benchmark", "--episodes=abc"], "ldp-hub benchmark: --episodes: Couldn't parse 'abc' into an int"),
        (["generate", "--start_gap_below=true"], "Couldn't parse 'true' into a number (float)"),
        (["label-gaps", "--every=false"], "ldp-hub label-gaps: --every: Couldn't parse 'false' into a number (int)"),
    ],
)
def test_a_flag_of_the_wrong_type_is_refused_in_one_line(tmp_path, capsys, argv, message):
    out_dir = tmp_path / "out"
    flag = "--output_dir" if argv[0] != "generate" else "--root"
    # The scenario does not exist, so that a flag wrongly accepted fails at once instead of running.
    scenarios = [] if argv[0] == "label-gaps" else ["--scenarios=[nowhere]"]
    assert cli.main([*argv, *scenarios, f"{flag}={out_dir}"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out_dir.exists()


def test_booleans_are_refused_even_after_draccus_cached_its_decoders():
    """draccus caches the decoder of each type on first use; a fresh interpreter parses once
    before the strict decoders are registered, as a library user's process might."""
    import subprocess
    import sys

    code = (
        "import draccus\n"
        "from draccus.utils import DecodingError\n"
        "from ldp_hub.flags import use_strict_numbers\n"
        "from ldp_hub.generate import GenerateConfig\n"
        "assert draccus.parse(GenerateConfig, args=['--first_slot=true']).first_slot == 1  # draccus alone\n"
        "use_strict_numbers()\n"
        "assert draccus.parse(GenerateConfig, args=['--first_slot=2', '--start_gap_below=0.5']).first_slot == 2\n"
        "try:\n"
        "    draccus.parse(GenerateConfig, args=['--first_slot=true'])\n"
        "except DecodingError as err:\n"
        "    print('refused', err.key_path)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "refused ('first_slot',)" in proc.stdout


@pytest.mark.parametrize(
    "argv, message",
    [
        (["bench-env", "--scenarios=[forest]"], "ldp-hub bench-env: unknown scenario 'forest'"),
        (["bench-env", "--episodes=0"], "ldp-hub bench-env: --episodes must be positive, got 0"),
        (["probe-costmap", "--scenarios=[forest]"], "ldp-hub probe-costmap: unknown scenario(s) ['forest']"),
        (["demo", "--episodes=0"], "ldp-hub demo: --episodes and --dataset_episodes must be positive, got 0"),
    ],
)
def test_bad_input_is_one_line_on_stderr_and_exit_2(tmp_path, capsys, argv, message):
    assert cli.main([*argv, f"--output{'_dir' if argv[0] == 'demo' else ''}={tmp_path / 'out'}"]) == 2
    captured = capsys.readouterr()
    assert message in captured.err and "Traceback" not in captured.err
    assert not (tmp_path / "out").exists()


def test_unknown_command_and_no_command(capsys):
    assert cli.main(["train"]) == 2
    assert "unknown command 'train'" in capsys.readouterr().err
    assert cli.main([]) == 2
    assert "usage: ldp-hub <command>" in capsys.readouterr().out


def test_options_are_decoded_as_their_fields_types():
    from dataclasses import dataclass

    from ldp_hub.flags import decode_options

    @dataclass
    class Options:
        scale: float = 1.0
        steps: int = 5
        low: tuple[float, float] = (0.0, 0.0)
        floor: float | None = None

    decoded = decode_options(Options, {"scale": 2, "steps": 3, "low": [1, 2], "floor": None, "other": "x"}, "here")
    assert decoded == {"scale": 2.0, "steps": 3, "low": (1.0, 2.0), "floor": None, "other": "x"}
    assert isinstance(decoded["scale"], float) and isinstance(decoded["low"], tuple)
    with pytest.raises(ValueError, match=r"steps=True here: Couldn't parse 'true' into a number \(int\)"):
        decode_options(Options, {"steps": True}, "here")
    with pytest.raises(ValueError, match=r"floor='low' here"):
        decode_options(Options, {"floor": "low"}, "here")
