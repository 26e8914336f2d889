"""Inputs the loader accepts never crash or lie: each reproducer of issue 8 item 5, through the CLI.

Each bad value is one line on stderr naming the file and key, exit status 2, no traceback;
what passes the loader but still defeats the numerics is one line naming the command and the
scenario; a run that would not end stops on the plant's event budget; JSON is strict and no
number prints as -0.0.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import example, given
from hypothesis import strategies as st
from tolerances import NUMBER, negative_zeros

from pulsectl.cli import main
from pulsectl.commands.simulate import signed
from pulsectl.scenario import budget
from pulsectl.scenario.load import load_scenario

ROOT = Path(__file__).resolve().parents[2]
RIG_A_160 = ROOT / "scenarios" / "rig_a_gap160.toml"
SHIPPED = sorted((ROOT / "scenarios").glob("*.toml"))


def with_keys(tmp_path: Path, edits: dict[str, str], base: Path = RIG_A_160) -> Path:
    """A copy of ``base`` with ``{"section.key": "TOML value"}`` set (the key added where absent)."""
    lines = base.read_text(encoding="utf-8").splitlines()
    for dotted, value in edits.items():
        section, key = dotted.split(".")
        header = next((i for i, line in enumerate(lines) if line.startswith(f"[{section}]")), None)
        if header is None:
            lines += [f"[{section}]", f"{key} = {value}"]
            continue
        end = next((i for i in range(header + 1, len(lines)) if lines[i].startswith("[")), len(lines))
        hit = next((i for i in range(header + 1, end) if re.match(rf"{key}\s*=", lines[i])), None)
        if hit is None:
            lines.insert(header + 1, f"{key} = {value}")
        else:
            lines[hit] = f"{key} = {value}"
    path = tmp_path / "scenario.toml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def run_main(capsys, argv: list[str]) -> tuple[int, str, str]:
    status = main(argv)
    out, err = capsys.readouterr()
    return status, out, err


def assert_one_line_error(status: int, err: str, *needles: str) -> None:
    assert status == 2, err
    assert "Traceback" not in err and "Warning" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("pulsectl: error: "), err
    for needle in needles:
        assert needle in lines[0], (needle, err)


# -- rejected at load time, naming the key -------------------------------------------------------

REPRODUCERS = {
    # ModelError traceback in simulate: the fill's mass overflowed to inf.
    "fill_volume": ({"silo.fill_volume": '"1e306 m^3"'}, "[silo] fill_volume must be <"),
    # "Eq. 14 did not converge": air denser than the particles.
    "air_density": ({"air.density": '"1e308 kg/m^3"'}, "[air] density must be < the particle density"),
    # RuntimeError with ramps: an infinite frequency (already), and one whose acceleration overflows.
    "frequency_inf": (
        {"drive.frequency": '"1.8e308 Hz"', "drive.ramp_up": '"3 s"', "drive.ramp_down": '"3 s"'},
        "[drive] frequency must be a finite frequency",
    ),
    "frequency_acceleration": (
        {"drive.frequency": '"1e200 Hz"', "drive.ramp_up": '"3 s"', "drive.ramp_down": '"3 s"'},
        "[drive] frequency must keep the peak acceleration",
    ),
    # OverflowError: round(level / 1e-309).
    "level_resolution": (
        {"sensors.level_noise": "0.1", "sensors.level_resolution": "1e-309"},
        "[sensors] level_resolution must be 0 (none) or >=",
    ),
    # The same overflow on the load cells: 1877.5 kg / 1e-320 kg.
    "mass_resolution": (
        {"sensors.mass_noise": '"1 kg"', "sensors.mass_resolution": '"1e-320 kg"'},
        "[sensors] mass_resolution must be 0 (none) or >=",
    ),
    # "hopper_volume_m3": Infinity: tan(1e-308 deg) is subnormal, the frustum infinite.
    "half_angle": ({"hopper.half_angle": '"1e-308 deg"'}, "[hopper] half_angle must be >"),
    # Hangs (memory +40 MB/s): a pulse period of 1 ns, 1 ns samples.
    "t_op": ({"control.t_op": '"1e-9 s"', "control.t_idle": '"0 s"'}, "[control] t_op + t_idle must be >="),
    "sample_interval": (
        {"simulation.sample_interval": '"1e-9 s"'},
        "[simulation] sample_interval must be >=",
    ),
}


@pytest.mark.parametrize("command", ["simulate", "design"])
@pytest.mark.parametrize("case", sorted(REPRODUCERS))
def test_reproducer_is_one_line_naming_the_key(tmp_path, capsys, case, command):
    edits, message = REPRODUCERS[case]
    path = with_keys(tmp_path, edits)
    status, out, err = run_main(capsys, [command, str(path), "--json"])
    assert_one_line_error(status, err, f"{path}: {message}")
    assert out == ""


def test_the_bounds_come_from_independent_numbers(tmp_path, capsys):
    """The stated limits: ρ_s = ρ_b/(1 − ε) = 751/0.278 kg/m³; 3600 s over 2e6 rows; 4 rows a cycle."""
    status, _, err = run_main(capsys, ["design", str(with_keys(tmp_path, REPRODUCERS["air_density"][0]))])
    assert status == 2
    limit = float(re.search(r"= ([0-9.e+]+) kg/m\^3", err).group(1))
    assert limit == pytest.approx(751.0 / (1.0 - 0.722), rel=1e-5)
    status, _, err = run_main(capsys, ["design", str(with_keys(tmp_path, REPRODUCERS["sample_interval"][0]))])
    assert status == 2
    assert f">= {3600.0 / budget.MAX_TRACE_ROWS:g} s" in err
    status, _, err = run_main(capsys, ["design", str(with_keys(tmp_path, REPRODUCERS["t_op"][0]))])
    assert f">= {4 * 3600.0 / budget.MAX_TRACE_ROWS:g} s" in err


def test_just_inside_the_bounds_loads_and_designs(tmp_path, capsys):
    """The bounds reject only what they must: values just inside them give a finite design."""
    edits = {
        "air.density": '"2700 kg/m^3"',  # just below ρ_s = 2701.4 kg/m³
        "sensors.level_noise": "0.1",
        "sensors.level_resolution": "2.3e-16",
        "control.t_op": '"8 ms"',
        "control.t_idle": '"0 s"',  # 8 ms >= 7.2 ms
        "simulation.sample_interval": '"2 ms"',  # 3600 s / 2 ms = 1.8e6 rows <= 2e6
    }
    status, out, err = run_main(capsys, ["design", str(with_keys(tmp_path, edits)), "--json"])
    assert status == 0, err
    json.loads(out, parse_constant=_no_constant)


# -- past the loader: the numerics fail, the CLI says so in one line --------------------------------


def test_a_numeric_failure_past_the_loader_is_one_line(tmp_path, capsys):
    """1e100 Hz on 3 s ramps: finite acceleration, but brentq cannot converge on such a ramp."""
    path = with_keys(
        tmp_path, {"drive.frequency": '"1e100 Hz"', "drive.ramp_up": '"3 s"', "drive.ramp_down": '"3 s"'}
    )
    status, _, err = run_main(capsys, ["simulate", str(path), "--until", "200 s"])
    assert_one_line_error(status, err, f"simulate {path}: the model could not compute this scenario")


def test_debug_logs_the_traceback_of_a_numeric_failure(tmp_path, capsys, caplog):
    """--debug: the same line, and the exception with its traceback logged (the cause kept)."""
    path = with_keys(
        tmp_path, {"drive.frequency": '"1e100 Hz"', "drive.ramp_up": '"3 s"', "drive.ramp_down": '"3 s"'}
    )
    status, _, err = run_main(capsys, ["--debug", "simulate", str(path), "--until", "200 s"])
    assert status == 2 and "the model could not compute" in err
    failed = [r for r in caplog.records if r.exc_info and "simulate failed" in r.getMessage()]
    assert failed, caplog.records
    exc = failed[0].exc_info[1]
    assert isinstance(exc, RuntimeError) and failed[0].exc_info[2] is not None
    assert exc.__cause__ is not None  # SimPy's copy, caused by scipy's original


# -- a run that would not end ----------------------------------------------------------------------


def test_tiny_volume_in_schedule_mode_is_refused_before_the_run(tmp_path, capsys):
    """1e-9 m³ below the gap: Eqs. 33-34 give a period of microseconds; the run is refused up front."""
    path = with_keys(tmp_path, {"hopper.volume_below_gap": '"1e-9 m^3"'})
    status, out, err = run_main(capsys, ["simulate", str(path)])
    assert_one_line_error(status, err, f"{path}: [hopper] volume_below_gap = 1e-09 m^3 gives the Eqs. 33-34")
    assert out == ""


def test_tiny_volume_in_level_mode_stops_on_the_event_budget(tmp_path):
    """Level mode cannot be sized up front: the plant's event budget stops it, status event_budget.

    A subprocess with a timeout is the "does not hang" bound (today it stops within seconds).
    """
    path = with_keys(tmp_path, {"hopper.volume_below_gap": '"1e-9 m^3"', "control.mode": '"level"'})
    proc = subprocess.run(
        [sys.executable, "-m", "pulsectl", "simulate", str(path), "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert_one_line_error(proc.returncode, proc.stderr, f"{path}: stopped: the plant made", "a second")
    summary = json.loads(proc.stdout, parse_constant=_no_constant)
    assert summary["status"] == "event_budget"
    # The budget is a rate: more than 1000 events a simulated second, once past 10 000 events.
    assert summary["events"] >= 10_000
    assert summary["events"] > 1000.0 * summary["duration_s"]
    assert summary["mass_balance_error_kg"] == pytest.approx(0.0, abs=1e-9 * summary["initial_mass_kg"])


# -- strict JSON, no -0.0 ----------------------------------------------------------------------


def _no_constant(name: str):
    raise AssertionError(f"non-strict JSON constant {name}")


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_design_json_is_strict_for_every_shipped_scenario(capsys, path):
    status, out, err = run_main(capsys, ["design", str(path), "--json"])
    assert status == 0, err
    assert not negative_zeros(json.loads(out, parse_constant=_no_constant))


def test_bridged_outlet_prints_no_negative_zero(tmp_path, capsys):
    """rig A 160 mm with a 50 mm outlet, which bridges: nothing is discharged, and it says 0, not -0."""
    path = with_keys(tmp_path, {"hopper.outlet_width": '"50 mm"', "simulation.until": '"600 s"'})
    status, text, err = run_main(capsys, ["simulate", str(path), "--no-progress"])
    assert status == 0, err
    status, out, err = run_main(capsys, ["simulate", str(path), "--json", "--no-progress"])
    assert status == 0, err
    summary = json.loads(out, parse_constant=_no_constant)
    assert summary["discharged_kg"] == 0.0 and math.copysign(1.0, summary["discharged_kg"]) == 1.0
    assert summary["mean_throughput_kg_s"] == 0.0
    assert not negative_zeros(summary), summary
    # The printed numbers, not the paths: pytest's own directory is ".../pytest-0/..." on a fresh machine.
    numbers = NUMBER.findall(text.replace(str(path), "SCENARIO").replace(str(tmp_path), "TMP"))
    assert numbers and not [n for n in numbers if float(n) == 0.0 and n.startswith("-")], text
    assert re.search(r"discharged\s+0\.0 of", text), text


class _InterruptImport:
    """A meta-path finder that raises KeyboardInterrupt on importing one module, as a Ctrl-C would."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.asked = 0

    def find_spec(self, fullname, path=None, target=None):
        if fullname == self.name:
            self.asked += 1
            raise KeyboardInterrupt
        return None


