"""``pulsectl calibrate`` with ``KEY=LOW:HIGH``: a fit that ends at a bound says so.

Oracles: the hidden values of the shipped data (scenarios/data, d_eff 45 µm and V 0.030 m³, as
their headers say), so the side of a bound the data want is known; the unbounded fit, which bounds
that hold the optimum inside must not change; a fit with the bounded key fixed at its bound in the
scenario, which the other keys' values and standard errors must equal (the reduced problem);
round trips from hidden values outside the bounds.
"""

from __future__ import annotations

import json
import math
import re
import shlex
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pulsectl.analysis import calibration as cal
from pulsectl.cli import main
from pulsectl.scenario.load import load_scenario

ROOT = Path(__file__).resolve().parents[2]
RIG_A = ROOT / "scenarios" / "rig_a_gap160.toml"
DATA = ROOT / "scenarios" / "data"
SHIPPED = (DATA / "rig_a_cycle_times.csv", DATA / "rig_a_steady_flows.csv")
HIDDEN_D_EFF_M = 45e-6  # the shipped data's hidden permeation_size (their header)


@pytest.fixture(scope="module")
def rig_a():
    return load_scenario(RIG_A)


@pytest.fixture(scope="module")
def shipped(rig_a):
    return [cal.read_data(p, rig_a) for p in SHIPPED]


def strict_json(text: str):
    def refuse(name):
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def bound_warnings(warnings):
    return [w for w in warnings if w.startswith("at bound:")]


@pytest.mark.parametrize(
    ("bounds", "side", "bound_text"),
    [
        ("20um:40um", "upper", "upper bound 4e-05 m"),  # the user's case: 45 µm lies above
        ("1um:2um", "upper", "upper bound 2e-06 m"),
        ("50um:90um", "lower", "lower bound 5e-05 m"),  # 45 µm lies below; the initial 33 µm too
    ],
)
def test_the_users_fit_at_a_bound_warns_and_reports_no_std_error(tmp_path, capsys, bounds, side, bound_text):
    """The brief's command: one warning naming the key and the bound, std_error and correlations null."""
    out = tmp_path / "fit"
    argv = ["calibrate", str(RIG_A), *(a for p in SHIPPED for a in ("--data", str(p)))]
    argv += ["--fit", f"powder.permeation_size={bounds},hopper.volume_below_gap", "--out", str(out)]
    assert main([*argv, "--json"]) == 0  # the fit ran; identifiable and warnings tell what it is worth
    payload = strict_json(capsys.readouterr().out)
    (warning,) = bound_warnings(payload["warnings"])
    assert "powder.permeation_size" in warning and bound_text in warning
    assert f"want a value {'above' if side == 'upper' else 'below'} it" in warning
    assert "widen the bound" in warning
    p = payload["parameters"]["powder.permeation_size"]
    low, high = (float(x[:-2]) * 1e-6 for x in bounds.split(":"))
    assert_allclose(p["value"], high if side == "upper" else low, rtol=1e-12)
    assert (p["value"] > HIDDEN_D_EFF_M) == (side == "lower")  # the data want the hidden value's side
    assert p["std_error"] is None
    v = payload["parameters"]["hopper.volume_below_gap"]
    assert v["std_error"] is not None and v["std_error"] > 0  # the other key keeps one
    assert payload["correlation"][0][1] is None and payload["correlation"][1][0] is None
    assert payload["identifiable"] is False
    # The files --out wrote: strict JSON, a loadable scenario at the bound, a comment that says so.
    assert strict_json((out / "calibration.json").read_text()) == payload
    text = (out / "calibrated.toml").read_text()
    (line,) = [x for x in text.splitlines() if x.startswith("# powder.permeation_size")]
    assert f"at its {bound_text}: no standard error" in line and "±" not in line
    assert_allclose(load_scenario(out / "calibrated.toml").powder.permeation_size_m, p["value"], rtol=1e-10)
    assert (out / "calibration.png").read_bytes()[:4] == b"\x89PNG"
    # The table: "at bound" where the ± value would be, "-" for its correlations.
    assert main(argv) == 0
    table = capsys.readouterr().out
    (row,) = [x for x in table.splitlines() if x.startswith("powder.permeation_size")]
    assert row.split()[-2:] == ["bound", "m"] and "at bound" in row
    assert "identifiable: no" in table and f"WARNING: {warning}" in table
    assert "nan" not in table


