"""The data-kind registry: a new kind is one class and one entry in ``KINDS``, nothing else edited.

Oracle: a dummy kind (the outlet's mass flow logged in t/h, a column no shipped kind reads)
registered in the test alone is read from its CSV, checked by its column's rule and fitted end to
end, recovering a hidden d_eff from data the closed form made (Eq. 28).
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from pulsectl.analysis import calibration as cal
from pulsectl.analysis.calibration import kinds
from pulsectl.cli import EXIT_ERROR, main
from pulsectl.scenario.load import load_scenario

ROOT = Path(__file__).resolve().parents[2]
RIG_A = ROOT / "scenarios" / "rig_a_gap160.toml"
PACKAGE = ROOT / "pulsectl" / "analysis" / "calibration"


class OutletTonnes(kinds.DataKind):
    """ṁ_II in t/h at a gap width: the outlet's flow as a plant's weigh belt logs it."""

    name = "outlet_tonnes"
    title = "outlet flows in t/h"
    required = ("gap_width_m", "outlet_t_h")
    measured = ("outlet_t_h",)

    def model(self, scenario, ds):
        return {"outlet_t_h": cal.row_model(scenario, ds.columns)["outlet_mass_flow_kg_s"] * 3.6}


@pytest.fixture
def registered(monkeypatch):
    monkeypatch.setitem(kinds.KINDS, OutletTonnes.name, OutletTonnes())
    monkeypatch.setitem(kinds.COLUMNS, "outlet_t_h", kinds.Column("mass flow", "t/h", 0.0, 1e3))


def test_a_new_kind_is_one_class_and_one_entry(registered, tmp_path):
    rig_a = load_scenario(RIG_A)
    keys = cal.parse_fit(["powder.permeation_size"])
    truth = cal.with_values(rig_a, keys, [42e-6], source="truth")
    gaps = np.linspace(0.06, 0.25, 8)
    flow = cal.row_model(truth, {"gap_width_m": gaps})["outlet_mass_flow_kg_s"] * 3.6
    noisy = flow * (1 + 0.02 * np.random.default_rng(4).standard_normal(gaps.size))
    path = tmp_path / "belt.csv"
    rows = "".join(f"{float(g)!r},{float(f)!r}\n" for g, f in zip(gaps, noisy, strict=True))
    path.write_text("gap_width_m,outlet_t_h\n" + rows)
    ds = cal.read_data(path, rig_a)
    assert ds.kind == "outlet_tonnes"
    r = cal.calibrate(rig_a, [ds], keys)
    assert abs(r.values[0] - 42e-6) < 3 * r.std_errors[0]
    assert r.residuals[0]["kind"] == "outlet_tonnes"


def test_a_new_kinds_column_rule_is_its_own(registered, tmp_path, capsys):
    path = tmp_path / "belt.csv"
    path.write_text("gap_width_m,outlet_t_h\n0.16,-2\n")
    assert (
        main(["calibrate", str(RIG_A), "--data", str(path), "--fit", "powder.permeation_size"]) == EXIT_ERROR
    )
    assert "line 2 column outlet_t_h must be >= 0 (mass flow in t/h), got -2" in capsys.readouterr().err


def kind_names_in(path: Path) -> list[str]:
    names = set(kinds.KINDS)
    return [
        node.value
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
        if isinstance(node, ast.Constant) and node.value in names
    ]


@pytest.mark.parametrize("module", ["data.py", "fit.py", "model.py", "output.py", "result.py", "keys.py"])
def test_no_module_but_the_registry_branches_on_a_kinds_name(module):
    """The fit, the reader, the model and the outputs ask the kind's class, never its name."""
    assert kind_names_in(PACKAGE / module) == []
