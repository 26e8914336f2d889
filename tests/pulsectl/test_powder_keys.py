"""Issue 21: the powder keys that keep ρ_b and ε consistent, and what ``design`` says with them.

- ``[powder] particle_density``: ρ_b = ρ_s·(1 − ε) within 0.5 % where all three are given, else one
  line naming file, key, rule and numbers; :func:`coupled_density_overrides` moves them together.
- ``design`` names φ_e's source (the shear test's locus where a test is given), says that plane flow
  is not checked and that f and A act only through v_peak, and warns where b_min is extrapolated.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from numpy.testing import assert_allclose

from pulsectl.cli import main
from pulsectl.scenario.adapters import design_scenario
from pulsectl.scenario.load import apply_overrides, load_scenario, parse_scenario
from pulsectl.scenario.powder import coupled_density_overrides

ROOT = Path(__file__).resolve().parents[2]
RIG_A_160 = ROOT / "scenarios" / "rig_a_gap160.toml"
SHEAR_TEST = ROOT / "scenarios" / "rig_a_gap160_shear_test.toml"


def write(tmp_path: Path, path: Path, **overrides) -> Path:
    data = apply_overrides(load_scenario(path).raw, overrides)
    lines = []
    for section, table in data.items():
        if not isinstance(table, dict):
            lines.insert(0, f"{section} = {json.dumps(table)}")
            continue
        lines.append(f"[{section}]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in table.items() if not isinstance(v, dict)]
    out = tmp_path / "variant.toml"
    out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return out


def test_consistent_particle_density_is_accepted_and_changes_nothing(capsys, tmp_path):
    """2700·(1 − 0.722) = 750.6 kg/m³ against 751: 0.05 % off, inside 0.5 %; the design is the same."""
    path = write(tmp_path, RIG_A_160, **{"powder.particle_density": "2700 kg/m^3"})
    assert main(["design", str(path), "--json"]) == 0
    with_rho_s = json.loads(capsys.readouterr().out)
    assert main(["design", str(RIG_A_160), "--json"]) == 0
    plain = json.loads(capsys.readouterr().out)
    assert with_rho_s["t_op_s"] == plain["t_op_s"] and with_rho_s["t_idle_s"] == plain["t_idle_s"]


def test_inconsistent_bulk_density_is_one_line_with_the_numbers(capsys, tmp_path):
    """ρ_b +13 % at fixed ε and ρ_s: 850 against 2700·0.278 = 750.6 kg/m³, +13.2 %."""
    path = write(
        tmp_path, RIG_A_160, **{"powder.particle_density": "2700 kg/m^3", "powder.bulk_density": "850 kg/m^3"}
    )
    assert main(["design", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "variant.toml: [powder] bulk_density must equal particle_density·(1 − porosity)" in err
    assert "2700 kg/m^3·(1 − 0.722) = 750.6 kg/m^3 within 0.5%, got 850 kg/m^3 (+13.2%)" in err


def test_calibration_coupling_moves_bulk_density_with_porosity():
    """ε 0.722 → 0.70 at ρ_s 2701.4 kg/m³: ρ_b = 2701.4·0.30 = 810.42 kg/m³, and the scenario that
    results passes the loader's rule; back from ρ_b: ε = 1 − 751/2701.4 = 0.72200."""
    base = load_scenario(RIG_A_160)
    s = parse_scenario(apply_overrides(base.raw, {"powder.particle_density": "2701.4 kg/m^3"}), source="x")
    overrides = coupled_density_overrides(s, {"powder.porosity": 0.70})
    moved = parse_scenario(apply_overrides(s.raw, overrides), source="moved")
    assert_allclose(moved.powder.bulk_density_kg_m3, 810.42, rtol=1e-9)
    back = coupled_density_overrides(s, {"powder.bulk_density": "751 kg/m^3"})
    assert_allclose(back["powder.porosity"], 1 - 751 / 2701.4, rtol=1e-9)
    assert coupled_density_overrides(base, {"powder.porosity": 0.70}) == {"powder.porosity": 0.70}
    # The model's counterpart on a parsed powder.
    assert_allclose(s.powder.with_porosity(0.70).bulk_density_kg_m3, 810.42, rtol=1e-9)


def test_coupling_changes_what_a_porosity_step_does_to_the_outlet_flow():
    """ṁ_II = ρ_b·A·v: ρ_b +13 % at fixed ε raises it 13 % times v's own change; with ε = 1 − ρ_b/ρ_s
    the denser, less porous bed is less permeable and ṁ_II moves the other way (issue 21: +35 % against
    −3.7 %). The oracle is the sign: coupled and uncoupled steps must not agree."""
    base = load_scenario(RIG_A_160)
    s = parse_scenario(apply_overrides(base.raw, {"powder.particle_density": "2701.4 kg/m^3"}), source="x")
    m0 = design_scenario(s).outlet.mass_flow_kg_s
    rho_new = 1.13 * s.powder.bulk_density_kg_m3
    alone = parse_scenario(
        apply_overrides(base.raw, {"powder.bulk_density": f"{rho_new} kg/m^3"}), source="a"
    )
    coupled = parse_scenario(
        apply_overrides(s.raw, coupled_density_overrides(s, {"powder.bulk_density": f"{rho_new} kg/m^3"})),
        source="c",
    )
    up = design_scenario(alone).outlet.mass_flow_kg_s / m0 - 1.0
    down = design_scenario(coupled).outlet.mass_flow_kg_s / m0 - 1.0
    assert up > 0.13 and down < 0.0


def test_design_names_the_shear_tests_phi_e_and_its_tested_range(capsys):
    assert main(["design", str(SHEAR_TEST), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["mass_flow"]["phi_e_source"] == "shear_test"
    lo, hi = out["jenike"]["tested_major_stress_pa"]
    assert 0 < lo < hi
    assert out["mass_flow"]["plane_flow"] == "not checked"


def test_design_text_says_what_it_does_not_check_and_how_the_drive_acts(capsys, tmp_path):
    assert main(["design", str(RIG_A_160)]) == 0
    text = capsys.readouterr().out
    assert "annular gap (plane flow): NOT CHECKED" in text
    assert "only through v_peak" in text
    assert "ratio floor      ṁ_I/ṁ_II >= A_gap/A_outlet = 3.78" in text
    assert "kinematic" in text and "turbulent permeation" not in text
    slow = write(tmp_path, RIG_A_160, **{"drive.frequency": "16 Hz"})
    assert main(["design", str(slow), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["vibration_extrapolation"]["extrapolated"] is True
    assert any("extrapolated" in w for w in out["warnings"])
    assert_allclose(out["peak_velocity_m_s"], 2 * math.pi * 16 * 1e-3, rtol=1e-12)


@pytest.mark.parametrize(("frequency", "amplitude"), [("25 Hz", "1 mm"), ("50 Hz", "0.5 mm")])
def test_the_same_v_peak_is_the_same_design(capsys, tmp_path, frequency, amplitude):
    path = write(tmp_path, RIG_A_160, **{"drive.frequency": frequency, "drive.amplitude": amplitude})
    assert main(["design", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert_allclose([out["t_op_s"], out["t_idle_s"]], [19.57, 59.75], atol=0.005)
    assert out["vibration_extrapolation"]["extrapolated"] is False