def test_bounds_that_hold_the_optimum_inside_change_nothing(rig_a, shipped):
    """10-100 µm around the data's optimum: no bound warning, the unbounded fit within its tolerance."""
    free = cal.calibrate(rig_a, shipped, cal.parse_fit(["powder.permeation_size,hopper.volume_below_gap"]))
    keys = cal.parse_fit(["powder.permeation_size=10um:100um,hopper.volume_below_gap=0.001m^3:1m^3"])
    bounded = cal.calibrate(rig_a, shipped, keys)
    assert bound_warnings(bounded.warnings) == [] and not bounded.at_bound.any()
    assert bounded.identifiable and free.identifiable
    # least_squares' own tolerances are 1e-8 in the log values: far below one standard error.
    assert np.all(np.abs(bounded.values - free.values) < 1e-3 * free.std_errors)
    assert_allclose(bounded.std_errors, free.std_errors, rtol=1e-3)
    assert_allclose(bounded.correlation, free.correlation, atol=1e-3)


def test_held_at_its_bound_the_other_keys_are_the_fit_with_it_fixed_there(rig_a, shipped):
    """The reduced problem: V and its σ as fitted alone on the scenario with d_eff written as 40 µm."""
    r = cal.calibrate(
        rig_a, shipped, cal.parse_fit(["powder.permeation_size=20um:40um,hopper.volume_below_gap"])
    )
    assert list(r.at_bound) == [1, 0]
    fixed = cal.with_values(rig_a, cal.parse_fit(["powder.permeation_size"]), [40e-6], source="fixed")
    alone = cal.calibrate(fixed, shipped, cal.parse_fit(["hopper.volume_below_gap"]))
    assert alone.identifiable
    assert_allclose(r.values[1], alone.values[0], rtol=1e-6)
    # The same σ: the key at its bound took no degree of freedom from the residual variance either.
    assert_allclose(r.std_errors[1], alone.std_errors[0], rtol=1e-6)
    assert math.isnan(r.std_errors[0])


@pytest.mark.parametrize(("hidden_um", "side"), [(12.0, -1), (70.0, 1)])
def test_round_trip_from_a_hidden_value_beyond_the_bounds_ends_at_the_nearer_one(rig_a, hidden_um, side):
    """Steady flows from d_eff outside 20-40 µm, 2 % noise: the fit stops at the bound on its side."""
    truth = cal.with_values(rig_a, cal.parse_fit(["powder.permeation_size"]), [hidden_um * 1e-6], source="h")
    gaps = np.linspace(0.06, 0.25, 10)
    base = {"gap_width_m": gaps, "frequency_hz": np.full(10, 25.0), "amplitude_m": np.full(10, 1e-3)}
    exact = cal.row_model(truth, base)["gap_velocity_m_s"]
    noisy = exact * (1 + 0.02 * np.random.default_rng(3).standard_normal(10))
    data = cal.DataSet("v.csv", "steady_flows", {**base, "gap_velocity_m_s": noisy}, ("gap_velocity_m_s",))
    r = cal.calibrate(rig_a, [data], cal.parse_fit(["powder.permeation_size=20um:40um"]))
    nearer = 20e-6 if abs(hidden_um - 20) < abs(hidden_um - 40) else 40e-6
    assert_allclose(r.values[0], nearer, rtol=1e-12)
    assert list(r.at_bound) == [side]
    (warning,) = bound_warnings(r.warnings)
    assert f"{'upper' if side > 0 else 'lower'} bound {nearer:.6g} m" in warning
    assert r.to_dict(None)["parameters"]["powder.permeation_size"]["std_error"] is None
    assert not r.identifiable
    # The same data without bounds: back near the hidden value, an ordinary interior optimum.
    free = cal.calibrate(rig_a, [data], cal.parse_fit(["powder.permeation_size"]))
    assert free.identifiable and not free.at_bound.any()
    assert abs(free.values[0] - hidden_um * 1e-6) < 3 * free.std_errors[0]


