"""``--help`` of every command and benchmark shows each option's default; bus flags say what pulsectl does."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
from benchmark_modules import load_benchmark

from pulsectl.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[2]
BENCHMARKS = sorted((ROOT / "benchmarks").glob("bench_*.py"))


def has_a_default(action: argparse.Action) -> bool:
    """The test's own rule: a default that is not None, not False, not an empty list, not suppressed."""
    d = action.default
    return not (d is None or d is False or d is argparse.SUPPRESS or (isinstance(d, list) and not d))


def commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {"pulsectl": parser, **{f"pulsectl {n}": p for n, p in sub.choices.items()}}


def benchmark_parser(path: Path) -> argparse.ArgumentParser:
    return load_benchmark(path.stem).build_parser()


def assert_defaults_shown(parser: argparse.ArgumentParser) -> int:
    text = " ".join(parser.format_help().split())
    options = [a for a in parser._actions if a.option_strings and has_a_default(a)]
    for action in options:
        assert f"(default: {action.default})" in text, (action.option_strings, action.default)
    return len(options)


def test_every_sub_command_shows_every_default():
    parsers = commands()
    assert {"pulsectl design", "pulsectl simulate", "pulsectl plant", "pulsectl controller"} <= set(parsers)
    shown = {name: assert_defaults_shown(p) for name, p in parsers.items()}
    # The walk reaches the options the issue named: --report-every, -c, -i, tune's --grid.
    assert shown["pulsectl plant"] >= 3 and shown["pulsectl tune"] >= 4


@pytest.mark.parametrize("path", BENCHMARKS, ids=lambda p: p.name)
def test_every_benchmark_shows_every_default(path):
    assert assert_defaults_shown(benchmark_parser(path)) >= 1


def test_bench_can_minutes_help_has_its_unit_and_default():
    text = " ".join(benchmark_parser(ROOT / "benchmarks" / "bench_can.py").format_help().split())
    assert "--minutes MINUTES length of the real-time run (b), in min (default: 3.0)" in text


@pytest.mark.parametrize("node", ["plant", "controller"])
def test_node_interface_help_says_configuration_files_are_not_read(node):
    text = " ".join(commands()[f"pulsectl {node}"].format_help().split())
    assert "fall back to reading from configuration files" not in text
    assert "configuration files (~/.canrc, CAN_INTERFACE, ...) are not read (default: virtual)" in text
    assert "--report-every TIME period of the status lines on stderr (with -v), a time with its unit" in text
    assert 'e.g. "1 min" (default: 5 s)' in text


def test_help_exits_0_and_prints_to_stdout(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["plant", "--help"])
    assert exc.value.code == 0
    assert "(default: pulsectl)" in " ".join(capsys.readouterr().out.split())


@pytest.mark.parametrize(
    ("argv", "hint"),
    [
        # A close misspelling of one of the command's options names it.
        (["simulate", "scenarios/rig_a_gap160.toml", "--output", "x"], "--output: did you mean --out?"),
        # A command's option given before the command says where it goes.
        (["--json", "design", "scenarios/rig_a_gap160.toml"], "--json is an option of design: it goes after"),
    ],
)
def test_an_unrecognized_option_gets_a_hint(argv, hint, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    err = capsys.readouterr().err.splitlines()
    assert err[-1].startswith("pulsectl: error: unrecognized arguments:") and hint in err[-1]


def test_an_option_far_from_every_one_gets_no_guess(capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    with pytest.raises(SystemExit):
        main(["design", "scenarios/rig_a_gap160.toml", "--zzzzzz"])
    assert capsys.readouterr().err.splitlines()[-1] == "pulsectl: error: unrecognized arguments: --zzzzzz"