def _console_script_target():
    """The function the installed ``pulsectl`` command calls, as pyproject.toml names it."""
    import importlib
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    module, _, function = project["scripts"]["pulsectl"].partition(":")
    return getattr(importlib.import_module(module), function)


def test_ctrl_c_while_the_command_imports_is_one_line_and_status_130(monkeypatch, capsys):
    target = _console_script_target()
    finder = _InterruptImport("pulsectl.cli")
    monkeypatch.delitem(sys.modules, "pulsectl.cli")
    monkeypatch.setattr(sys, "meta_path", [finder, *sys.meta_path])
    from pulsectl.commands.options import EXIT_INTERRUPTED

    assert target() == EXIT_INTERRUPTED
    assert finder.asked == 1  # the import was really attempted, and interrupted
    assert capsys.readouterr().err == "pulsectl: interrupted\n"


def test_after_a_run_stopped_by_a_signal_the_console_script_lets_the_next_ones_go(monkeypatch):
    """A second SIGTERM (GNU timeout's to the group) that comes while the interpreter shuts down
    after a stopped run must not kill the process with the default action (exit -15, not 130)."""
    import signal

    import pulsectl.cli
    from pulsectl.commands.options import EXIT_INTERRUPTED

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        monkeypatch.setattr(pulsectl.cli, "main", lambda: 0)
        assert _console_script_target()() == 0
        assert {s: signal.getsignal(s) for s in before} == before  # a normal end changes nothing
        monkeypatch.setattr(pulsectl.cli, "main", lambda: EXIT_INTERRUPTED)
        assert _console_script_target()() == EXIT_INTERRUPTED
        assert [signal.getsignal(s) for s in before] == [signal.SIG_IGN, signal.SIG_IGN]
    finally:
        for signum, handler in before.items():
            signal.signal(signum, handler)