def test_a_key_the_data_hardly_depend_on_is_not_reported_at_its_bound(rig_a, shipped):
    """Steady flows do not depend on V: bounded away from its initial value it is 'hardly depend', only."""
    flows = [ds for ds in shipped if ds.kind == "steady_flows"]
    keys = cal.parse_fit(["powder.permeation_size,hopper.volume_below_gap=0.05m^3:0.1m^3"])
    r = cal.calibrate(rig_a, flows, keys)
    assert bound_warnings(r.warnings) == [] and not r.at_bound.any()
    (warning,) = [w for w in r.warnings if "volume_below_gap" in w]
    assert "hardly depend on hopper.volume_below_gap" in warning and "the bound nearest it" in warning
    assert_allclose(r.values[1], 0.05, rtol=1e-6)  # the initial 0.0444 m³ lies below the bound
    assert r.to_dict(None)["parameters"]["hopper.volume_below_gap"]["std_error"] is None


def test_the_plot_says_which_key_ended_at_a_bound(rig_a, shipped):
    at = cal.calibrate(
        rig_a, shipped, cal.parse_fit(["powder.permeation_size=20um:40um,hopper.volume_below_gap"])
    )
    title = cal.calibration_figure(at).get_suptitle()
    assert "powder.permeation_size at its upper bound 4e-05 m" in title
    inside = cal.calibrate(rig_a, shipped, cal.parse_fit(["powder.permeation_size=10um:100um"]))
    assert cal.calibration_figure(inside).get_suptitle() == ""


def test_within_the_relative_tolerance_of_a_bound_is_at_it():
    """trf stops strictly inside the bounds: a value BOUND_RTOL short of one is at it, 10 times that not."""
    lb, ub = np.array([-1.0, -1.0]), np.array([0.5, 0.5])
    eps = cal.BOUND_RTOL
    sides = cal.fit._bound_sides(np.array([ub[0] - 0.5 * eps, ub[1] - 10 * eps]), lb, ub)
    assert list(sides) == [1, 0]
    sides = cal.fit._bound_sides(np.array([lb[0] + 0.5 * eps, lb[1] + 10 * eps]), lb, ub)
    assert list(sides) == [-1, 0]
    unbounded = np.array([-np.inf, -np.inf]), np.array([np.inf, np.inf])
    assert list(cal.fit._bound_sides(np.array([-1e300, 1e300]), *unbounded)) == [0, 0]


def test_readme_and_help_show_what_the_user_sees(rig_a, shipped, capsys):
    """The README quotes the warning of its own bounded example as the fit writes it; --help names it."""
    readme = " ".join((ROOT / "README.md").read_text(encoding="utf-8").split())
    (command,) = [c for c in re.findall(r"\$ (pulsectl calibrate [^$]*?)(?= the table)", readme)]
    argv = shlex.split(command)[1:]
    assert main([*argv, "--json"]) == 0
    (warning,) = bound_warnings(strict_json(capsys.readouterr().out)["warnings"])
    (quoted,) = re.findall(r"the warning `(at bound: [^`]*?); \.\.\.`", readme)
    assert warning.startswith(quoted), (quoted, warning)
    with pytest.raises(SystemExit):
        main(["calibrate", "--help"])
    assert "at bound" in " ".join(capsys.readouterr().out.split())


def test_a_ctrl_c_whose_best_point_is_at_a_bound_says_so(rig_a, shipped):
    """Interrupted once the first stage has reached 40 µm: the best point is at it, the warning says so."""
    def stop(n, cost):
        if n == 30:
            raise KeyboardInterrupt

    keys = cal.parse_fit(["powder.permeation_size=20um:40um,hopper.volume_below_gap"])
    r = cal.calibrate(rig_a, shipped, keys, on_progress=stop)
    assert r.status == "interrupted" and r.std_errors is None and not r.identifiable
    assert_allclose(r.values[0], 40e-6, rtol=1e-12)
    (warning,) = bound_warnings(r.warnings)
    assert "upper bound 4e-05 m" in warning and "standard errors are those" not in warning
    assert "at its upper bound 4e-05 m: no standard error" in cal.calibrated_toml(r, SHIPPED)
