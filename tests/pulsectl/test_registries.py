"""A new control mode and a new bus profile are one class and one registry entry each.

Each is registered here, in the test, and run end to end through the commands, as a user's own
mode or profile would be: nothing else of pulsectl is edited for them. (Two edits stay optional: a
new mode may be given a name in the DBC's CS_Mode table, else it goes out as ``other``; a profile
that wants more options adds them through its own ``add_arguments``.)
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from pulsectl.canbus.loop import CanLoop
from pulsectl.canbus.profiles import PROFILES, DbcProfile, register_profile
from pulsectl.cli import EXIT_ERROR, main
from pulsectl.control.contract import Controller
from pulsectl.control.controller import DriveCommand
from pulsectl.control.modes import MODES, register_mode

ROOT = Path(__file__).resolve().parents[2]
RIG_A_160 = ROOT / "scenarios" / "rig_a_gap160.toml"
ON_S, OFF_S = 4.0, 6.0


class Blink:
    """A mode of one's own: run ``ON_S``, rest ``OFF_S``, on time alone; the Controller surface only."""

    needs_sensors = False
    sampled_sensors = False

    def __init__(self, mode: str, frequency_hz: float) -> None:
        self.mode = mode
        self.phase = "stopped"
        self.cycles = 0
        self.reason = "not started"
        self.alarm = "none"
        self.command = DriveCommand(False, frequency_hz)
        self._frequency_hz = frequency_hz
        self._next_s: float | None = None

    @property
    def next_deadline_s(self) -> float | None:
        return self._next_s

    def time_to_switch_s(self, now_s: float) -> float | None:
        return None if self._next_s is None else max(self._next_s - now_s, 0.0)

    def update(self, now_s, observation):
        before = self.command
        due = self._next_s is not None and now_s >= self._next_s
        if (self.phase == "stopped" and self.cycles == 0) or due:
            run = self.phase != "operation"
            self.phase = "operation" if run else "idle"
            self.cycles += run
            self.reason = f"blink {self.phase}"
            self.command = DriveCommand(run, self._frequency_hz)
            self._next_s = now_s + (ON_S if run else OFF_S)
        return self.command if self.command != before else None

    def stop(self, reason: str) -> DriveCommand:
        self.phase, self.reason, self._next_s = "stopped", reason, None
        self.command = DriveCommand(False, self._frequency_hz)
        return self.command

    def status(self):
        return {"blinks": self.cycles}


@pytest.fixture
def blink_mode(tmp_path):
    register_mode("blink", lambda mode, setup: Blink(mode, setup.scenario.drive.frequency_hz))
    text = RIG_A_160.read_text(encoding="utf-8").replace("[control]\n", '[control]\nmode = "blink"\n', 1)
    path = tmp_path / "rig_a_blink.toml"
    path.write_text(text, encoding="utf-8")
    yield path
    del MODES["blink"]


def simulate(argv, capsys):
    assert main(["simulate", *argv, "--json", "--no-progress"]) == 0
    return json.loads(capsys.readouterr().out)


def test_the_shipped_controllers_have_the_controller_surface(rig_a_160):
    from pulsectl.scenario.adapters import design_scenario, make_controller

    assert isinstance(make_controller(rig_a_160, design_scenario(rig_a_160)), Controller)
    assert isinstance(Blink("blink", 25.0), Controller)


@pytest.mark.parametrize("bus", [[], ["--bus", "virtual"], ["--bus", "virtual", "--profile", "cia402"]])
def test_a_registered_mode_runs_end_to_end_in_every_loop(blink_mode, capsys, bus):
    until = 3 * (ON_S + OFF_S) - 1.0
    s = simulate([str(blink_mode), "--until", f"{until} s", *bus], capsys)
    assert s["mode"] == "blink" and s["status"] == "until"
    # Three operation phases, each of them its own cycle; its status() is the summary's "blink".
    assert s["cycles"] == 3 and s["blink"] == {"blinks": 3}
    assert len(s["cycle_peak_psi"]) == 3 and s["discharged_kg"] > 0.0
    if bus:
        assert s["can"]["controller"]["stop_reason_name"] == "none", s["can"]["controller_reason"]


def test_a_registered_mode_goes_out_as_other_on_the_dbc_bus(blink_mode, capsys, tmp_path):
    log = tmp_path / "blink.asc"
    simulate([str(blink_mode), "--until", "1 s", "--bus", "virtual", "--can-log", str(log)], capsys)
    assert main(["decode", str(log), "--json"]) == 0
    records = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    status = [r for r in records if r.get("message") == "ControllerStatus"]
    assert status and all(r["labels"]["CS_Mode"] == "other" and r["e2e"] == "ok" for r in status)


def test_an_unregistered_mode_is_a_scenario_error_naming_the_registered_ones(tmp_path, capsys):
    text = RIG_A_160.read_text(encoding="utf-8").replace("[control]\n", '[control]\nmode = "blink"\n', 1)
    path = tmp_path / "rig_a_blink.toml"
    path.write_text(text, encoding="utf-8")
    assert main(["simulate", str(path), "--until", "1 s"]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert "mode" in err and all(name in err for name in MODES)


class Mirror(DbcProfile):
    """A profile of one's own: the DBC's frames, run under its own name, with an option of its own."""

    name = "mirror"

    def describe(self, command: str) -> str:
        return "mirror, the DBC's frames under another name (a test's profile)"

    def own_flags(self, command: str):
        return {"mirror_label": ("--mirror-label", "a label of the mirror profile")}

    def add_arguments(self, parser, command: str) -> None:
        parser.add_argument("--mirror-label", metavar="TEXT", help="with --profile mirror: the bus's name")

    def options(self, args, command: str):
        return {"label": args.mirror_label or "mirror"}

    def simulated_loop(self, buses, *, on_frame, faults, options):
        return CanLoop(buses, on_frame=on_frame, faults=faults, name=options["label"])


@pytest.fixture
def mirror_profile():
    register_profile(Mirror())
    yield
    del PROFILES["mirror"]


def test_a_registered_profile_runs_end_to_end(mirror_profile, capsys, tmp_path):
    log = tmp_path / "mirror.blf"
    argv = [str(RIG_A_160), "--until", "90 s", "--bus", "virtual", "--profile", "mirror"]
    s = simulate([*argv, "--mirror-label", "bench", "--can-log", str(log)], capsys)
    assert s["bus"] == "bench" and s["cycles"] >= 2
    assert s["can"]["plant"]["drive_starts"] >= 2 and math.isclose(
        s["mass_balance_error_kg"], 0.0, abs_tol=1e-6 * s["initial_mass_kg"]
    )
    # Its decoder (the DBC's, inherited) reads its own log.
    assert main(["decode", str(log), "--profile", "mirror"]) == 0
    assert " 0 ok" not in capsys.readouterr().out


def test_a_profile_option_given_with_another_profile_is_refused(mirror_profile, capsys):
    argv = ["simulate", str(RIG_A_160), "--until", "1 s", "--bus", "virtual", "--mirror-label", "x"]
    assert main(argv) == EXIT_ERROR
    assert "--mirror-label applies only with --profile mirror" in capsys.readouterr().err
