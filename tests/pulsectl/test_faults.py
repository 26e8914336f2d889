"""Fault specs: a misspelt message, an unknown kind or a bad value is a one-line error, never ignored."""

from __future__ import annotations

import re
from pathlib import Path

import cantools
import pytest

from pulsectl.canbus.codec import dbc_text
from pulsectl.canbus.faults import KINDS, FaultSpecError, messages_sent_by, parse_fault
from pulsectl.cli import EXIT_ERROR, main
from pulsectl.commands.node import NODES
from pulsectl.commands.options import load_checked
from pulsectl.errors import ScenarioError
from pulsectl.scenario.load import load_scenario

ROOT = Path(__file__).resolve().parents[2]
RIG_A_160 = ROOT / "scenarios" / "rig_a_gap160.toml"
#: The DBC read here with cantools directly: the oracle for the names the errors list.
DB = cantools.database.load_string(dbc_text(), database_format="dbc")
MESSAGES = sorted(m.name for m in DB.messages)


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("pulsectl: error: "), err
    return err


def test_a_misspelt_message_is_refused_with_every_name_of_the_dbc():
    with pytest.raises(
        FaultSpecError, match=r"^--fault: the message must be one of .*got 'DriveComand'"
    ) as e:
        parse_fault("DriveComand:drop")
    listed = re.search(r"one of (.*), got", str(e.value))[1].split(", ")
    assert listed == MESSAGES
    assert "did you mean DriveCommand?" in str(e.value)


def test_every_message_and_kind_of_the_dbc_is_accepted():
    values = {"drop": "=0.5", "cycle": "=0.1", "delay": "=0.05"}
    for name in MESSAGES:
        for kind in KINDS:
            fault = parse_fault(f"{name}:{kind}{values.get(kind, '')}@1-2")
            assert (fault.message, fault.kind, fault.start_s, fault.end_s) == (name, kind, 1.0, 2.0)


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("DriveCommand:explode", r"the fault kind must be one of corrupt_crc, cycle, delay, drop, freeze_"),
        ("DriveCommand:dorp", r"got 'dorp' \(did you mean drop\?\)"),
        ("DriveCommand:corrupt_crc=3", r"corrupt_crc takes no value, got 'DriveCommand:corrupt_crc=3'"),
        ("DriveCommand:freeze_counter=1", r"freeze_counter takes no value"),
        ("DriveCommand:drop=1.5", r"drop takes a probability in \[0, 1\], got 'DriveCommand:drop=1.5'"),
        ("DriveCommand:drop=nan", r"drop takes a probability in \[0, 1\]"),
        (
            "DriveCommand:drop=half",
            r"fault value and times must be numbers \(s\), got 'DriveCommand:drop=half'",
        ),
        ("DriveCommand:cycle", r"cycle needs a time > 0 in s, got 'DriveCommand:cycle'"),
        ("DriveCommand:cycle=0", r"cycle needs a time > 0 in s"),
        ("DriveCommand:delay=inf", r"delay needs a time > 0 in s"),
        ("DriveCommand:drop@20-10", r"fault end must be after its start, got 'DriveCommand:drop@20-10'"),
        ("DriveCommand:drop@1e999", r"fault start must be a finite time in s"),
        (
            "DriveCommand drop",
            r"a fault is MESSAGE:KIND\[=VALUE\]\[@START\[-END\]\], got 'DriveCommand drop'",
        ),
    ],
)
def test_a_bad_fault_is_one_error_naming_the_option(spec, match):
    with pytest.raises(FaultSpecError, match=r"^--fault: (.*)?" + match):
        parse_fault(spec)


def test_the_nodes_between_them_send_every_message_and_each_its_own():
    """The DBC's senders, split over the two node commands: no message is left without a sender."""
    sent = {name: messages_sent_by(*dbc_nodes) for name, (_, dbc_nodes) in NODES.items()}
    assert sorted(sent["plant"] + sent["controller"]) == MESSAGES
    assert not set(sent["plant"]) & set(sent["controller"])
    for name in sent["plant"]:
        assert DB.get_message_by_name(name).senders[0] in NODES["plant"][1]


@pytest.mark.parametrize(("node", "foreign"), [("plant", "DriveCommand"), ("controller", "DriveStatus")])
def test_a_node_refuses_a_fault_on_a_message_it_does_not_send(capsys, node, foreign):
    code = main([node, str(RIG_A_160), "--fault", f"{foreign}:drop", "--duration", "1 s"])
    assert code == EXIT_ERROR
    err = one_error_line(capsys)
    assert f"pulsectl {node} --fault: this node sends" in err and f"not {foreign}" in err


