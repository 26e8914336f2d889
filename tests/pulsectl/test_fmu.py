"""The plant as an FMI 2.0 co-simulation FMU, run by an independent importer (FMPy).

Oracles: FMPy's own validator; the scenario files' values in their own units; the in-process run
(``pulsectl simulate``'s plant and controller in one SimPy environment), which the FMU must
reproduce at every communication point when driven by that run's commands; the invariants of the
plant (mass conserved, Ψ in [0, 1], flows >= 0) for every shipped scenario.

Tolerance of the comparisons with the in-process run: 1e-9 of each quantity's scale (the initial
mass for masses, 1 for Ψ, the nominal frequency, the larger of ṁ_I and ṁ_II). Both runs evaluate
the same closed form; they differ in where the trajectory is cut, the FMU at every communication
point (N ≈ 4400 here), the in-process run at its samples and events. Each cut rounds the state by
a few ulps (q·dt, the sums), about 4ε of the scale, so N cuts give ≲ 4400·4·1.1e-16 ≈ 2e-12; an
event found by brentq (xtol 1e-12 s, rtol 1e-15, so ≲ 1e-11 s at 4000 s) from another cut moves
a mass by ṁ·δt ≲ 2 kg/s · 1e-11 s, 1e-14 of 1878 kg. 1e-9 leaves over two orders of margin above
the round-off, and a real difference (a command one step late moves ṁ·Δt ≈ 1 kg) is far above it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")
pytest.importorskip("pythonfmu")

from fmpy import extract, instantiate_fmu, read_model_description, simulate_fmu  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import fmi2Discard  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from plant_model.plant import DRIVE_STATES  # noqa: E402
from pulsectl.fmu.build import build_fmu  # noqa: E402
from pulsectl.fmu.interface import DRIVE_STATE_CODES, UNITS, interface_of  # noqa: E402
from pulsectl.fmu.signals import drive_signal  # noqa: E402
from pulsectl.fmu.stepper import DriveInputs, PlantStepper  # noqa: E402
from pulsectl.scenario.adapters import design_scenario, make_controller  # noqa: E402
from pulsectl.scenario.load import load_scenario  # noqa: E402
from pulsectl.simulation.run import Simulation  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = sorted((ROOT / "scenarios").glob("*.toml"))
RIG_A = ("rig_a_gap160", "rig_a_gap160_ramps3s")
#: Relative tolerance against the in-process run (the module's docstring derives it).
REL_TOL = 1e-9
#: Communication step of the comparisons, s.
STEP_S = 1.0


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    """The FMUs of rig A's two scenarios (built once for the module)."""
    out = tmp_path_factory.mktemp("fmu")
    return {name: str(build_fmu(ROOT / "scenarios" / f"{name}.toml", out / f"{name}.fmu")) for name in RIG_A}


@pytest.fixture(scope="module")
def in_process():
    """Each rig A scenario's in-process run, sampled on the communication grid."""
    runs = {}
    for name in RIG_A:
        scenario = load_scenario(ROOT / "scenarios" / f"{name}.toml")
        runs[name] = (scenario, Simulation(scenario, sample_interval_s=STEP_S).run())
    return runs


def _open(path, logger=None):
    """An FMPy FMU2Slave of ``path``, instantiated and initialised, and its value references."""
    md = read_model_description(path)
    fmu = instantiate_fmu(extract(path), md, debug_logging=logger is not None, logger=logger)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu, {v.name: v.valueReference for v in md.modelVariables}


# -- the model description ------------------------------------------------------------------


@pytest.mark.parametrize("name", RIG_A)
def test_validate_fmu_reports_nothing(fmus, name):
    assert validate_fmu(fmus[name]) == []


