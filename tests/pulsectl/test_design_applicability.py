"""Issue 8, items 2-4: ``design``, ``simulate`` and ``tune`` say where Eqs. 33-34 stop holding.

The oracle for every closed-form number is the event-driven plant (``simulate``), an independent
integration of the mass balance: where ``design`` gives a number, the plant must reproduce it;
where ``design`` says the closed form does not hold, the plant must show that it does not.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from plant_model.bridge import WEDGE, powder_minimum_outlet_width
from plant_model.design import HopperDesign
from pulsectl.cli import main
from pulsectl.scenario.adapters import design_scenario
from pulsectl.scenario.load import apply_overrides, load_scenario, parse_scenario
from pulsectl.scenario.settings import Scenario
from pulsectl.simulation.run import simulate

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = sorted((ROOT / "scenarios").glob("*.toml"))
RIG_A_160 = ROOT / "scenarios" / "rig_a_gap160.toml"
APPLICABILITY_KEYS = {"bridges_at_rest", "schedule_applies", "warnings", "mass_flow", "flow_regime"}


def variant(path: Path, **overrides) -> Scenario:
    base = load_scenario(path)
    return parse_scenario(apply_overrides(base.raw, overrides), source=f"{path.name}+{sorted(overrides)}")


def write_variant(tmp_path: Path, path: Path, **overrides) -> Path:
    """The scenario file with keys replaced, written as TOML (values are strings or numbers)."""
    data = apply_overrides(load_scenario(path).raw, overrides)
    lines = []
    for section, table in data.items():
        if not isinstance(table, dict):
            lines.insert(0, f"{section} = {json.dumps(table)}")
            continue
        lines.append(f"[{section}]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in table.items()]
    out = tmp_path / "variant.toml"
    out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return out


def design_json(capsys, path: Path) -> dict:
    assert main(["design", str(path), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


# -- design --json: the keys of the contract --------------------------------------------------------


def test_happy_path_keeps_its_numbers_and_says_only_funnel_flow(capsys):
    out = design_json(capsys, RIG_A_160)
    assert APPLICABILITY_KEYS <= out.keys()
    assert out["bridges_at_rest"] == {"gap": True, "outlet": True}
    assert out["schedule_applies"] is True
    # validation.md: rig A 160 mm, t_op 19.6 s, t_idle 60 s, ṁ_II 0.446 kg/s.
    assert_allclose([out["t_op_s"], out["t_idle_s"]], [19.57, 59.75], atol=0.005)
    assert_allclose(out["mean_throughput_kg_s"], 0.4460, atol=5e-5)
    assert out["eqs_33_34"] == {"t_op_s": out["t_op_s"], "t_idle_s": out["t_idle_s"]}
    # 30° against Jenike's 24.2°: funnel flow at rest, the only warning.
    assert out["mass_flow"]["cone"] == "funnel"
    assert len(out["warnings"]) == 1 and out["warnings"][0].startswith("funnel flow at rest")
    for neck in ("gap", "outlet"):
        regime = out["flow_regime"][neck]
        assert regime["regime"] == "laminar" and 0.02 < regime["reynolds"] < 0.05


def test_warnings_is_an_empty_list_where_everything_holds(capsys, tmp_path):
    """θ = 20° is within the mass-flow limit (24.2°): nothing to warn about."""
    out = design_json(capsys, write_variant(tmp_path, RIG_A_160, **{"hopper.half_angle": "20 deg"}))
    assert out["warnings"] == [] and out["schedule_applies"] is True
    assert out["mass_flow"]["cone"] == "mass"


def test_effective_friction_angle_given_moves_the_limit_and_names_its_source(capsys, tmp_path):
    """Without the key φ_e comes from Tomas's stationary locus at the outlet stress (58.48°, 23.45°).
    φ_e = 40° given, by hand: (1 − 0.64279)/1.28558 = 0.27786, arccos = 73.868°; arcsin(0.37461/0.64279)
    = 35.645°; 90 − 36.934 − (22 + 35.645)/2 = 24.24°. φ_e = 60°: (1 − 0.8660)/1.7321 = 0.07735,
    arccos = 85.564°; arcsin(0.37461/0.86603) = 25.630°; 90 − 42.782 − (22 + 25.630)/2 = 23.40°."""
    default = design_json(capsys, RIG_A_160)["mass_flow"]
    assert default["phi_e_source"] == "yield_locus"
    assert_allclose(default["theta_max_cone_deg"], 23.45, atol=0.01)
    same = write_variant(tmp_path, RIG_A_160, **{"powder.effective_friction_angle": "40 deg"})
    given_40 = design_json(capsys, same)["mass_flow"]
    assert given_40["phi_e_source"] == "given" and given_40["phi_e_deg"] == pytest.approx(40.0, abs=1e-12)
    assert_allclose(given_40["theta_max_cone_deg"], 24.24, atol=0.01)
    path = write_variant(tmp_path, RIG_A_160, **{"powder.effective_friction_angle": "60 deg"})
    assert_allclose(design_json(capsys, path)["mass_flow"]["theta_max_cone_deg"], 23.40, atol=0.01)


# -- item 2: a gap that does not bridge at rest ---------------------------------------------------


@pytest.mark.parametrize(
    ("path", "overrides"),
    [
        (RIG_A_160, {"powder.tensile_strength": "100 Pa"}),
        (ROOT / "scenarios" / "rig_b_gap325_outlet273.toml", {"hopper.gap_width": "500 mm"}),
    ],
    ids=["rig_a_sigma0_100Pa", "rig_b_gap500"],
)
def test_gap_open_at_rest_has_no_schedule_and_says_why(capsys, tmp_path, path, overrides):
    scenario_path = write_variant(tmp_path, path, **overrides)
    s = load_scenario(scenario_path)
    # Eq. 6 at rest, computed here: the gap is wider.
    b_rest = float(
        powder_minimum_outlet_width(WEDGE, half_angle_rad=s.hopper.half_angle_rad, powder=s.powder)
    )
    assert s.hopper.gap_width_m > b_rest
    out = design_json(capsys, scenario_path)
    assert out["bridges_at_rest"]["gap"] is False
    assert out["schedule_applies"] is False
    assert out["t_op_s"] is None and out["t_idle_s"] is None and out["duty_cycle"] is None
    warning = next(w for w in out["warnings"] if "does not bridge at rest" in w)
    assert "Pulsing cannot stop this gap" in warning
    assert f"b_gap {s.hopper.gap_width_m * 1e3:.1f} mm" in warning
    assert f"b_min,wedge {b_rest * 1e3:.1f} mm at rest" in warning
    assert main(["design", str(scenario_path)]) == 0
    text = capsys.readouterr().out
    assert "THE GAP DOES NOT BRIDGE AT REST" in text and "schedule         NONE" in text


def test_simulate_with_ramps_runs_and_says_the_schedule_cannot_hold(capsys, tmp_path):
    """σ0 = 100 Pa, 3 s ramps: once a brentq crash; now a run that reports Ψ = 1 and the reason."""
    path = write_variant(
        tmp_path,
        RIG_A_160,
        **{
            "powder.tensile_strength": "100 Pa",
            "drive.ramp_up": "3 s",
            "drive.ramp_down": "3 s",
            "silo.fill_volume": "0.3 m^3",
        },
    )
    assert main(["simulate", str(path), "--json", "--no-progress"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["status"] == "empty"
    assert summary["schedule_applies"] is False
    assert any("does not bridge at rest" in w for w in summary["warnings"])
    assert summary["gap_bridged_time_s"] == 0.0  # the gap passes powder all the time
    assert summary["max_psi"] == pytest.approx(1.0)
    assert main(["simulate", str(path), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "EQS. 33-34 DO NOT APPLY" in text and "does not bridge at rest" in text


def test_tune_gives_the_reason_when_nothing_is_feasible(capsys, tmp_path):
    path = write_variant(tmp_path, RIG_A_160, **{"powder.tensile_strength": "100 Pa"})
    assert main(["tune", str(path), "--json", "--grid", "4"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "infeasible" and out["schedule_applies"] is False
    assert "does not bridge at rest" in out["reason"] and "no pulse timing can hold Ψ_max" in out["reason"]
    assert main(["tune", str(path), "--grid", "4"]) == 1
    text = capsys.readouterr().out
    assert "NO FEASIBLE SCHEDULE" in text and "why: the gap does not bridge at rest" in text


# -- item 3: outlet_when_idle ------------------------------------------------------------------------


def test_bridging_outlet_when_idle_promises_no_throughput_and_the_plant_agrees(capsys, tmp_path):
    path = write_variant(
        tmp_path,
        RIG_A_160,
        **{"hopper.outlet_when_idle": "bridges_below_b_min", "silo.fill_volume": "0.3 m^3"},
    )
    out = design_json(capsys, path)
    assert out["schedule_applies"] is False
    assert out["mean_throughput_kg_s"] is None and out["t_idle_s"] is None
    assert out["silo_discharge_time_s"] is None
    assert any("outlet_when_idle = bridges_below_b_min" in w for w in out["warnings"])
    # What the closed form would have promised, against the plant: a quarter of it, and Ψ = 1.
    run = simulate(load_scenario(path))
    assert run.summary["mean_throughput_kg_s"] < 0.5 * out["outlet"]["mass_flow_kg_s"]
    assert run.summary["max_psi"] == pytest.approx(1.0)


# -- every design output against simulate -------------------------------------------------------------


def closed_form_failures(d: HopperDesign, summary: dict, events: list[dict]) -> list[str]:
    """The promises of Eqs. 33-34 and 23 that the plant's run breaks (empty: all kept).

    Promises (0 s ramps, start from an empty volume): Ψ reaches Ψ_max first at t_op, the volume is
    empty at t_op + t_idle, Ψ never exceeds Ψ_max, the mean throughput is min(ṁ_I, ṁ_II), and the
    run takes Eq. 23's silo discharge time.
    """
    t_op, t_idle = d.eqs_33_34_t_op_s, d.eqs_33_34_t_idle_s
    promised = min(d.gap.mass_flow_kg_s, d.outlet.mass_flow_kg_s)
    failures = []
    if summary["discharged_kg"] <= 0.0:
        return ["nothing discharged"]
    if t_op is not None:
        rising = [
            e["t_s"] for e in events if e["event"] == "level" and e.get("rising") and e["psi"] == d.psi_max
        ]
        if not rising or not math.isclose(rising[0], t_op, rel_tol=1e-9):
            failures.append(f"Ψ_max first reached at {rising[:1]}, not t_op {t_op}")
        empty = [e["t_s"] for e in events if e["event"] == "hopper_empty"]
        if t_idle is None or not empty or not math.isclose(empty[0], t_op + t_idle, rel_tol=1e-9):
            failures.append(f"volume empty first at {empty[:1]}, not t_op + t_idle")
    if summary["max_psi"] > d.psi_max + 1e-9:
        failures.append(f"max Ψ {summary['max_psi']}")
    if not math.isclose(summary["mean_throughput_kg_s"], promised, rel_tol=1e-6):
        failures.append(f"throughput {summary['mean_throughput_kg_s']} against {promised}")
    # Eq. 23 adds t76·ln 2 of start-up (Eq. 24) to V/(A·v_st); the plant's flows start at once.
    neck = d.gap if d.limiting == "gap" else d.outlet
    eq23 = d.eq23_silo_discharge_time_s
    if eq23 is None or not math.isclose(
        summary["duration_s"], eq23 - (neck.t76_s or 0.0) * math.log(2.0), rel_tol=1e-6
    ):
        failures.append(f"duration {summary['duration_s']} against Eq. 23 {eq23}")
    return failures


def check_design_against_simulate(scenario: Scenario) -> HopperDesign:
    """The plant keeps every promise of a design that applies, and breaks one of a design that does not."""
    d = design_scenario(scenario)
    # Events are rows, so the summary is exact whatever the sampling; a coarse one keeps the trace
    # short where tiny flows make the run long.
    expected_s = d.eq23_silo_discharge_time_s or 3600.0
    run = simulate(scenario, sample_interval_s=max(expected_s, 3600.0) / 20.0)
    failures = closed_form_failures(d, run.summary, run.events)
    if d.schedule_applies:
        assert failures == [], (scenario.source, failures)
        # The numbers design prints are those the plant met.
        if d.t_op_s is not None:
            assert d.t_op_s == d.eqs_33_34_t_op_s and d.t_idle_s == d.eqs_33_34_t_idle_s
        assert_allclose(run.summary["mean_throughput_kg_s"], d.mean_throughput_kg_s, rtol=1e-6)
    else:
        assert d.warnings and failures, (scenario.source, d.warnings)
        assert d.t_op_s is None and d.t_idle_s is None and d.duty_cycle is None
    if d.mean_throughput_kg_s is not None and d.silo_discharge_time_s is not None and run.status == "empty":
        assert_allclose(run.summary["mean_throughput_kg_s"], d.mean_throughput_kg_s, rtol=1e-3)
    return d


def short_fill(scenario: Scenario, cycles: float = 4.0) -> Scenario:
    """0 s ramps and a fill of a few pulse cycles (at least 4 full volumes): cheap, exact for Eqs. 33-34."""
    d = design_scenario(scenario)
    rho = scenario.powder.bulk_density_kg_m3
    fill_kg = cycles * max(d.gap.mass_flow_kg_s * (d.eqs_33_34_t_op_s or 0.0), rho * d.hopper_volume_m3)
    overrides = {
        "drive.ramp_up": "0 s",
        "drive.ramp_down": "0 s",
        "silo.fill_volume": f"{fill_kg / rho!r} m^3",
        "control.mode": "schedule",
    }
    for key in ("control.t_op", "control.t_idle"):
        overrides[key] = None
    return parse_scenario(apply_overrides(scenario.raw, overrides), source=scenario.source)


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
@pytest.mark.parametrize("idle", ["keeps_flowing", "bridges_below_b_min"])
def test_design_agrees_with_simulate_on_every_shipped_scenario(path, idle):
    # The design is held against a plant that is what it knows: a [truth] (a plant that differs
    # from the lab sheet on purpose) is left out here; tests/pulsectl/test_truth.py holds the
    # mismatch against Eqs. 32-34.
    raw = {k: v for k, v in load_scenario(path).raw.items() if k != "truth"}
    scenario = parse_scenario(apply_overrides(raw, {"hopper.outlet_when_idle": idle}), source=str(path))
    check_design_against_simulate(short_fill(scenario))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    gap_mm=st.floats(30.0, 290.0),
    outlet_mm=st.floats(120.0, 500.0),
    sigma0=st.floats(60.0, 1200.0),
    d_eff_um=st.floats(15.0, 60.0),
    theta_deg=st.floats(15.0, 40.0),
    frequency_hz=st.floats(12.0, 40.0),
    idle=st.sampled_from(["keeps_flowing", "bridges_below_b_min"]),
)
def test_design_agrees_with_simulate_on_random_scenarios(
    gap_mm, outlet_mm, sigma0, d_eff_um, theta_deg, frequency_hz, idle
):
    base = load_scenario(RIG_A_160)
    raw = apply_overrides(
        base.raw,
        {
            "hopper.gap_width": f"{gap_mm} mm",
            "hopper.outlet_width": f"{outlet_mm} mm",
            "hopper.half_angle": f"{theta_deg} deg",
            "hopper.outlet_when_idle": idle,
            "powder.tensile_strength": f"{sigma0} Pa",
            "powder.permeation_size": f"{d_eff_um} um",
            "drive.frequency": f"{frequency_hz} Hz",
        },
    )
    check_design_against_simulate(short_fill(parse_scenario(raw, source="random")))
