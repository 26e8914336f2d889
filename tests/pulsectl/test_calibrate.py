"""``pulsectl calibrate``: round trips from hidden parameters, coverage of ±2σ, identifiability, the contract.

Oracles: data simulated by pulsectl itself (the closed form per row, the event-driven plant
for a load-cell trace) from hidden values of the keys, with Gaussian sensor noise of a known
σ; ``pulsectl design`` of each row's scenario for the broadcast row model; the normal
distribution's 95.4 % for the coverage of ±2 standard errors.
"""

from __future__ import annotations

import csv
import json
import os
import re
import signal
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pulsectl.analysis import calibration as cal
from pulsectl.cli import EXIT_ERROR, main
from pulsectl.commands import modules
from pulsectl.commands.options import EXIT_INTERRUPTED
from pulsectl.scenario.adapters import design_scenario
from pulsectl.scenario.load import apply_overrides, load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[2]
RIG_A = ROOT / "scenarios" / "rig_a_gap160.toml"
GAPS_M = np.linspace(0.06, 0.25, 10)


@pytest.fixture(scope="module")
def rig_a():
    return load_scenario(RIG_A)


def hidden(scenario, **values):
    """The scenario with hidden key values (dotted keys with '__' for '.')."""
    keys = cal.parse_fit([",".join(k.replace("__", ".") for k in values)])
    return cal.with_values(scenario, keys, list(values.values()), source="hidden")


def steady_set(columns: dict) -> cal.DataSet:
    cols = {k: np.asarray(v, dtype=float) for k, v in columns.items()}
    measured = tuple(m for m in (*cal.STEADY_MEASURED, "t_op_s", "t_idle_s") if m in cols)
    kind = "cycle_times" if "t_op_s" in cols else "steady_flows"
    return cal.DataSet("mem.csv", kind, cols, measured)


def write_csv(path: Path, columns: dict) -> Path:
    names = list(columns)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(names)
        for row in zip(*(np.asarray(columns[n]) for n in names), strict=True):
            w.writerow([repr(float(x)) for x in row])
    return path


def test_row_model_equals_pulsectl_design_of_each_rows_scenario(rig_a):
    """The broadcast closed form of a data set is design_hopper of each row's own scenario."""
    ds = steady_set(
        {
            "gap_width_m": [0.09, 0.16, 0.2],
            "frequency_hz": [25.0, 30.0, 25.0],
            "amplitude_m": [1e-3, 1e-3, 1.5e-3],
            "outlet_width_m": [0.273, 0.3, 0.273],
            "outlet_mass_flow_kg_s": [1.0, 1.0, 1.0],
        }
    )
    flows = cal.row_model(rig_a, ds.columns)
    for i in range(3):
        c = {k: float(v[i]) for k, v in ds.columns.items()}
        over = {
            "hopper.gap_width": f"{c['gap_width_m']} m",
            "hopper.outlet_width": f"{c['outlet_width_m']} m",
            "drive.frequency": f"{c['frequency_hz']} Hz",
            "drive.amplitude": f"{c['amplitude_m']} m",
        }
        d = design_scenario(parse_scenario(apply_overrides(rig_a.raw, over)))
        m1, m2 = d.gap.mass_flow_kg_s, d.outlet.mass_flow_kg_s
        got = [flows[k][i] for k in ("gap_mass_flow_kg_s", "outlet_mass_flow_kg_s", "gap_b_min_m")]
        assert_allclose(got, [m1, m2, d.gap.b_min_m], rtol=1e-12)
        assert_allclose(flows["gap_velocity_m_s"][i], min(m1, m2) / (751 * d.gap.area_m2), rtol=1e-12)
        assert_allclose([flows["t_op_s"][i], flows["t_idle_s"][i]], [d.t_op_s, d.t_idle_s], rtol=1e-12)