def test_model_description_lists_units_causality_variability_and_start_values(fmus):
    """Read back by FMPy: every variable as the interface says, the starts as the file writes them."""
    md = read_model_description(fmus["rig_a_gap160_ramps3s"])
    assert md.fmiVersion == "2.0" and md.coSimulation is not None
    cs = md.coSimulation
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate and cs.canHandleVariableCommunicationStepSize
    by_name = {v.name: v for v in md.modelVariables}
    # The file's own values, in its own units: gap 160 mm, fill 2.5 m^3, ramps 3 s, psi_max 0.8, 25 Hz.
    expected_starts = {
        "hopper.gap_width": 0.160,
        "hopper.outlet_width": 0.273,
        "silo.fill_volume": 2.5,
        "drive.ramp_up": 3.0,
        "drive.ramp_down": 3.0,
        "drive.amplitude": 0.001,
        "control.psi_max": 0.8,
        "drive.frequency_setpoint": 25.0,
        "drive.run": False,
        "drive.fault_reset": False,
    }
    for name, start in expected_starts.items():
        written = by_name[name].start  # the XML's text
        got = written == "true" if by_name[name].type == "Boolean" else float(written)
        assert got == pytest.approx(start, rel=1e-15), name
    units = {u.name: u for u in md.unitDefinitions}
    # Each unit's base-unit exponents: the dimension its name says.
    assert (units["Hz"].baseUnit.s, units["kg/s"].baseUnit.kg, units["kg/s"].baseUnit.s) == (-1, 1, -1)
    assert (units["m3"].baseUnit.m, units["m"].baseUnit.m, units["kg"].baseUnit.kg) == (3, 1, 1)
    expected_units = {
        "hopper.gap_width": "m",
        "silo.fill_volume": "m3",
        "drive.ramp_up": "s",
        "drive.frequency_setpoint": "Hz",
        "drive.frequency": "Hz",
        "silo_mass": "kg",
        "gap_flow": "kg/s",
        "outlet_flow": "kg/s",
        "psi": None,
    }
    for name, unit in expected_units.items():
        assert by_name[name].unit == unit, name
    scenario = load_scenario(ROOT / "scenarios" / "rig_a_gap160_ramps3s.toml")
    fmu = interface_of(scenario)
    for v in fmu.variables:
        got = by_name[v.name]
        assert (got.type, got.causality, got.variability) == (v.type, v.causality, v.variability), v.name
    assert all(by_name[v.name].initial == "exact" for v in (*fmu.parameters, *fmu.inputs))
    assert all(by_name[v.name].variability == "fixed" for v in fmu.parameters)
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    assert all(v.initial == "calculated" and v.start is None for v in outputs)
    assert {u.variable.name for u in md.outputs} == {v.name for v in outputs}
    assert {u.variable.name for u in md.initialUnknowns} == {v.name for v in outputs}
    assert {"psi", "silo_mass", "hopper_mass", "discharged_mass", "gap_flow", "outlet_flow"} <= set(by_name)
    assert {"drive.frequency", "drive.state", "gap_bridged", "sensors.load_cells"} <= set(by_name)
    assert by_name["drive.state"].type == "Integer" and by_name["gap_bridged"].type == "Boolean"
    assert set(UNITS) >= {v.unit for v in md.modelVariables if v.unit}


def test_drive_state_codes_are_the_dbc_enumeration():
    """drive.state's integers are DS_State's values in the DBC (one enumeration for bus and FMU)."""
    from pulsectl.canbus.codec import MessageCodec

    signal = MessageCodec().db.get_message_by_name("DriveStatus").get_signal_by_name("DS_State")
    assert {str(name): code for code, name in signal.choices.items()} == DRIVE_STATE_CODES
    assert list(DRIVE_STATE_CODES) == list(DRIVE_STATES)


def test_the_fmu_stands_alone(fmus, tmp_path):
    """The scenario is inside: the FMU runs after the file it was built from is gone."""
    import zipfile

    with zipfile.ZipFile(fmus["rig_a_gap160"]) as z:
        names = set(z.namelist())
        info = json.loads(z.read("resources/pulsectl_fmu.json"))
        inside = z.read("resources/" + info["scenario_file"])
    assert inside == (ROOT / "scenarios" / "rig_a_gap160.toml").read_bytes()
    assert {"binaries/linux64/pulsectl_rig_a_gap160.so", "resources/pythonfmu/fmi2slave.py"} <= names