def test_the_console_script_runs_the_command_line(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["pulsectl", "design", str(RIG_A_160), "--json"])
    assert _console_script_target()() == 0
    design = json.loads(capsys.readouterr().out)
    # Eq. 33 for rig A at 160 mm, by hand: t_op = psi_max·rho_b·V/(m_I − m_II)
    surplus = design["gap"]["mass_flow_kg_s"] - design["outlet"]["mass_flow_kg_s"]
    expected = 0.8 * 751 * design["hopper_volume_m3"] / surplus
    assert design["t_op_s"] == pytest.approx(expected, rel=1e-9)


@given(value=st.floats(min_value=-1e6, max_value=1e6, allow_nan=False), digits=st.integers(0, 4))
@example(value=-0.0004, digits=1)  # the CAN loop's rig A run: 0.04 % below the closed form
@example(value=-0.0, digits=3)
def test_signed_figures_read_back_and_are_never_negative_zero(value, digits):
    """The signed deviations of `simulate` (throughput against the design, margin to Ψ_max)."""
    text = signed(value, digits)
    assert text[0] in "+-" and not re.fullmatch(r"-0(\.0*)?", text), text
    assert float(text) == pytest.approx(value, abs=0.5 * 10.0**-digits + 1e-9 * abs(value))
    assert (text[0] == "-") == (float(text) < 0.0)


