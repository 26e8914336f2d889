"""The calibration changes a scenario as SI values (``Scenario.with_values``), never through text.

Oracles: the loader's own quantity parser (``pulsectl.units.parse``), which only a text round trip
calls, refused for the whole fit; the fitted value read back from the written scenario, bit for bit.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from pulsectl import units
from pulsectl.analysis import calibration as cal
from pulsectl.scenario.load import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[2]
RIG_A = ROOT / "scenarios" / "rig_a_gap160.toml"


@pytest.fixture(scope="module")
def steady():
    """Rig A's steady flows at ten gaps and a drive (each row checked against the loader's rules)."""
    rig_a = load_scenario(RIG_A)
    truth = cal.with_values(rig_a, cal.parse_fit(["powder.permeation_size"]), [41e-6], source="truth")
    gaps = np.linspace(0.08, 0.25, 10)
    base = {"gap_width_m": gaps, "frequency_hz": np.full(10, 25.0), "amplitude_m": np.full(10, 1e-3)}
    noise = 1 + 0.02 * np.random.default_rng(4).standard_normal(10)
    v = cal.row_model(truth, base)["gap_velocity_m_s"] * noise
    return rig_a, cal.DataSet("s.csv", "steady_flows", {**base, "gap_velocity_m_s": v}, ("gap_velocity_m_s",))


def test_a_fit_parses_no_quantity_text(steady, monkeypatch):
    rig_a, data = steady

    def refuse(*args, **kwargs):
        raise AssertionError(f"a quantity parsed from text: {args!r}")

    monkeypatch.setattr(units, "parse", refuse)
    data.spec.check(data, rig_a)  # the rows' checks (gap, drive) as values too
    r = cal.calibrate(rig_a, [data], cal.parse_fit(["powder.permeation_size"]))
    assert abs(r.values[0] - 41e-6) < 3 * r.std_errors[0]


def test_the_calibrated_scenario_holds_the_fitted_value_exactly(steady):
    rig_a, data = steady
    r = cal.calibrate(rig_a, [data], cal.parse_fit(["powder.permeation_size"]))
    text = cal.calibrated_toml(r, [data.path])
    again = parse_scenario(tomllib.loads(text), source="calibrated.toml")
    assert again.powder.permeation_size_m == r.values[0] == r.scenario.powder.permeation_size_m