# -- every shipped scenario ---------------------------------------------------------------------


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_an_fmu_of_each_shipped_scenario_simulates_in_fmpy(path, tmp_path):
    """Built, validated and run 120 s with the drive on: mass conserved, Ψ in [0, 1], flows >= 0."""
    fmu = str(build_fmu(path, tmp_path / "plant.fmu"))
    assert validate_fmu(fmu) == []
    scenario = load_scenario(path)
    start = [{"t_s": 0.0, "event": "command", "run": True, "frequency_hz": scenario.drive.frequency_hz}]
    signal = drive_signal(start, frequency_hz=scenario.drive.frequency_hz, end_s=120.0)
    result = simulate_fmu(fmu, stop_time=120.0, output_interval=STEP_S, input=signal)
    total = result["silo_mass"] + result["hopper_mass"] + result["discharged_mass"]
    initial = result["silo_mass"][0] + result["hopper_mass"][0]
    assert initial == pytest.approx(scenario.initial_mass_kg, rel=1e-12)
    np.testing.assert_allclose(total, initial, rtol=1e-12, atol=0.0)
    assert np.all((result["psi"] >= 0.0) & (result["psi"] <= 1.0))
    assert np.all(result["gap_flow"] >= 0.0) and np.all(result["outlet_flow"] >= 0.0)
    assert result["time"][-1] == pytest.approx(120.0)
    assert result["drive.state"][-1] == DRIVE_STATE_CODES["running"]


# -- the same answer as the in-process run ------------------------------------------------------------


def _trace_at(trace, times):
    """The in-process trace's first row at each of ``times`` (the state before any edge there)."""
    t = trace["t_s"]
    index = np.searchsorted(t, times - 1e-9 * np.maximum(1.0, times), side="left")
    assert np.all(np.abs(t[index] - times) <= 1e-9 * np.maximum(1.0, times)), "a point the trace lacks"
    return index


@pytest.mark.parametrize("name", RIG_A)
def test_fmpy_with_the_controllers_commands_gives_the_in_process_trace(fmus, in_process, name):
    """FMPy runs the FMU with the in-process run's drive commands as its input signal: at every
    communication point (the 1 s grid and each command) the outputs are the in-process trace's."""
    scenario, run = in_process[name]
    assert run.status == "empty"
    signal = drive_signal(
        run.events, frequency_hz=scenario.drive.frequency_hz, end_s=run.summary["duration_s"]
    )
    starts = np.count_nonzero(np.diff(signal["drive.run"].astype(int)) == 1) + signal["drive.run"][0]
    assert starts == run.summary["cycles"]
    duration = run.summary["duration_s"]
    got = simulate_fmu(fmus[name], stop_time=duration, output_interval=STEP_S, input=signal)
    commands = np.unique(signal["time"][1:])
    assert np.all(np.isin(commands, got["time"])), "each command is a communication point"
    trace = run.trace
    i = _trace_at(trace, got["time"])
    mass = run.summary["initial_mass_kg"]
    flow = max(np.max(trace["gap_flow_kg_s"]), np.max(trace["outlet_flow_kg_s"]))
    pairs = {
        "psi": ("psi", 1.0),
        "silo_mass": ("silo_mass_kg", mass),
        "hopper_mass": ("hopper_mass_kg", mass),
        "discharged_mass": ("discharged_kg", mass),
        "drive.frequency": ("frequency_hz", scenario.drive.frequency_hz),
        "gap_flow": ("gap_flow_kg_s", flow),
        "outlet_flow": ("outlet_flow_kg_s", flow),
    }
    for output, (column, scale) in pairs.items():
        np.testing.assert_allclose(
            got[output], trace[column][i], rtol=0.0, atol=REL_TOL * scale, err_msg=output
        )
    states = np.array([DRIVE_STATE_CODES[s] for s in trace["drive_state"][i]])
    np.testing.assert_array_equal(got["drive.state"], states)
    np.testing.assert_array_equal(got["gap_bridged"], trace["gap_bridged"][i].astype(bool))
    assert got["silo_mass"][-1] == 0.0 and got["hopper_mass"][-1] == pytest.approx(0.0, abs=REL_TOL * mass)