_OUT_COMMANDS = {
    "tune": ["tune", str(RIG_A_160)],
    "sweep": ["sweep", str(RIG_A_160), "--vary", "hopper.gap_width=100mm,160mm"],
    "calibrate": [
        "calibrate",
        str(RIG_A_160),
        "--data",
        str(ROOT / "scenarios" / "data" / "rig_a_cycle_times.csv"),
        "--fit",
        "hopper.volume_below_gap",
    ],
    "truths": ["simulate", str(ROOT / "scenarios" / "rig_a_gap160_ramps3s_uncertain.toml"), "--truths", "2"],
}


@pytest.mark.parametrize("command", sorted(_OUT_COMMANDS))
def test_an_out_that_is_a_file_is_one_line_naming_out(tmp_path, capsys, command):
    """`--out README.md` (a file) was '[Errno 17] File exists' without the option for tune and sweep."""
    target = tmp_path / "notes.txt"
    target.write_text("mine", encoding="utf-8")
    status, _, err = run_main(capsys, [*_OUT_COMMANDS[command], "--out", str(target)])
    assert status == 2 and err == f"pulsectl: error: --out {target}: is a file, not a directory\n", err
    assert target.read_text(encoding="utf-8") == "mine"
    status, _, err = run_main(capsys, [*_OUT_COMMANDS[command], "--out="])
    assert status == 2 and err == "pulsectl: error: --out must name a directory, got the empty string\n", err
    blocked = target / "run"  # below a file: the folder cannot be made
    status, _, err = run_main(capsys, [*_OUT_COMMANDS[command], "--out", str(blocked)])
    assert status == 2 and err.startswith(f"pulsectl: error: --out {blocked}: cannot make the directory: ")
    assert err.count("\n") == 1


def test_an_out_that_is_missing_is_made_with_its_parents(tmp_path, capsys):
    out_dir = tmp_path / "a" / "b"
    status, _, err = run_main(capsys, [*_OUT_COMMANDS["calibrate"], "--out", str(out_dir)])
    assert status == 0, err
    fitted = load_scenario(out_dir / "calibrated.toml")  # the fit's scenario, loadable
    result = json.loads((out_dir / "calibration.json").read_text(encoding="utf-8"))
    value = result["parameters"]["hopper.volume_below_gap"]["value"]
    assert fitted.hopper.volume_below_gap_m3 == pytest.approx(value, rel=1e-9)
    assert value < 0.0444  # the data's hidden volume is 0.030 m³, below the frustum's 0.0444 m³