def test_round_trip_steady_flows_and_cycle_times_recover_two_hidden_keys(rig_a):
    """permeation_size and volume_below_gap off the shipped values, 3 % noise: back within 3 σ."""
    truth = {"powder__permeation_size": 45e-6, "hopper__volume_below_gap": 0.03}
    h = hidden(rig_a, **truth)
    rng = np.random.default_rng(11)
    base = {"gap_width_m": GAPS_M, "frequency_hz": np.full(10, 25.0), "amplitude_m": np.full(10, 1e-3)}
    flows = cal.row_model(h, base)
    steady = steady_set(
        {**base, "gap_velocity_m_s": flows["gap_velocity_m_s"] * (1 + 0.03 * rng.standard_normal(10))}
    )
    cycle_gaps = np.array([0.14, 0.16, 0.2, 0.25])
    cf = cal.row_model(h, {"gap_width_m": cycle_gaps})
    noise = 1 + 0.03 * rng.standard_normal((2, 4))
    cycles = steady_set(
        {"gap_width_m": cycle_gaps, "t_op_s": cf["t_op_s"] * noise[0], "t_idle_s": cf["t_idle_s"] * noise[1]}
    )
    keys = cal.parse_fit(["powder.permeation_size,hopper.volume_below_gap"])
    r = cal.calibrate(rig_a, [steady, cycles], keys)
    assert r.identifiable, r.warnings
    assert_allclose(r.values, list(truth.values()), atol=0, rtol=0.1)
    assert np.all(np.abs(r.values - list(truth.values())) < 3 * r.std_errors)
    assert r.correlation.shape == (2, 2)


def test_round_trip_load_cell_trace_through_the_plant_recovers_permeation_size(rig_a):
    """A trace simulated by the event-driven plant with d_eff = 38 µm and 0.5 kg load-cell noise."""
    h = hidden(rig_a, powder__permeation_size=38e-6)
    t = np.arange(0.0, 400.0, 2.0)
    probe = cal.DataSet(
        "t.csv", "load_cell_trace", {"t_s": t, "load_cell_mass_kg": t}, ("load_cell_mass_kg",)
    )
    mass = cal.trace_model(h, probe)["load_cell_mass_kg"]
    assert mass[0] == pytest.approx(rig_a.initial_mass_kg)  # the load cells weigh the full silo at t = 0
    noisy = mass + np.random.default_rng(5).normal(0.0, 0.5, t.size)
    data = cal.DataSet(
        "t.csv", "load_cell_trace", {"t_s": t, "load_cell_mass_kg": noisy}, ("load_cell_mass_kg",)
    )
    r = cal.calibrate(rig_a, [data], cal.parse_fit(["powder.permeation_size"]))
    assert r.identifiable
    assert abs(r.values[0] - 38e-6) < 3 * r.std_errors[0]
    assert_allclose(r.residuals[0]["rms"], 0.5, rtol=0.2)  # the residuals are the sensor noise


def test_trace_only_volume_below_gap_is_reported_not_identifiable(rig_a):
    """The silo load cells see only ṁ_II: a trace cannot give V_hopper, and the warning says what would."""
    t = np.arange(0.0, 300.0, 2.0)
    probe = cal.DataSet(
        "t.csv", "load_cell_trace", {"t_s": t, "load_cell_mass_kg": t}, ("load_cell_mass_kg",)
    )
    mass = cal.trace_model(hidden(rig_a, hopper__volume_below_gap=0.06), probe)["load_cell_mass_kg"]
    data = cal.DataSet(
        "t.csv",
        "load_cell_trace",
        {"t_s": t, "load_cell_mass_kg": mass + 0.3 * np.sin(t)},
        ("load_cell_mass_kg",),
    )
    for fit in ("hopper.volume_below_gap", "powder.permeation_size,hopper.volume_below_gap"):
        r = cal.calibrate(rig_a, [data], cal.parse_fit([fit]))
        assert not r.identifiable
        (warning,) = [w for w in r.warnings if "volume_below_gap" in w]
        assert "level probe" in warning and "cycle times" in warning
        fitted = r.to_dict(None)["parameters"]["hopper.volume_below_gap"]
        assert fitted["std_error"] is None
        assert fitted["value"] == fitted["initial"]  # not where the optimizer drifted: left as it was