def _observation(fmu, vr, t):
    """What the controller reads, from the FMU's outputs (the shape of plant_model.plant.Observation)."""
    from types import SimpleNamespace

    (state,) = fmu.getInteger([vr["drive.state"]])
    (fault,) = fmu.getInteger([vr["drive.fault_code"]])
    (level,) = fmu.getReal([vr["sensors.level"]])
    return SimpleNamespace(
        time_s=t, level_psi=level, switches=(), drive_state=DRIVE_STATES[state], drive_fault=fault
    )


@pytest.mark.parametrize("name", RIG_A)
def test_the_controller_closed_around_the_fmu_gives_the_in_process_cycles_and_peaks(fmus, in_process, name):
    """A small FMPy master loop: pulsectl's own controller reads the FMU's outputs, sets its inputs, and
    the master steps to the controller's next deadline (or 1 s). Same cycles and per-cycle peak Ψ."""
    scenario, run = in_process[name]
    controller = make_controller(scenario, design_scenario(scenario))
    fmu, vr = _open(fmus[name])
    t, end, peaks, running = 0.0, run.summary["duration_s"], [], False
    try:
        while t < end:
            command = controller.update(t, _observation(fmu, vr, t))
            if command is not None:
                if command.run and not running and controller.cycles > 1:
                    peaks.append(fmu.getReal([vr["psi_run_peak"]])[0])  # the cycle that ends here
                running = command.run
                fmu.setBoolean([vr["drive.run"], vr["drive.fault_reset"]], [command.run, command.fault_reset])
                fmu.setReal([vr["drive.frequency_setpoint"]], [command.frequency_hz])
            deadline = controller.next_deadline_s
            t_next = min(t + STEP_S, end, deadline if deadline is not None and deadline > t else math.inf)
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=t_next - t)
            t = t_next
        peaks.append(fmu.getReal([vr["psi_run_peak"]])[0])
        discharged = fmu.getReal([vr["discharged_mass"]])[0]
    finally:
        fmu.terminate()
        fmu.freeInstance()
    assert controller.cycles == run.summary["cycles"]
    np.testing.assert_allclose(peaks, run.summary["cycle_peak_psi"], rtol=0.0, atol=REL_TOL)
    assert discharged == pytest.approx(run.summary["discharged_kg"], rel=REL_TOL)


# -- state, parameters, bad input --------------------------------------------------------------------


def test_get_and_set_fmu_state_rolls_back_and_replays_bit_for_bit(fmus):
    """An importer's rollback: the state at 15 s (inside an operation), 30 s on, back, the same 30 s
    again; and through the serialised bytes into a second instance."""
    fmu, vr = _open(fmus["rig_a_gap160_ramps3s"])
    outputs = [vr[n] for n in ("psi", "silo_mass", "discharged_mass", "drive.frequency", "gap_flow")]
    fmu.setBoolean([vr["drive.run"]], [True])
    t = 0.0
    for _ in range(15):
        fmu.doStep(t, 1.0)
        t += 1.0
    state = fmu.getFMUstate()
    serialised = fmu.serializeFMUstate(state)

    def replay(instance, t0):
        values = []
        for k, run in enumerate([True] * 5 + [False] * 25):
            instance.setBoolean([vr["drive.run"]], [run])
            instance.doStep(t0 + k, 1.0)
            values.append(instance.getReal(outputs))
        return values

    first = replay(fmu, t)
    fmu.setFMUstate(state)
    assert replay(fmu, t) == first
    other, _ = _open(fmus["rig_a_gap160_ramps3s"])
    other.setFMUstate(other.deSerializeFMUstate(serialised))
    assert replay(other, t) == first
    assert first[4][3] == 25.0 and first[-1][3] == 0.0  # it did run, then ramp to stop
    for instance in (fmu, other):
        instance.freeFMUstate(state) if instance is fmu else None
        instance.terminate()
        instance.freeInstance()