def test_simulate_refuses_a_misspelt_fault_message(capsys):
    argv = ["simulate", str(RIG_A_160), "--bus", "virtual", "--until", "1 s", "--fault", "DriveComand:drop"]
    assert main(argv) == EXIT_ERROR
    err = one_error_line(capsys)
    assert "--fault: the message must be one of" in err and "'DriveComand'" in err


def _with_faults(tmp_path: Path, faults: str) -> Path:
    path = tmp_path / "faulty.toml"
    path.write_text(RIG_A_160.read_text(encoding="utf-8") + f"\n[can]\nfaults = {faults}\n", encoding="utf-8")
    return path


def test_every_command_names_file_key_and_index_of_a_bad_scenario_fault(tmp_path):
    """The loader knows no DBC; the commands check ``[can] faults`` on load (load_checked)."""
    path = _with_faults(tmp_path, '["DriveStatus:drop", "DriveComand:drop@10-12"]')
    with pytest.raises(
        ScenarioError, match=rf"^{re.escape(str(path))}: \[can\] faults\[1\]: the message must"
    ):
        load_checked(path)
    path = _with_faults(tmp_path, '["DriveStatus:wrong_length=2"]')
    with pytest.raises(ScenarioError, match=r"\[can\] faults\[0\]: wrong_length takes no value"):
        load_checked(path)


def test_a_bad_scenario_fault_is_one_line_and_exit_2(capsys, tmp_path):
    path = _with_faults(tmp_path, '["HopperSensor:drop"]')
    assert main(["simulate", str(path), "--until", "1 s", "--no-progress"]) == EXIT_ERROR
    assert "[can] faults[0]: the message must be one of" in one_error_line(capsys)


def test_good_scenario_faults_load_unchanged(tmp_path):
    faults = ["DriveCommand:drop=0.5@10-12", "HopperSensors:delay=0.05"]
    scenario = load_scenario(_with_faults(tmp_path, str(faults).replace("'", '"')))
    assert scenario.can.faults == tuple(faults)


# -- the plant's own faults: the same grammar, in [faults] plant and --fault --------------------------


def _with_plant_faults(tmp_path: Path, faults: str) -> Path:
    path = tmp_path / "plant_faults.toml"
    text = RIG_A_160.read_text(encoding="utf-8") + f"\n[faults]\nplant = {faults}\n"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize(
    "faults, index, rule",
    [
        ('["drive:no_stop", "load_cell:stuck"]', 1, "the target must be one of"),
        ('["level_switch:flicker=0"]', 0, "flicker takes a period > 0 in s, got 0.0"),
        ('["drive:no_start@30-10"]', 0, "a fault's end must be after its start"),
        ('["level_switch_1:stuck_on"]', 0, "[sensors] level_switches has 0 switch(es)"),
    ],
)
def test_a_bad_plant_fault_names_file_key_index_rule_and_text(tmp_path, faults, index, rule):
    path = _with_plant_faults(tmp_path, faults)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(path)
    text = str(exc.value)
    assert text.startswith(f"{path}: [faults] plant[{index}]: ") and rule in text and "\n" not in text


def test_plant_faults_load_as_the_plant_s_and_reach_its_configuration(tmp_path):
    from plant_model.faults import PlantFault
    from pulsectl.scenario.adapters import plant_config

    scenario = load_scenario(_with_plant_faults(tmp_path, '["drive:slow_ramp=2@10-20", "load_cells:stuck"]'))
    expected = (PlantFault("drive", "slow_ramp", 2.0, 10.0, 20.0), PlantFault("load_cells", "stuck"))
    assert scenario.faults.plant == expected and plant_config(scenario).faults == expected


def test_simulate_in_process_takes_a_plant_fault_and_the_drive_obeys_it(capsys):
    """A drive that never starts: nothing leaves the silo in process (no --bus needed)."""
    import json

    argv = ["simulate", str(RIG_A_160), "--until", "60 s", "--json", "--fault", "drive:no_start@0"]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["discharged_kg"] == 0.0 and summary["max_psi"] == 0.0


def test_a_plant_fault_on_the_controller_node_or_a_missing_sensor_is_one_line(capsys):
    code = main(["controller", str(RIG_A_160), "--fault", "drive:no_stop", "--duration", "1 s"])
    assert code == EXIT_ERROR
    assert "pulsectl controller --fault: drive is the plant's" in one_error_line(capsys)
    code = main(["simulate", str(RIG_A_160), "--until", "1 s", "--fault", "level_switch_2:stuck_on"])
    assert code == EXIT_ERROR
    assert "level_switch_2:stuck_on: the scenario's [sensors] level_switches has 0" in one_error_line(capsys)