def coverage(rig_a, seeds: int) -> float:
    """Share of seeds whose ±2σ interval of volume_below_gap covers the hidden value (cycle times)."""
    h = hidden(rig_a, hopper__volume_below_gap=0.03)
    gaps = np.array([0.14, 0.16, 0.18, 0.2, 0.22, 0.25])
    exact = cal.row_model(h, {"gap_width_m": gaps})
    keys = cal.parse_fit(["hopper.volume_below_gap"])
    hits = 0
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        ds = steady_set(
            {
                "gap_width_m": gaps,
                "t_op_s": exact["t_op_s"] + rng.normal(0, 1.0, 6),
                "t_idle_s": exact["t_idle_s"] + rng.normal(0, 2.0, 6),
            }
        )
        r = cal.calibrate(rig_a, [ds], keys)
        hits += abs(r.values[0] - 0.03) <= 2 * r.std_errors[0]
    return hits / seeds


@pytest.mark.slow
def test_two_sigma_intervals_cover_the_hidden_value_about_95_percent_of_seeds(rig_a):
    """200 seeds; a std error formula off by √n (or missing s²) falls outside [0.88, 0.99]."""
    share = coverage(rig_a, 200)
    assert 0.88 <= share <= 0.99, share


def test_the_coverage_band_fails_a_std_error_without_the_residual_variance(rig_a, monkeypatch):
    """Break the formula once: without s² (the files' σ never estimated, nor inflated by the reduced χ²
    as curve_fit does without absolute_sigma) the intervals miss."""
    monkeypatch.setattr(cal.fit, "_reweight", lambda *args: None)
    monkeypatch.setattr(cal.fit, "reduced_chi2", lambda *args: 1.0)
    share = coverage(rig_a, 40)
    assert not 0.88 <= share <= 0.99, share


def test_bridging_observations_move_the_vibration_curve_to_classify_them(rig_a):
    """Observations from a hidden k_inf: the fitted curve puts every gap on its observed side of b_min."""
    h = hidden(rig_a, vibration__k_inf=0.09)
    f = np.repeat([15.0, 20.0, 25.0, 30.0], 6)
    gaps = np.tile(np.linspace(0.03, 0.09, 6), 4)
    base = {"gap_width_m": gaps, "frequency_hz": f, "amplitude_m": np.full(24, 1e-3)}
    margin = cal.row_model(h, base)
    bridged = (gaps <= margin["gap_b_min_m"]).astype(float)
    assert 0 < bridged.sum() < 24
    ds = cal.DataSet("b.csv", "bridging", {**base, "bridged": bridged}, ("bridged",))
    r = cal.calibrate(rig_a, [ds], cal.parse_fit(["vibration.k_inf"]))
    fitted = cal.row_model(r.scenario, base)
    assert np.array_equal(gaps <= fitted["gap_b_min_m"], bridged == 1)
    assert r.residuals[0]["rms"] == 0.0


@pytest.fixture
def steady_csv(tmp_path, rig_a):
    flows = cal.row_model(
        hidden(rig_a, powder__permeation_size=42e-6),
        {"gap_width_m": GAPS_M, "frequency_hz": np.full(10, 25.0), "amplitude_m": np.full(10, 1e-3)},
    )
    rng = np.random.default_rng(2)
    cols = {
        "gap_width_m": GAPS_M,
        "frequency_hz": np.full(10, 25.0),
        "amplitude_m": np.full(10, 1e-3),
        "outlet_mass_flow_kg_s": flows["outlet_mass_flow_kg_s"] * (1 + 0.02 * rng.standard_normal(10)),
        "comment_ignored": np.arange(10),
    }
    return write_csv(tmp_path / "steady.csv", cols)