def test_a_parameter_is_the_scenario_key_it_names(fmus):
    """The gap-160 FMU with hopper.gap_width = 0.09 m is the plant of scenarios/rig_a_gap90.toml."""
    md = read_model_description(fmus["rig_a_gap160"])
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = instantiate_fmu(extract(fmus["rig_a_gap160"]), md)
    fmu.setupExperiment(startTime=0.0)
    fmu.setReal([vr["hopper.gap_width"]], [0.09])
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.setBoolean([vr["drive.run"]], [True])
    fmu.doStep(0.0, 10.0)
    got = fmu.getReal([vr["psi"], vr["gap_flow"], vr["silo_mass"]])
    fmu.terminate()
    fmu.freeInstance()
    oracle = PlantStepper(load_scenario(ROOT / "scenarios" / "rig_a_gap90.toml"))
    oracle.step(0.0, 10.0, DriveInputs(run=True, frequency_hz=25.0))
    expected = [oracle.values["psi"], oracle.values["gap_flow"], oracle.values["silo_mass"]]
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    wide = PlantStepper(load_scenario(ROOT / "scenarios" / "rig_a_gap160.toml"))
    wide.step(0.0, 10.0, DriveInputs(run=True, frequency_hz=25.0))
    assert wide.values["gap_flow"] > 1.1 * got[1]  # a narrower gap passes less (the check can fail)


class _Log:
    """FMPy's logger callback: keeps (status, message) of each message the FMU logs."""

    def __init__(self) -> None:
        self.messages: list[tuple[int, str]] = []

    def __call__(self, env, instance, status, category, message):
        self.messages.append((status, message.decode("utf-8", "replace")))


@pytest.mark.parametrize("value", [-1.0, math.nan, math.inf])
def test_an_input_out_of_range_is_an_fmi_error_not_a_crash(fmus, value):
    """A negative, NaN or infinite frequency setpoint: an fmi2Error message naming the variable, the
    step refused with fmi2Discard (the time does not advance); a valid value again and it steps on."""
    log = _Log()
    fmu, vr = _open(fmus["rig_a_gap160"], logger=log)
    fmu.setBoolean([vr["drive.run"]], [True])
    fmu.doStep(0.0, 5.0)
    before = fmu.getReal([vr["psi"]])
    fmu.setReal([vr["drive.frequency_setpoint"]], [value])
    with pytest.raises(FMICallException) as raised:
        fmu.doStep(5.0, 5.0)
    assert raised.value.status == fmi2Discard
    errors = [m for status, m in log.messages if status == 3]
    assert errors and all("drive.frequency_setpoint" in m for m in errors)
    assert any("must be a finite frequency >= 0 Hz" in m for m in errors)
    assert fmu.getReal([vr["psi"]]) == before  # nothing moved
    assert fmu.getReal([vr["drive.frequency_setpoint"]]) == [25.0]  # the last valid value
    fmu.setReal([vr["drive.frequency_setpoint"]], [20.0])
    fmu.doStep(5.0, 5.0)
    assert fmu.getReal([vr["drive.frequency"]]) == [20.0]
    fmu.terminate()
    fmu.freeInstance()


def test_a_parameter_the_scenario_refuses_is_an_fmi_error_naming_it(fmus):
    """hopper.gap_width = 0.4 m breaks the loader's rule (< D/2 = 300 mm): its one-line message."""
    log = _Log()
    md = read_model_description(fmus["rig_a_gap160"])
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = instantiate_fmu(extract(fmus["rig_a_gap160"]), md, debug_logging=True, logger=log)
    fmu.setupExperiment(startTime=0.0)
    fmu.setReal([vr["hopper.gap_width"]], [0.4])
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    with pytest.raises(FMICallException) as raised:
        fmu.doStep(0.0, 1.0)
    assert raised.value.status == fmi2Discard
    errors = [m for status, m in log.messages if status == 3]
    assert any("gap_width must be < diameter/2" in m and "hopper.gap_width" in m for m in errors), errors
    fmu.getReal([vr["psi"], vr["silo_mass"]])  # outputs of no plant: the plant is not tried again
    fmu.getReal([vr["psi"]])
    # Once when the plant was built at the end of the initialization, once for the refused step.
    assert sum("gap_width must be" in m for m in (m for _, m in log.messages)) == 2
    fmu.terminate()
    fmu.freeInstance()


