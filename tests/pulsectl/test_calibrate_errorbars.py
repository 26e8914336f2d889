"""``pulsectl calibrate`` on data as a plant records them: misfit, flat starts, degenerate keys, long traces.

Oracles: traces simulated by the event-driven plant from hidden values (the issue's cases: a
20 s / 50 s timer that overfills the volume below the gap, a 1 Hz logger of the drive state),
Gaussian noise of a known σ quantised to 0.1 kg; χ² of n degrees of freedom for the reduced χ²
of a right model; Eq. 13's laminar term for the d_eff-ε combination; Eq. 34 for V/ṁ_II.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from plant_model.permeation import separation_ratio
from pulsectl.analysis import calibration as cal
from pulsectl.scenario.load import apply_overrides, load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[2]
RIG_A = ROOT / "scenarios" / "rig_a_gap160.toml"
TRACE = ("load_cell_mass_kg",)


@pytest.fixture(scope="module")
def rig_a():
    return load_scenario(RIG_A)


@pytest.fixture(scope="module")
def timer(rig_a):
    """Rig A on a 20 s / 50 s timer (the issue's rig)."""
    return parse_scenario(apply_overrides(rig_a.raw, {"control.t_op": "20 s", "control.t_idle": "50 s"}))


def recorded(truth, t, *, noise=0.5, seed=3, drive=False):
    """The load cells of ``truth`` at ``t``: noise, 0.1 kg steps; optionally its drive state at ``t``."""
    probe = cal.DataSet("t", "load_cell_trace", {"t_s": t, "load_cell_mass_kg": t}, TRACE)
    mass = cal.trace_model(truth, probe)["load_cell_mass_kg"]
    y = np.round((mass + np.random.default_rng(seed).normal(0.0, noise, t.size)) / 0.1) * 0.1
    cols = {"t_s": t, "load_cell_mass_kg": y}
    if drive:
        from pulsectl.simulation.run import Simulation

        run = Simulation(truth, until_s=float(t[-1]), sample_interval_s=float(t[-1])).run().trace
        last = np.searchsorted(run["t_s"], t, side="right") - 1
        cols["drive_on"] = (run["frequency_hz"][last] > 0).astype(float)
    return cal.DataSet("trace.csv", "load_cell_trace", cols, TRACE)


@pytest.fixture(scope="module")
def overfilled(timer):
    """The issue's trace: d_eff 40 µm, V 0.036 m³ on the 20 s / 50 s timer, 0.5 kg noise, 600 s at 1 s."""
    keys = cal.parse_fit(["powder.permeation_size,hopper.volume_below_gap"])
    truth = cal.with_values(timer, keys, [40e-6, 0.036], source="truth")
    return recorded(truth, np.arange(0.0, 600.0, 1.0))


def test_a_model_that_cannot_fit_the_data_says_so_with_both_numbers(timer, overfilled):
    """V held at the frustum while the rig overfills a smaller one: rms ~1.9 kg against 0.5 kg of noise."""
    r = cal.calibrate(timer, [overfilled], cal.parse_fit(["powder.permeation_size"]))
    (warning,) = [w for w in r.warnings if w.startswith("misfit")]
    m = re.search(r"rms ([\d.]+) kg against ([\d.]+) kg \(from the data's own scatter\)", warning)
    assert m, warning
    rms, noise = float(m[1]), float(m[2])
    assert_allclose(rms, r.residuals[0]["rms"], rtol=0.01)  # the residuals' own rms
    assert_allclose(noise, 0.5, rtol=0.15)  # the noise put in (+ 0.1 kg steps: √(0.25 + 0.01/12))
    assert rms > 3 * noise
    # The error bar widens by √χ² and by √τ of the correlated residuals, and the note says so.
    assert r.residuals[0]["reduced_chi2"] > 9
    assert any(n.startswith("correlated residuals") for n in r.notes)


def test_a_right_model_fits_to_the_noise_without_a_warning(rig_a):
    """Reduced χ² of a right model within 1 ± 0.2 (600 dof: sd 0.06), noise from the scatter 0.5 kg."""
    truth = cal.with_values(rig_a, cal.parse_fit(["powder.permeation_size"]), [38e-6], source="truth")
    data = recorded(truth, np.arange(0.0, 600.0, 1.0), seed=5)
    r = cal.calibrate(rig_a, [data], cal.parse_fit(["powder.permeation_size"]))
    res = r.residuals[0]
    assert res["noise_from"] == "scatter" and abs(res["noise"] - 0.5) < 0.075
    assert 0.8 < res["reduced_chi2"] < 1.2
    assert not [w for w in r.warnings if w.startswith("misfit")]
    assert abs(r.values[0] - 38e-6) < 3 * r.std_errors[0]
    assert r.intervals[0]["method"] == "±2 SE"


def test_a_key_without_gradient_at_the_start_is_left_by_a_scan(timer, overfilled):
    """From the shipped V the nominal plant never fills: a coarse scan gives a second start."""
    r = cal.calibrate(timer, [overfilled], cal.parse_fit(["powder.permeation_size,hopper.volume_below_gap"]))
    (note, *_) = [n for n in r.notes if n.startswith("no gradient at the start in hopper.volume_below_gap")]
    assert "model evaluations" in note  # what the scan cost
    assert_allclose(r.values, [40e-6, 0.036], rtol=0.02)  # the 37.6 µm and 0.0444 m³ no more
    assert np.all(np.abs(r.values - [40e-6, 0.036]) < 4 * r.std_errors)


def laminar_combination(d, eps):
    x = float(separation_ratio(eps))
    return d * d * eps / ((1 - eps) * (1 + 0.692 * (x + 0.5 * x * x)))


def test_laminar_deff_and_porosity_are_named_as_one_combination_and_one_held(rig_a):
    """Steady flows in laminar permeation: ε held at its value, the combination right (Eq. 13)."""
    truth = cal.with_values(rig_a, cal.parse_fit(["powder.permeation_size"]), [42e-6], source="truth")
    gaps = np.linspace(0.06, 0.25, 10)
    base = {"gap_width_m": gaps, "frequency_hz": np.full(10, 25.0), "amplitude_m": np.full(10, 1e-3)}
    v = cal.row_model(truth, base)["gap_velocity_m_s"] * (
        1 + 0.02 * np.random.default_rng(1).standard_normal(10)
    )
    data = cal.DataSet("s.csv", "steady_flows", {**base, "gap_velocity_m_s": v}, ("gap_velocity_m_s",))
    r = cal.calibrate(rig_a, [data], cal.parse_fit(["powder.permeation_size,powder.porosity"]))
    (warning,) = [w for w in r.warnings if "laminar d_eff-ε combination" in w]
    assert "d²·ε/((1−ε)(1 + 0.692(x + x²/2)))" in warning and "powder.porosity is held" in warning
    assert r.values[1] == pytest.approx(0.722) and not r.identifiable
    fitted = laminar_combination(r.values[0], r.values[1])
    assert_allclose(fitted, laminar_combination(42e-6, 0.722), rtol=0.03)
    assert "add measured" not in warning and "flows in the transition regime" in warning


def test_cycle_times_alone_give_v_with_the_outlet_flow_and_advise_only_what_is_missing(rig_a):
    """Eqs. 33-34: V and ṁ_II only as V/ṁ_II; the advice names flows or a trace, not cycle times."""
    keys = cal.parse_fit(["powder.permeation_size,hopper.volume_below_gap"])
    truth = cal.with_values(rig_a, keys, [45e-6, 0.03], source="truth")
    gaps = np.array([0.14, 0.16, 0.2, 0.25])
    exact = cal.row_model(truth, {"gap_width_m": gaps})
    rng = np.random.default_rng(2)
    cols = {"gap_width_m": gaps, "t_op_s": exact["t_op_s"] + rng.normal(0, 1, 4)}
    cols["t_idle_s"] = exact["t_idle_s"] + rng.normal(0, 2, 4)
    r = cal.calibrate(rig_a, [cal.DataSet("c.csv", "cycle_times", cols, ("t_op_s", "t_idle_s"))], keys)
    (warning,) = [w for w in r.warnings if "V with ṁ_II from cycle times alone" in w]
    assert "add steady flows or a load-cell trace" in warning and "cycle times (t_op_s" not in warning
    held = r.to_dict(None)["parameters"]["powder.permeation_size"]
    assert held["value"] == held["initial"] and held["std_error"] is None
    # What the data do fix: V/ṁ_II, against the truth's.
    ratio = float(re.search(r"the combination, ([\d.e+-]+) s\*m\^3/kg", warning)[1])
    m2 = exact["outlet_mass_flow_kg_s"][0]
    assert_allclose(ratio, 0.03 / m2, rtol=0.1)


def test_drive_edges_known_to_a_1_hz_logger_widen_the_error_bar(rig_a):
    """The issue's first case: a 1 Hz logger of the drive state, the controller's edges off its grid."""
    truth = cal.with_values(rig_a, cal.parse_fit(["powder.permeation_size"]), [38e-6], source="truth")
    data = recorded(truth, np.arange(0.0, 900.0, 1.0), drive=True, seed=7)
    r = cal.calibrate(rig_a, [data], cal.parse_fit(["powder.permeation_size"]))
    assert any(
        n.startswith("drive edges of trace.csv known to the logger's sample interval") for n in r.notes
    )
    z = abs(r.values[0] - 38e-6) / r.std_errors[0]
    assert z < 4 or r.warnings, (z, r.warnings)  # the fit lay 180 SE off without a word


def test_a_long_trace_kept_as_bins_fits_as_its_rows_do(rig_a, tmp_path, monkeypatch):
    """Binned (count and means per bin) against every row: the same d_eff within 0.2 SE, SE within 10 %."""
    truth = cal.with_values(rig_a, cal.parse_fit(["powder.permeation_size"]), [38e-6], source="truth")
    data = recorded(truth, np.arange(0.0, 400.0, 0.1), seed=9)
    path = tmp_path / "trace.csv"
    with open(path, "w") as f:
        f.write("t_s,load_cell_mass_kg\n")
        np.savetxt(
            f,
            np.column_stack([data.columns["t_s"], data.columns["load_cell_mass_kg"]]),
            fmt="%.1f",
            delimiter=",",
        )
    keys = cal.parse_fit(["powder.permeation_size"])
    rows = cal.read_data(path, rig_a)
    monkeypatch.setattr(cal.data, "RAW_ROWS", 500)
    monkeypatch.setattr(cal.data, "MAX_BINS", 256)  # 400 s in 1 s bins: one merge, 2 s bins
    monkeypatch.setattr(cal.data, "CHUNK_BYTES", 8192)
    bins = cal.read_data(path, rig_a)
    assert rows.n == 4000 and bins.n == 200 and bins.counts.sum() == 4000
    assert np.all(np.diff(bins.columns["t_s"]) > 0)
    a, b = cal.calibrate(rig_a, [rows], keys), cal.calibrate(rig_a, [bins], keys)
    assert abs(a.values[0] - b.values[0]) < 0.2 * a.std_errors[0]
    assert_allclose(b.std_errors[0], a.std_errors[0], rtol=0.1)
    assert_allclose(b.residuals[0]["noise"], a.residuals[0]["noise"], rtol=0.05)


def test_a_volume_the_start_never_fills_is_found_by_the_scan(timer, overfilled):
    """From V = 0.06 m³ (d_eff right) the plant never overfills: no gradient; the scan's second start wins."""
    keys = cal.parse_fit(["powder.permeation_size,hopper.volume_below_gap"])
    start = cal.with_values(timer, keys, [40e-6, 0.06], source="start")
    r = cal.calibrate(start, [overfilled], cal.parse_fit(["hopper.volume_below_gap"]))
    (note,) = [n for n in r.notes if n.startswith("no gradient at the start")]
    assert "fitted from 2 starts" in note
    assert abs(r.values[0] - 0.036) < 4 * r.std_errors[0]


@pytest.fixture(scope="module")
def timer_60(rig_a):
    """Rig A on the 20 s / 60 s timer of the coverage benchmark (an idle that about empties the hopper)."""
    return parse_scenario(apply_overrides(rig_a.raw, {"control.t_op": "20 s", "control.t_idle": "60 s"}))


BOTH = "powder.permeation_size,hopper.volume_below_gap"


@pytest.mark.parametrize(
    "d_um, volume, horizon", [(27.0, 0.040, 300.0), (32.0, 0.062, 300.0), (27.6, 0.040, 480.0)]
)
def test_a_volume_the_trace_sees_only_as_a_lower_limit_gets_no_standard_error(
    timer_60, d_um, volume, horizon
):
    """A 1 s trace, drive logged, of a rig whose hopper never overfills: V only bounded from below.

    The premise, by the plant itself: the truth's load cells are the same at V and at 2V, so no
    value above the onset of overfilling can be told apart. The fit must say so and give V no
    standard error: read as a lower limit the truth lies above where the fit reached the
    plateau's edge, or left where it started, on the plateau, with the warning that says so
    (the start scan refits d_eff at each scanned V and finds no better start there). Before, a fit at the
    plateau's edge (the model's hopper empty for a second at the end of one idle, d_eff moved to
    match) gave V a standard error 53-127 SE from the truth, no warning. The 480 s rig runs empty
    for 0.1 s before the first drive-on, on the whole second where the logger sees it: replayed
    half a second early, only a smaller V gave that step back until the edges' phase was profiled.
    """
    keys = cal.parse_fit([BOTH])
    truth = cal.with_values(timer_60, keys, [d_um * 1e-6, volume], source="truth")
    t = np.arange(0.0, horizon, 1.0)
    twice = cal.with_values(timer_60, keys, [d_um * 1e-6, 2 * volume], source="twice")
    probe = cal.DataSet("t", "load_cell_trace", {"t_s": t, "load_cell_mass_kg": t}, TRACE)
    assert_allclose(
        cal.trace_model(truth, probe)["load_cell_mass_kg"],
        cal.trace_model(twice, probe)["load_cell_mass_kg"],
        atol=1e-9,
    )
    data = recorded(truth, t, noise=0.45, seed=1, drive=True)
    r = cal.calibrate(timer_60, [data], keys)
    assert not np.isfinite(r.std_errors[1]) and not r.identifiable  # never a narrow ±SE on the plateau
    below = [w for w in r.warnings if "only from below" in w]
    if below:  # the fit found the plateau's edge: a lower limit, which the truth lies above
        (warning,) = below
        assert warning.startswith("not identifiable: the data bound hopper.volume_below_gap only from below")
        assert "read it as a lower limit" in warning
        assert r.values[1] < volume
    else:  # V left where it started, on the plateau (no scanned value lowered the profiled cost)
        (warning,) = [w for w in r.warnings if "hardly depend on hopper.volume_below_gap" in w]
        assert "left at its initial value" in warning
        assert r.values[1] == pytest.approx(timer_60.hopper.hopper_volume_m3, rel=1e-12)  # the frustum


def test_a_volume_the_trace_sees_keeps_its_two_se_interval(timer_60):
    """The same logger on a rig whose hopper runs empty in every idle: V covered by its ±2 SE, no warning."""
    keys = cal.parse_fit([BOTH])
    truth = cal.with_values(timer_60, keys, [36e-6, 0.028], source="truth")
    data = recorded(truth, np.arange(0.0, 300.0, 1.0), noise=0.45, seed=1, drive=True)
    r = cal.calibrate(timer_60, [data], keys)
    assert not [w for w in r.warnings if w.startswith("not identifiable")]
    assert abs(r.values[1] - 0.028) < 2 * r.std_errors[1]
    assert r.intervals[1]["low"] < 0.028 < r.intervals[1]["high"]
