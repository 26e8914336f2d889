"""``pulsectl design SCENARIO [--json]``: the closed-form answer for one silo, hopper and powder."""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from plant_model.bridge import G
from plant_model.design import PHI_E_SOURCE_WORDS, HopperDesign
from pulsectl.commands import summary
from pulsectl.commands.options import load_checked
from pulsectl.files import dumps_json
from pulsectl.scenario.adapters import design_scenario
from pulsectl.scenario.settings import Scenario


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "design",
        help=summary("design"),
        description=(
            "Compute b_min of the annular gap and the outlet at rest and under the configured "
            "vibration, steady velocities, t76, the mass flows ṁ_I and ṁ_II, which bottleneck "
            "limits, the pulse schedule t_op/t_idle of Eqs. 33-34, duty cycle, mean throughput "
            "and the time to empty the silo."
        ),
    )
    p.add_argument("scenario", help="scenario file (TOML), e.g. scenarios/rig_a_gap160.toml")
    p.add_argument("--json", action="store_true", help="print the result as JSON (SI units)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    scenario = load_checked(args.scenario)
    design = design_scenario(scenario)
    if args.json:
        sys.stdout.write(dumps_json(design_json(scenario, design), indent=2) + "\n")
    else:
        sys.stdout.write(format_design(scenario, design))
    return 0


def design_json(scenario: Scenario, design: HopperDesign) -> dict[str, Any]:
    """The JSON of ``pulsectl design --json``: the design's keys plus the scenario's name and drive."""
    out = {"scenario": scenario.name, "source": scenario.source}
    out.update(design.to_dict())
    out["drive"] = {
        "frequency_hz": scenario.drive.frequency_hz,
        "amplitude_m": scenario.drive.amplitude_m,
    }
    out["gap_bridges"] = design.gap.bridges
    out["outlet_bridges"] = design.outlet.bridges
    out["shear_test"] = None if scenario.shear_test is None else scenario.shear_test.to_dict()
    return out


def format_design(scenario: Scenario, d: HopperDesign) -> str:
    """The human-readable table of ``pulsectl design``."""
    drive = scenario.drive
    accel_g = (2.0 * math.pi * drive.frequency_hz) ** 2 * drive.amplitude_m / G
    full_kg = d.hopper_volume_m3 * scenario.powder.bulk_density_kg_m3
    rows: list[str] = [
        f"{scenario.name}  ({scenario.source})",
        "",
        f"vibration        {drive.frequency_hz:g} Hz x {drive.amplitude_m * 1e3:g} mm -> "
        f"v_peak {d.peak_velocity_m_s:.3f} m/s, {accel_g:.2f} g",
        "                 (f and A act on b_min only through v_peak = 2π·f·A; the acceleration does "
        "not enter)",
        f"b_min at rest    wedge (gap) {d.b_min_rest_wedge_m * 1e3:.0f} mm, "
        f"cone (outlet) {d.b_min_rest_cone_m * 1e3:.0f} mm",
        *_jenike_rows(d),
        *_shear_test_rows(scenario),
        "",
        f"{'':18}{'gap (I, m=0)':>16}{'outlet (II, m=1)':>18}",
    ]

    def line(label: str, fmt, attr) -> str:
        return f"{label:18}{fmt(attr(d.gap)):>16}{fmt(attr(d.outlet)):>18}"

    def mm(x: float) -> str:
        return f"{x * 1e3:.1f} mm"

    rows += [
        line("width", mm, lambda b: b.width_m),
        line("b_min vibrated", mm, lambda b: b.b_min_m),
        line("area", lambda x: f"{x:.4f} m²", lambda b: b.area_m2),
        line("v_st", lambda x: f"{x * 1e3:.2f} mm/s", lambda b: b.velocity_m_s),
        line("t76", lambda x: "bridges" if x is None else f"{x * 1e3:.2f} ms", lambda b: b.t76_s),
        line("mass flow", lambda x: f"{x:.3f} kg/s", lambda b: b.mass_flow_kg_s),
        line("Re (Eq. 10)", lambda x: f"{x:.3g}", lambda b: b.reynolds),
        line("regime", lambda x: x or "-", lambda b: b.regime_dict()["regime"]),
        "",
        f"volume below gap {d.hopper_volume_m3:.4f} m³ ({full_kg:.1f} kg full)",
    ]
    if not d.bridges_at_rest["gap"]:
        rest = d.gap_at_rest
        rows.append(
            f"THE GAP DOES NOT BRIDGE AT REST: {rest.width_m * 1e3:.1f} mm > b_min {rest.b_min_m * 1e3:.1f} "
            f"mm with the drive off; it keeps flowing at {rest.mass_flow_kg_s:.3f} kg/s, "
            "pulsing cannot stop it"
        )
    for name, neck in (("GAP", d.gap), ("OUTLET", d.outlet)):
        if neck.bridges:
            rows.append(
                f"THE {name} BRIDGES: {neck.width_m * 1e3:.1f} mm <= b_min {neck.b_min_m * 1e3:.1f} mm "
                f"at v_peak {d.peak_velocity_m_s:.3f} m/s; it does not discharge"
            )
    region = "region I, the annular gap" if d.limiting == "gap" else "region II, the outlet"
    rows.append(f"limiting         {d.limiting} ({region})")
    if d.gap.bridges:
        rows.append("schedule         none: nothing passes the gap at this vibration")
    elif not d.schedule_applies:
        rows.append("schedule         NONE: Eqs. 33-34 do not hold for this hopper (warnings below)")
        if d.eqs_33_34_t_op_s is not None:
            idle = d.eqs_33_34_t_idle_s
            rows.append(
                f"                 (as written they would give t_op {d.eqs_33_34_t_op_s:.1f} s, t_idle "
                f"{'inf' if idle is None else f'{idle:.1f} s'}; do not use them)"
            )
    elif d.t_op_s is None:
        rows.append("schedule         continuous: ṁ_I <= ṁ_II, the gap cannot overfill the volume")
    else:
        idle = "never empties (the outlet bridges)" if d.t_idle_s is None else f"{d.t_idle_s:.1f} s"
        rows.append(
            f"schedule         t_op {d.t_op_s:.1f} s, t_idle {idle}  (Ψ_max {d.psi_max:g}, Eqs. 33-34)"
        )
    if d.duty_cycle is not None:
        rows.append(f"duty cycle       {d.duty_cycle:.3f}")
    if d.mean_throughput_kg_s is None:
        rows.append("mean throughput  not given: the closed form does not hold (warnings below)")
    else:
        rows.append(
            f"mean throughput  {d.mean_throughput_kg_s:.3f} kg/s ({d.mean_throughput_kg_s * 3.6:.2f} t/h)"
        )
    if d.mean_throughput_kg_s is None:
        rows.append(f"silo ({d.silo_fill_volume_m3:g} m³)    time to empty not given (simulate gives it)")
    elif d.silo_discharge_time_s is None:
        rows.append(f"silo ({d.silo_fill_volume_m3:g} m³)    never empties")
    else:
        t = d.silo_discharge_time_s
        rows.append(
            f"silo empty after {t:.0f} s ({t / 3600:.2f} h) for {d.silo_fill_volume_m3:g} m³ (Eq. 23)"
        )
    rows += _floor_rows(d)
    rows += _applicability_rows(scenario, d)
    return "\n".join(rows) + "\n"


def _jenike_rows(d: HopperDesign) -> list[str]:
    """Jenike's conical b_min (his H(θ)) beside Eq. 6's, at the same critical outlet stress."""
    j = d.jenike
    if j is None:
        return []
    return [
        f"  Jenike, cone   {j.jenike_b_min_cone_m * 1e3:.0f} mm (H(θ) {j.jenike_h_cone:.2f} against Eq. 6's "
        f"(m+1)·sin 2(θ+φ_W) {j.eq6_shape_factor_cone:.2f}, σ_1 at the outlet "
        f"{j.outlet_major_stress_pa:.0f} Pa)",
    ]


def _floor_rows(d: HopperDesign) -> list[str]:
    """What geometry alone fixes: the floor on ṁ_I/ṁ_II and the ceiling on t_op it puts."""
    ratio = d.mass_flow_ratio
    here = "" if ratio is None else f" (here {ratio:.2f})"
    if d.ratio_floor is None:
        return [
            "ratio floor      none: ṁ_I/ṁ_II >= A_gap/A_outlet needs b_gap >= b_outlet/2 "
            f"({d.outlet.width_m * 5e2:.1f} mm) and a flowing gap{here}"
        ]
    rows = [
        f"ratio floor      ṁ_I/ṁ_II >= A_gap/A_outlet = {d.ratio_floor:.2f} for any powder{here}: "
        "no powder key moves it"
    ]
    if d.t_op_ceiling_s is not None:
        rows.append(
            f"                 so t_op <= t_idle/(ratio floor − 1) = {d.t_op_ceiling_s:.1f} s at this t_idle"
        )
    return rows


def _shear_test_rows(scenario: Scenario) -> list[str]:
    """φ_i, φ_st and σ0 fitted to [powder.shear_test], with standard errors; none without one."""
    fit = scenario.shear_test
    if fit is None:
        return []
    return [
        f"shear test       φ_i {math.degrees(fit.internal_friction_angle_rad):.2f}° "
        f"± {math.degrees(fit.internal_friction_angle_std_error_rad):.2f}°, "
        f"φ_st {math.degrees(fit.stationary_friction_angle_rad):.2f}° "
        f"± {math.degrees(fit.stationary_friction_angle_std_error_rad):.2f}°, "
        f"σ0 {fit.tensile_strength_pa:.0f} ± {fit.tensile_strength_std_error_pa:.0f} Pa",
        f"                 (fitted to {fit.n_loci} yield loci, {fit.n_points} points, "
        f"rms residual {fit.rms_residual_pa:.3g} Pa; docs/model.md §6.8)",
    ]


def _applicability_rows(scenario: Scenario, d: HopperDesign) -> list[str]:
    """Mass-flow limit, permeation regime and the warnings: where the paper's equations stop holding."""
    j = d.jenike
    phi_e = math.degrees(
        scenario.powder.effective_friction_angle_or_default_rad if j is None else j.phi_e_rad
    )
    source = "" if j is None else f" ({PHI_E_SOURCE_WORDS[j.phi_e_source]})"
    phi_w = math.degrees(scenario.powder.wall_friction_angle_rad)
    theta, limit = math.degrees(d.half_angle_rad), math.degrees(d.theta_max_cone_rad)
    rows = [
        f"mass-flow limit  cone θ_max {limit:.1f}° (Jenike, φ_e {phi_e:.1f}°{source}, φ_W {phi_w:.1f}°): "
        f"θ {theta:.1f}° gives {d.cone_flow.upper()} FLOW at rest",
        "                 annular gap (plane flow): NOT CHECKED, Jenike's plane-flow boundary is a chart "
        "and is not computed here",
    ]
    regimes = {b.regime_dict()["regime"] for b in (d.gap, d.outlet) if b.velocity_m_s > 0.0}
    if regimes:
        t76 = sorted({f"{b.t76_s * 1e3:.2f}" for b in (d.gap, d.outlet) if b.t76_s is not None})
        rows.append(
            f"permeation       {'/'.join(sorted(regimes))} (Re < 1 laminar, > 1000 turbulent: "
            "the Stokes and Newton regimes of a sphere, Eq. 8)"
        )
        rows.append(
            f"t76              {'-'.join(t76)} ms = v_st/(g(1 − b_min/b)) (Eq. 17): kinematic, any drag "
            "law at this v_st gives it"
        )
        if d.t76_t_idle_s2 is not None:
            rows.append(
                "                 t76·t_idle = Ψ_max·V/(A_outlet·g·(1 − b_min/b)) = "
                f"{d.t76_t_idle_s2:.4g} s² ({d.t76_t_idle_s2 / d.hopper_volume_m3:.3g} s²/m³ × V), "
                "free of the powder's drag"
            )
    rows += [f"WARNING: {w}" for w in d.warnings]
    return rows


__all__ = ["add_parser", "design_json", "format_design", "run"]