def test_a_start_time_other_than_zero(fmus):
    """FMPy from 100 s: the plant starts at 100 s (setupExperiment) and runs from there, so Ψ at 110 s
    is Ψ after 10 s of running from an empty hopper (below full: the check sees the start time)."""
    from pulsectl.fmu.signals import SIGNAL_DTYPE

    signal = np.array([(100.0, True, 25.0, False), (130.0, True, 25.0, False)], dtype=SIGNAL_DTYPE)
    result = simulate_fmu(
        fmus["rig_a_gap160"], start_time=100.0, stop_time=130.0, output_interval=1.0, input=signal
    )
    assert result["time"][0] == 100.0 and result["time"][-1] == pytest.approx(130.0)
    oracle = PlantStepper(load_scenario(ROOT / "scenarios" / "rig_a_gap160.toml"))
    oracle.step(0.0, 10.0, DriveInputs(run=True, frequency_hz=25.0))
    at_110 = result["psi"][np.isclose(result["time"], 110.0)]
    assert 0.0 < oracle.values["psi"] < 0.9
    np.testing.assert_allclose(at_110, oracle.values["psi"], rtol=1e-12)


def _references_not_held(obj):
    """``obj``'s reference count minus the references to it that the garbage collector finds."""
    import gc
    import sys

    found = 0
    for referrer in gc.get_referrers(obj):
        for referent in gc.get_referents(referrer):
            found += referent is obj
    return sys.getrefcount(obj) - found


def test_instantiating_the_fmu_leaves_the_slave_namespace_counted_right(fmus):
    """pythonfmu 0.7 releases a reference to the slave module's namespace it does not own, once per
    instantiation; the slave script takes it back. Oracle: after any number of instances the
    namespace's reference count is the number of references the garbage collector finds, as for a
    module namespace nothing unusual happened to (a control, measured the same way). A count short by
    one per instance (the first workaround kept it in a list, which shutdown releases again) frees the
    namespace while the module still uses it: a double free at exit."""
    import sys
    import types

    from pulsectl.fmu.build import SLAVE_MODULE

    for _ in range(3):
        fmu, _refs = _open(fmus["rig_a_gap160"])
        fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=STEP_S)
        fmu.terminate()
        fmu.freeInstance()
    control = types.ModuleType("control")
    assert _references_not_held(sys.modules[SLAVE_MODULE].__dict__) == _references_not_held(control.__dict__)


def test_running_an_fmu_needs_no_pythonfmu_installed(fmus, tmp_path):
    """In a fresh Python where ``import pythonfmu`` from the installed packages fails, FMPy still runs
    the FMU: it loads the copy of pythonfmu's Python part in its own resources (as the README says)."""
    import os
    import subprocess
    import sys

    fake = tmp_path / "blocked" / "pythonfmu"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('pythonfmu is not installed here')\n")
    code = (
        "import sys\n"
        "from fmpy import simulate_fmu\n"
        f"r = simulate_fmu({fmus['rig_a_gap160']!r}, stop_time=2.0, output_interval=1.0)\n"
        "print(r['silo_mass'][-1], sys.modules['pythonfmu'].__file__)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "blocked")}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    mass, where = done.stdout.split()
    assert float(mass) == pytest.approx(
        load_scenario(ROOT / "scenarios" / "rig_a_gap160.toml").initial_mass_kg
    )
    assert Path(where).parent.parent.name == "resources"  # the FMU's own copy