def test_json_contract_and_out_files_loadable_by_design(tmp_path, steady_csv, capsys):
    out = tmp_path / "fit"
    argv = [
        "calibrate",
        str(RIG_A),
        "--data",
        str(steady_csv),
        "--fit",
        "powder.permeation_size=10um:100um",
        "--out",
        str(out),
        "--json",
    ]
    assert main(argv) == 0
    payload = json.loads(capsys.readouterr().out)
    assert list(payload) == [
        "parameters",
        "correlation",
        "residuals",
        "identifiable",
        "warnings",
        "calibrated_scenario",
        "notes",
        "error_bars",
    ]
    p = payload["parameters"]["powder.permeation_size"]
    assert list(p) == ["value", "std_error", "initial", "unit", "interval"] and p["unit"] == "m"
    assert p["interval"]["low"] < p["value"] < p["interval"]["high"]
    assert_allclose(p["initial"], 33e-6, rtol=1e-12)
    assert abs(p["value"] - 42e-6) < 3 * p["std_error"]
    assert payload["correlation"] == [[1.0]]
    (res,) = payload["residuals"]
    assert list(res)[:5] == ["file", "kind", "n", "rms", "column"] and res["kind"] == "steady_flows"
    assert res["noise_from"] == "residuals"  # no σ column: estimated from the residuals
    assert res["n"] == 10 and res["column"] == "outlet_mass_flow_kg_s"
    assert payload["identifiable"] is True and payload["warnings"] == []
    assert payload["calibrated_scenario"] == str(out / "calibrated.toml")
    assert json.loads((out / "calibration.json").read_text()) == payload
    assert (out / "calibration.png").read_bytes()[:4] == b"\x89PNG"
    text = (out / "calibrated.toml").read_text()
    assert "# data: steady.csv" in text and "± " in text
    assert_allclose(load_scenario(out / "calibrated.toml").powder.permeation_size_m, p["value"], rtol=1e-10)
    assert main(["design", str(out / "calibrated.toml"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["gap"]["width_m"] == pytest.approx(0.16)


def test_ctrl_c_keeps_the_best_point_so_far(rig_a, steady_csv, tmp_path, monkeypatch, capsys):
    ds = cal.read_data(steady_csv, rig_a)
    seen = []

    def stop_at_eight(n, cost):
        seen.append(cost)
        if n == 8:
            raise KeyboardInterrupt

    r = cal.calibrate(rig_a, [ds], cal.parse_fit(["powder.permeation_size"]), on_progress=stop_at_eight)
    assert r.status == "interrupted" and r.std_errors is None and not r.identifiable
    assert r.values[0] != pytest.approx(33e-6)  # it moved, and kept the best of the first eight
    real = cal.calibrate
    # The command module the CLI runs (a doctest run may import a second copy under its name).
    (command,) = [m for m in modules() if m.__name__.endswith(".calibrate")]
    monkeypatch.setattr(command, "calibrate", lambda *a, **k: real(*a, **{**k, "on_progress": stop_at_eight}))
    out = tmp_path / "stopped"
    argv = [
        "calibrate",
        str(RIG_A),
        "--data",
        str(steady_csv),
        "--fit",
        "powder.permeation_size",
        "--out",
        str(out),
    ]
    assert main(argv) == EXIT_INTERRUPTED
    assert "interrupted" in capsys.readouterr().err
    assert load_scenario(out / "calibrated.toml").powder.permeation_size_m == pytest.approx(
        r.values[0], rel=1e-9
    )


def test_ctrl_c_inside_a_plant_run_of_a_trace_fit_stops_the_fit(rig_a, ctrl_c_at_plant_step):
    """A Ctrl-C that lands inside the plant's run (most of a trace fit's time) stops the fit too,
    instead of ending that one run short and fitting its truncated trace."""
    t = np.arange(0.0, 400.0, 2.0)
    measured = ("load_cell_mass_kg",)
    probe = cal.DataSet("t.csv", "load_cell_trace", {"t_s": t, "load_cell_mass_kg": t}, measured)
    mass = cal.trace_model(hidden(rig_a, powder__permeation_size=38e-6), probe)["load_cell_mass_kg"]
    data = cal.DataSet("t.csv", "load_cell_trace", {"t_s": t, "load_cell_mass_kg": mass}, measured)
    taken = ctrl_c_at_plant_step(40)  # inside the first evaluation: a run takes > 40 events
    r = cal.calibrate(rig_a, [data], cal.parse_fit(["powder.permeation_size"]))
    assert taken[0] > 40  # the Ctrl-C was raised (and the best point's model run afterwards)
    assert r.status == "interrupted" and r.std_errors is None
    assert r.values[0] == pytest.approx(33e-6)  # no evaluation finished: the initial value kept


@pytest.mark.parametrize(
    ("columns", "fit", "message"),
    [
        (
            {"gap_width_m": [0.1], "speed": [1.0]},
            "powder.permeation_size",
            r"columns \(gap_width_m, speed\) fit no kind of data: as a load-cell trace it lacks t_s, "
            r"load_cell_mass_kg; as bridging observations it lacks frequency_hz, amplitude_m, bridged; "
            r"as steady flows it lacks frequency_hz, amplitude_m, gap_velocity_m_s or "
            r"outlet_mass_flow_kg_s or throughput_kg_s; as cycle times it lacks t_op_s",
        ),
        (
            {"gap_width_m": [0.4], "t_op_s": [1.0], "t_idle_s": [2.0]},
            "powder.permeation_size",
            r"line 2: \[hopper\] gap_width must be < diameter/2",
        ),
        (
            {"t_s": [0.0, 1.0], "load_cell_mass_kg": [1.0, 2.0]},
            "powder.permeation_sise",
            r"--fit: \[powder\] permeation_sise is not a key of \[powder\]; did you mean permeation_size\?",
        ),
        (
            {"t_s": [0.0, 1.0], "load_cell_mass_kg": [1.0, 2.0]},
            "powder.permeation_size=100um:10um",
            r"--fit powder.permeation_size: bounds must be 0 < LOW < HIGH",
        ),
        (
            {"t_s": [0.0, 1.0], "load_cell_mass_kg": [1.0, 2.0]},
            "powder.permeation_size=10:20um",
            r"--fit powder.permeation_size",
        ),
        (
            {"t_s": [0.0, 0.0], "load_cell_mass_kg": [1.0, 2.0]},
            "powder.permeation_size",
            r"column t_s must start at >= 0 s and increase strictly",
        ),
        (
            {"gap_width_m": [0.1], "frequency_hz": [25.0], "amplitude_m": [1e-3], "bridged": [2.0]},
            "vibration.k_inf",
            r"column bridged must be 0 or 1, got 2",
        ),
    ],
)
def test_bad_data_key_or_bound_is_one_line_exit_2(tmp_path, capsys, columns, fit, message):
    path = write_csv(tmp_path / "bad.csv", columns)
    assert main(["calibrate", str(RIG_A), "--data", str(path), "--fit", fit]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert re.search(message, err), err


def test_a_cell_that_is_not_a_number_names_file_line_and_column(tmp_path, capsys):
    path = tmp_path / "text.csv"
    path.write_text("t_s,load_cell_mass_kg\n0,1800\n1,lots\n")
    assert (
        main(["calibrate", str(RIG_A), "--data", str(path), "--fit", "powder.permeation_size"]) == EXIT_ERROR
    )
    err = capsys.readouterr().err
    assert err.strip().endswith('text.csv: line 3 column load_cell_mass_kg must be a number, got "lots"')


def test_replayed_drive_edges_reproduce_the_controllers_run(rig_a):
    """A drive_on column sampled around the controller's own edges gives the run the controller gives.

    A sampled edge lies between the last sample before it and the first after it; the replay puts it
    mid-way, so samples half a second either side of the controller's edges give them exactly.
    """
    fixed = parse_scenario(apply_overrides(rig_a.raw, {"control.t_op": "10 s", "control.t_idle": "20 s"}))
    t = np.r_[0.0, np.arange(0.5, 200.0, 1.0)]
    on = ((t % 30.0) < 10.0).astype(float)
    cols = {"t_s": t, "load_cell_mass_kg": t}
    own = cal.trace_model(fixed, cal.DataSet("t", "load_cell_trace", cols, ("load_cell_mass_kg",)))
    replay = cal.trace_model(
        fixed, cal.DataSet("t", "load_cell_trace", {**cols, "drive_on": on}, ("load_cell_mass_kg",))
    )
    assert_allclose(replay["load_cell_mass_kg"], own["load_cell_mass_kg"], rtol=1e-12)
    assert_allclose(replay["level_psi"], own["level_psi"], rtol=1e-12, atol=1e-12)
    stopped = cal.trace_model(
        fixed,
        cal.DataSet("t", "load_cell_trace", {**cols, "drive_on": np.zeros_like(t)}, ("load_cell_mass_kg",)),
    )
    assert np.all(stopped["level_psi"] == 0.0)  # the gap bridges at rest: nothing enters the hopper


def test_shipped_example_data_give_back_the_hidden_values(capsys):
    """scenarios/data (scripts/make_calibration_data.py): d_eff 45 µm and V 0.030 m³, within 3 σ."""
    data = ROOT / "scenarios" / "data"
    argv = [
        "calibrate",
        str(RIG_A),
        "--data",
        str(data / "rig_a_steady_flows.csv"),
        "--data",
        str(data / "rig_a_cycle_times.csv"),
        "--fit",
        "powder.permeation_size,hopper.volume_below_gap",
        "--json",
    ]
    assert main(argv) == 0
    p = json.loads(capsys.readouterr().out)["parameters"]
    for key, truth in (("powder.permeation_size", 45e-6), ("hopper.volume_below_gap", 0.030)):
        assert abs(p[key]["value"] - truth) < 3 * p[key]["std_error"], (key, p[key])


def test_the_table_prints_an_engineers_units_and_the_json_stays_si(capsys):
    """The README's fit: d_eff in µm (the JSON's metres × 1e6), the volume in m³, each residual in
    its column's unit (gap velocity in mm/s: the JSON's rms in m/s × 1e3), to the printed digits."""
    data = ROOT / "scenarios" / "data"
    argv = ["calibrate", str(RIG_A), "--data", str(data / "rig_a_steady_flows.csv")]
    argv += ["--data", str(data / "rig_a_cycle_times.csv"), "--no-progress"]
    argv += ["--fit", "powder.permeation_size,hopper.volume_below_gap"]
    assert main([*argv, "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert main(argv) == 0
    table = capsys.readouterr().out
    rows = {
        line.split()[0]: line.split()
        for line in table.splitlines()
        if line.startswith(("powder.", "hopper."))
    }
    for key, unit, factor in (("powder.permeation_size", "µm", 1e6), ("hopper.volume_below_gap", "m³", 1.0)):
        p = payload["parameters"][key]
        _, initial, fitted, se, shown = rows[key]
        assert shown == unit and p["unit"] in ("m", "m^3")  # the JSON names the SI unit
        assert float(fitted) == pytest.approx(p["value"] * factor, rel=5e-6)  # 6 digits
        assert float(initial) == pytest.approx(p["initial"] * factor, rel=5e-6)
        assert float(se) == pytest.approx(p["std_error"] * factor, rel=5e-4)  # 4 digits
    assert "e-05" not in table  # no SI float of a particle size is left
    for res in payload["residuals"]:
        unit, factor = {"gap_velocity_m_s": ("mm/s", 1e3), "outlet_mass_flow_kg_s": ("kg/s", 1.0)}.get(
            res["column"], ("s", 1.0)
        )
        (line,) = [x for x in table.splitlines() if f"{res['column']} rms" in x]
        number, printed_unit = line.split(" rms ")[1].split()[:2]
        assert printed_unit == unit and float(number) == pytest.approx(res["rms"] * factor, rel=5e-4)


def test_a_level_probe_with_the_drive_edges_gives_the_volume_below_gap(rig_a):
    """Load cells plus level_psi (σ 0.01) and drive_on: V_hopper = 0.030 m³ back within 3 σ."""
    fixed = parse_scenario(apply_overrides(rig_a.raw, {"control.t_op": "10 s", "control.t_idle": "20 s"}))
    keys = cal.parse_fit(["powder.permeation_size,hopper.volume_below_gap"])
    truth = cal.with_values(fixed, keys, [45e-6, 0.030], source="hidden")
    t = np.arange(0.0, 300.0, 1.0)
    cols = {"t_s": t, "load_cell_mass_kg": t, "drive_on": ((t % 30.0) < 10.0).astype(float)}
    exact = cal.trace_model(truth, cal.DataSet("t", "load_cell_trace", cols, ("load_cell_mass_kg",)))
    rng = np.random.default_rng(4)
    cols["load_cell_mass_kg"] = exact["load_cell_mass_kg"] + rng.normal(0.0, 0.5, t.size)
    cols["level_psi"] = exact["level_psi"] + rng.normal(0.0, 0.01, t.size)
    data = cal.DataSet("t", "load_cell_trace", cols, ("load_cell_mass_kg", "level_psi"))
    r = cal.calibrate(fixed, [data], keys)
    assert r.identifiable, r.warnings
    assert np.all(np.abs(r.values - [45e-6, 0.030]) < 3 * r.std_errors)


def test_a_robust_loss_shrugs_off_an_outlier_that_pulls_plain_least_squares(rig_a):
    """One steady flow read 3x too high: soft_l1 stays near the hidden d_eff, linear does not."""
    h = hidden(rig_a, powder__permeation_size=42e-6)
    base = {"gap_width_m": GAPS_M, "frequency_hz": np.full(10, 25.0), "amplitude_m": np.full(10, 1e-3)}
    exact = cal.row_model(h, base)
    measured = exact["outlet_mass_flow_kg_s"] * (1 + 0.01 * np.random.default_rng(8).standard_normal(10))
    measured[4] *= 3.0
    sigma = np.full(10, 0.01 * float(np.mean(measured)))
    ds = steady_set({**base, "outlet_mass_flow_kg_s": measured, "outlet_mass_flow_kg_s_sigma": sigma})
    keys = cal.parse_fit(["powder.permeation_size"])
    plain = cal.calibrate(rig_a, [ds], keys).values[0]
    robust = cal.calibrate(rig_a, [ds], keys, loss="soft_l1").values[0]
    assert abs(robust - 42e-6) < 0.25 * abs(plain - 42e-6)


def test_progress_goes_to_a_terminals_stderr_never_to_stdout_and_no_progress_silences_it(
    steady_csv, monkeypatch, capsys
):
    import io
    import sys

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    argv = ["calibrate", str(RIG_A), "--data", str(steady_csv), "--fit", "powder.permeation_size", "--json"]
    for flags, shown in (([], True), (["--no-progress"], False)):
        terminal = Terminal()
        monkeypatch.setattr(sys, "stderr", terminal)
        assert main([*argv, *flags]) == 0
        json.loads(capsys.readouterr().out)  # stdout is the JSON alone
        counts = [int(n) for n in re.findall(r"calibrating: (\d+) model evaluations", terminal.getvalue())]
        if shown:
            assert counts and counts == sorted(counts), terminal.getvalue()
        else:
            assert terminal.getvalue() == ""
    # Not a terminal (a pipe, a log file): no bar either.
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    assert main(argv) == 0
    assert sys.stderr.getvalue() == ""


def test_a_ctrl_c_while_the_set_is_written_lands_after_its_last_file(
    steady_csv, tmp_path, monkeypatch, capsys
):
    """SIGINT between calibrated.toml and calibration.png: held, so the set is this fit's, whole."""
    import pulsectl.files

    real = pulsectl.files.atomic_write
    sent = []

    def interrupting(path, **kwargs):
        if not sent:  # the first file: the signal comes while the set is being written
            sent.append(path)
            os.kill(os.getpid(), signal.SIGINT)
        return real(path, **kwargs)

    monkeypatch.setattr(pulsectl.files, "atomic_write", interrupting)
    out = tmp_path / "held"
    argv = ["calibrate", str(RIG_A), "--data", str(steady_csv), "--fit", "powder.permeation_size"]
    assert main([*argv, "--out", str(out), "--no-progress"]) == EXIT_INTERRUPTED
    assert [p.name for p in sent] == ["calibrated.toml"]  # staged beside --out, swapped in whole
    assert "interrupted" in capsys.readouterr().err
    payload = json.loads((out / "calibration.json").read_text())
    assert (out / "calibration.png").read_bytes()[:4] == b"\x89PNG"
    fitted = payload["parameters"]["powder.permeation_size"]["value"]
    assert load_scenario(out / "calibrated.toml").powder.permeation_size_m == pytest.approx(fitted, rel=1e-10)
