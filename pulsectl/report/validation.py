"""The validation report: ``python -m pulsectl.report`` writes docs/validation.md and docs/figures/.

Every model number in the report is computed here, from the shipped scenarios,
when the report is generated; the paper's statements (Tomas & Kache 2012) are
the fixed column beside
them, with a verdict that tells what was fitted (no test) from what was predicted.
Sections: the paper's statements against rigs A and B; the Fig. 6 curves
of both rigs; a pulsed against a continuous run of the same silo; pulse timing
with drive ramps and the tuned schedule; the known tension of the
calibration, stated, not hidden; the paper's text data fitted on rig A and
predicted for rig B; and what would follow from a reading of Fig. 6 that the
text does not give, kept apart and conditional (:mod:`pulsectl.report.paper_fit`).

Geometry, drive, powder, limits and schedules come from the scenario files
(``--scenarios DIR``) and the model (:mod:`plant_model`); the only numbers
typed are the paper's, named ``PAPER_*`` (:mod:`pulsectl.report.paper`), and
the report's own choices (which variants to run, how far to sweep), named as such.

Usage::

    python -m pulsectl.report [--out docs] [--scenarios scenarios]
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from scipy.optimize import brentq

from plant_model import annular_gap_area, peak_velocity
from plant_model.bridge import G
from plant_model.design import HopperDesign
from pulsectl import __version__
from pulsectl.analysis.cycles import RampCycleMap, plant_cycles
from pulsectl.analysis.figures import plot_fig6, plot_pulsed_vs_continuous, plot_tune_heatmap
from pulsectl.analysis.sweep import parse_vary, sweep
from pulsectl.analysis.tuning import tune_schedule
from pulsectl.errors import PulsectlError
from pulsectl.files import atomic_write
from pulsectl.report.paper import (  # the paper's numbers, typed once
    PAPER_B_MIN_REST_M,
    PAPER_BRIDGING_M2,
    PAPER_FIG6_AXIS_M_S,
    PAPER_FLOW_CAVEAT,
    PAPER_T76_S,
    PAPER_T_IDLE_MEASURED_S,
    PAPER_T_IDLE_S,
    PAPER_T_OP_MEASURED_S,
    PAPER_T_OP_S,
)
from pulsectl.report.paper_fit import _table, admissible_sizes, section_paper_calibration
from pulsectl.scenario.adapters import design_scenario, plant_inputs
from pulsectl.scenario.load import apply_overrides, load_scenario, parse_scenario
from pulsectl.scenario.settings import Scenario
from pulsectl.simulation.run import SimulationResult, simulate

__all__ = ["ReportError", "ReportScenarios", "build_report", "default_scenarios_dir", "main"]

#: The repository root, where the package is run from a checkout.
ROOT = Path(__file__).resolve().parents[2]

# ----------------------------------------------------------------------- the report's choices
#: The scenario files the report reads, below ``--scenarios``: rig A gap by gap, the 160 mm
#: gap with 3 s ramps, rig B gap by gap with both outlets (gap and outlet in mm, as named).
RIG_A_GAPS_MM = (40, 90, 160, 170)
RIG_B_GAPS_MM = (90, 160, 253, 325)
RIG_B_OUTLETS_MM = (273, 323)
REFERENCE_GAP_MM = 160
RAMPS_FILE = "rig_a_gap160_ramps3s.toml"
#: Fig. 6 sweeps of ``hopper.gap_width``: from this width, in ``FIG6_MAX_POINTS``... points, to
#: FIG6_SWEEP_TO_M or 1 mm below D/2, whichever is smaller (the gap must stay below D/2).
FIG6_SWEEP_FROM_M = 0.040
FIG6_SWEEP_TO_M = 0.400
#: A t_op just above the tuned one, the schedule an early estimate proposed, s: the knife edge;
#: that estimate had its peak reach EARLY_ESTIMATE_PEAK within three cycles.
KNIFE_PROBE_T_OP_S = 21.0
EARLY_ESTIMATE_PEAK = 0.94
#: Ψ is plotted over the first this many seconds of the runs of §3.
PSI_WINDOW_S = 400.0


class ReportError(PulsectlError, ValueError):
    """The report cannot be built from what it was given (e.g. no scenarios folder)."""


def default_scenarios_dir() -> Path:
    """The repository's ``scenarios/`` where the package runs from a checkout (it may not exist)."""
    return ROOT / "scenarios"


@dataclass(frozen=True)
class ReportScenarios:
    """The scenarios the report reads and their designs (Eqs. 27-34), loaded once."""

    folder: Path
    rig_a: dict[int, Scenario]
    rig_a_ramps: Scenario
    rig_b: dict[tuple[int, int], Scenario]
    design_a: dict[int, HopperDesign]
    design_b: dict[tuple[int, int], HopperDesign]

    @classmethod
    def load(cls, folder: str | Path) -> ReportScenarios:
        """Read the files named by ``RIG_A_GAPS_MM``, ``RIG_B_*`` and ``RAMPS_FILE`` from ``folder``."""
        folder = Path(folder)
        if not folder.is_dir():
            raise ReportError(f"--scenarios must be a folder of scenario files, got {str(folder)!r}")
        rig_a = {g: load_scenario(folder / f"rig_a_gap{g}.toml") for g in RIG_A_GAPS_MM}
        rig_b = {
            (g, o): load_scenario(folder / f"rig_b_gap{g}_outlet{o}.toml")
            for g in RIG_B_GAPS_MM
            for o in RIG_B_OUTLETS_MM
        }
        return cls(
            folder=folder,
            rig_a=rig_a,
            rig_a_ramps=load_scenario(folder / RAMPS_FILE),
            rig_b=rig_b,
            design_a={g: design_scenario(s) for g, s in rig_a.items()},
            design_b={k: design_scenario(s) for k, s in rig_b.items()},
        )

    @property
    def a(self) -> Scenario:
        """Rig A at the reference gap."""
        return self.rig_a[REFERENCE_GAP_MM]

    @property
    def d_a(self) -> HopperDesign:
        return self.design_a[REFERENCE_GAP_MM]

    def b(self, outlet_mm: int) -> Scenario:
        """Rig B at the reference gap with the given outlet."""
        return self.rig_b[(REFERENCE_GAP_MM, outlet_mm)]

    def d_b(self, outlet_mm: int) -> HopperDesign:
        return self.design_b[(REFERENCE_GAP_MM, outlet_mm)]


# ----------------------------------------------------------------------- formatting


def _variant(s: Scenario, source: str, **overrides: Any) -> Scenario:
    return parse_scenario(apply_overrides(s.raw, overrides), source=source)


def _gap_area(s: Scenario, b_m: float | None = None) -> float:
    """A_gap of Eq. 30 on the scenario's hopper diameter, at its own gap or at ``b_m``."""
    b = s.hopper.gap_width_m if b_m is None else b_m
    return float(annular_gap_area(s.hopper.diameter_m, b))


def _mm(x: float | None, digits: int = 0) -> str:
    return "—" if x is None else f"{x * 1e3:.{digits}f} mm"


def _s(x: float | None, digits: int = 1) -> str:
    return "—" if x is None else f"{x:.{digits}f} s"


def _ms(x: float | None) -> str:
    return "—" if x is None else f"{x * 1e3:.2f} ms"


def _re(neck) -> str:
    regime = neck.regime_dict()["regime"]
    return "—" if regime is None else f"Re {neck.reynolds:.3f} ({regime})"


def _um(x_m: float) -> str:
    return f"{x_m * 1e6:g} µm"


def _drive(s: Scenario) -> str:
    return f"{s.drive.frequency_hz:g} Hz × {s.drive.amplitude_m * 1e3:g} mm"


def _range(values: Sequence[float]) -> str:
    return "-".join(f"{v:g}" for v in values)


def _fraction(x: float) -> str:
    return {0.5: "half", 0.25: "a quarter"}.get(x, f"{x:.0%}")


def _words(n: int) -> str:
    """Small counts in words, as the prose has them."""
    return (
        ("no", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten")[n]
        if 0 <= n <= 10
        else str(n)
    )


def _fig6_summary(rows: list[dict[str, Any]], s: Scenario) -> dict[str, float]:
    b_min = rows[0]["gap_b_min_m"]
    first_ii = min((r["gap_area_m2"] for r in rows if r["region"] == "II"), default=math.nan)
    peak = max(rows, key=lambda r: r["realised_gap_velocity_m_s"])
    return {
        "b_min_m": b_min,
        "threshold_m2": _gap_area(s, b_min),
        "region_ii_from_m2": first_ii,
        "peak_v_m_s": peak["realised_gap_velocity_m_s"],
        "peak_at_m2": peak["gap_area_m2"],
    }


def _fig6_rows(s: Scenario, points: int) -> list[dict[str, Any]]:
    """The sweep of ``hopper.gap_width`` behind a Fig. 6 curve (rows that ran)."""
    stop_m = min(FIG6_SWEEP_TO_M, s.hopper.diameter_m / 2 - 0.001)
    vary = f"hopper.gap_width={FIG6_SWEEP_FROM_M * 1e3:g}mm:{stop_m * 1e3:.0f}mm:{points}"
    return [x for x in sweep(s, [parse_vary(vary)]).rows if x is not None]


# ----------------------------------------------------------------------- the sections


def _section_header(sc: ReportScenarios) -> str:
    return (
        "# Validation: the model against Tomas & Kache (2012)\n\n"
        "Generated by `python -m pulsectl.report` (pulsectl "
        f"{__version__}); do not edit by hand, run it again. Every model number below is computed from "
        "the shipped scenarios (`scenarios/`) with the reference limestone (an estimate, not measured "
        "data: the paper gives no material data). The paper's column quotes J. Tomas, G. Kache, *Int. J. "
        "Chem. Reactor Eng.* 10 (2012) A44.\n\n"
        "Verdicts: **fitted** marks a number the parameter set was chosen to reproduce (σ0 for b_min at "
        "rest, the vibration curve k_inf and v_c for rig A's bridging threshold, d_eff for the paper's "
        "model idle time of 60 s, not a measurement); reproducing it tests nothing. Only predictions, "
        "numbers that no parameter was tuned to, "
        "are called **agrees** or **does not agree**. Every conclusion below follows from numbers the "
        "paper's text gives (its equations, Table 1, the thresholds, the pulse-time ranges, Fig. 6's axes) "
        "unless it says which reading it rests on; the one reading of Fig. 6's points that the text does "
        "not give is used only in §7, conditionally. The paper itself says that its calculated and "
        f"measured flows differ: \"{PAPER_FLOW_CAVEAT}\" (section 3.2).\n"
    )


def _idle_b(sc: ReportScenarios) -> str:
    o1, o2 = RIG_B_OUTLETS_MM
    return f"{_s(sc.d_b(o1).t_idle_s, 0)} ({o1} mm outlet), {_s(sc.d_b(o2).t_idle_s, 0)} ({o2} mm)"


def _statement_rows(sc: ReportScenarios) -> list[list[str]]:
    """The rows of the §1 table: statement, the paper, rig A, rig B, verdict."""
    a, d_a = sc.a, sc.d_a
    o1 = RIG_B_OUTLETS_MM[0]
    d_b = sc.d_b(o1)
    thr_a = _gap_area(a, d_a.gap.b_min_m)
    thr_b = _gap_area(sc.b(o1), d_b.gap.b_min_m)
    flowing_a = [(g, d) for g, d in sc.design_a.items() if not d.gap.bridges]
    t_op_a = ", ".join(f"{g} mm: {_s(d.t_op_s)}" for g, d in flowing_a)
    t_op_b = ", ".join(f"{g} mm: {_s(sc.design_b[(g, o1)].t_op_s)}" for g in RIG_B_GAPS_MM)
    (g_hi1, d_hi1), (g_hi2, d_hi2) = flowing_a[-2:]
    psi_max = a.control.psi_max
    primary = _variant(
        a, "d_eff = d50", **{"powder.permeation_size": f"{a.primary_particle_size_m * 1e6:g} um"}
    )
    d_primary = design_scenario(primary)
    largest_a = max(s.hopper.gap_width_m for s in sc.rig_a.values())
    largest_b = max(s.hopper.gap_width_m for s in sc.rig_b.values())
    outlet_b = max(s.hopper.outlet_width_m for s in sc.rig_b.values())
    theta = math.degrees(a.hopper.half_angle_rad)
    t_op_m, t_idle_m = PAPER_T_OP_S, PAPER_T_IDLE_S
    idle_hi = PAPER_T_IDLE_MEASURED_S[1]
    t76_lo = PAPER_T76_S[0]
    facts = _geometry_facts(sc)
    return [
        [
            "b_min at rest, annular gap (wedge, Eq. 6)",
            _mm(PAPER_B_MIN_REST_M["wedge"]),
            _mm(d_a.b_min_rest_wedge_m),
            _mm(d_b.b_min_rest_wedge_m),
            f"**fitted**: σ0 = {a.powder.tensile_strength_pa:g} Pa was chosen to give it",
        ],
        [
            "b_min at rest, conical outlet (Eq. 6)",
            _mm(PAPER_B_MIN_REST_M["cone"]),
            _mm(d_a.b_min_rest_cone_m),
            _mm(d_b.b_min_rest_cone_m),
            "follows from the fit: Eq. 6 makes the cone exactly 2 × the wedge; agrees",
        ],
        [
            "every installed gap and outlet bridges at rest",
            "yes (full-scale tests)",
            f"largest gap {_mm(largest_a)}, outlet {_mm(a.hopper.outlet_width_m)}: all below b_min",
            f"largest gap {_mm(largest_b)}, outlet {_mm(outlet_b)}: all below",
            "agrees (predicted, given the fitted b_min)",
        ],
        [
            f"bridging threshold of Fig. 6 ({_drive(a)})",
            f"A_gap < {PAPER_BRIDGING_M2['A']:g} m² (A), < {PAPER_BRIDGING_M2['B']:g} m² (B)",
            f"A_gap < {thr_a:.3f} m² (b_gap < {_mm(d_a.gap.b_min_m, 1)})",
            f"A_gap < {thr_b:.3f} m² (same b_gap)",
            f"A **fitted** (k_inf, v_c set on it); B, predicted, does not agree: "
            f"{thr_b / PAPER_BRIDGING_M2['B'] - 1:+.0%} off",
        ],
        [
            f"operation time t_op at Ψ_max = {psi_max:g} (Eq. 33)",
            f"model {t_op_m:g} s; measured {_range(PAPER_T_OP_MEASURED_S)} s",
            t_op_a,
            t_op_b,
            f"A: with d_eff fitted to the paper's *model* idle of {t_idle_m:g} s, {g_hi1}/{g_hi2} mm give "
            f"{_s(d_hi1.t_op_s)}/{_s(d_hi2.t_op_s)}, below the measured {_range(PAPER_T_OP_MEASURED_S)} s; "
            "that follows from the fit to a model value, not from the measurements: on the text's data "
            f"(§6) d_eff {facts['size_lo_um']:.1f}-{facts['size_hi_um']:.1f} µm puts t_op and t_idle both "
            "inside their ranges, so no disagreement follows from the text",
        ],
        [
            "idle time t_idle (Eq. 34)",
            f"model {t_idle_m:g} s; measured {_range(PAPER_T_IDLE_MEASURED_S)} s",
            _s(d_a.t_idle_s),
            _idle_b(sc),
            f"A **fitted** (d_eff = {_um(a.powder.permeation_size_m)} chosen to give the paper's model "
            f"value {t_idle_m:g} s); B, predicted, **does not agree** if the measured range is rig B's "
            "(the sentence names no rig; see §5)",
        ],
        [
            f"flows behind {t_op_m:g}/{t_idle_m:g} s",
            "ṁ_I = 3·ṁ_II, duty 1/3, throughput ṁ_II",
            f"{REFERENCE_GAP_MM} mm: ṁ_I = {d_a.gap.mass_flow_kg_s / d_a.outlet.mass_flow_kg_s:.2f}·ṁ_II, "
            f"duty {d_a.duty_cycle:.3f}, throughput ṁ_II = {d_a.outlet.mass_flow_kg_s:.3f} kg/s; geometry "
            f"alone: ṁ_I/ṁ_II >= A_gap/A_outlet = {facts['floor'][160]:.2f} (160 mm), "
            f"{facts['floor'][170]:.2f} (170 mm) for any powder",
            f"{REFERENCE_GAP_MM} mm: ṁ_I = {d_b.gap.mass_flow_kg_s / d_b.outlet.mass_flow_kg_s:.2f}·ṁ_II",
            "throughput = ṁ_II holds by construction of Eqs. 33-34. The ratio 3 is out of reach of rig A's "
            "160 and 170 mm gaps with any powder: for b_gap >= b_outlet/2 = "
            f"{facts['half_outlet_mm']:.1f} mm the gap is never slower than the outlet (Eq. 14), so "
            f"ṁ_I/ṁ_II >= A_gap/A_outlet >= {facts['floor_half']:.2f} and t_op <= t_idle/"
            f"{facts['floor_half'] - 1:.2f}. The model's t_op reaches {t_op_m:g} s at b_gap "
            f"{facts['gap_30_mm']:.0f} mm (reference limestone); the geometric floor A_gap/A_outlet = 3 "
            f"falls at {facts['gap_floor3_mm']:.0f} mm, below b_outlet/2, where the floor does not bind",
        ],
        [
            "incipient time t76 (Eq. 17)",
            "tenths of a second to seconds",
            f"gap {_ms(d_a.gap.t76_s)}, outlet {_ms(d_a.outlet.t76_s)}",
            f"gap {_ms(d_b.gap.t76_s)}, outlet {_ms(d_b.outlet.t76_s)}",
            f"does not agree, and the paper's own numbers contradict it: t76 = v_st/(g(1 − b_min/b)) "
            "(Eq. 17) is kinematic, the same for any drag law at the same v_st; at Fig. 6's "
            f"v_st <= {PAPER_FIG6_AXIS_M_S * 1e3:g} mm/s it is <= {facts['t76_axis_ms']:.1f} ms at rig A's "
            f"flowing openings; \"tenths of a second\" needs v_st >= {facts['v_for_tenth_m_s']:.2f} m/s at "
            f"the outlet (without any drag {facts['v_free_m_s']:.2f} m/s, t76 {facts['t76_free_s']:.3f} s). "
            f"Free of the permeation model, t76·t_idle = Ψ_max·V/(A_outlet·g·(1 − b_min/b)) = "
            f"{facts['identity_per_m3']:.2f} s²/m³ × V on rig A: t76 >= {t76_lo:g} s with t_idle >= "
            f"{PAPER_T_IDLE_MEASURED_S[0]:g} s needs V >= {facts['v_for_tenth_m3']:.1f} m³ "
            f"(the frustum {d_a.hopper_volume_m3:.4f} m³)",
        ],
        [
            "permeation regime of Eq. 14: Re of Eq. 10 at v_st",
            "closed forms of Eqs. 14-24 written for turbulent permeation (drag ∝ v²)",
            f"gap {_re(d_a.gap)}, outlet {_re(d_a.outlet)}",
            f"gap {_re(d_b.gap)}, outlet {_re(d_b.outlet)}",
            "laminar (Re < 1, the Stokes bound of Eq. 8), the viscous term "
            f"{d_a.outlet.viscous_share:.0%} of Eu_B, as it must be at these velocities: Re = 1 at "
            f"{PAPER_FIG6_AXIS_M_S * 1e3:g} mm/s needs pores >= {facts['pore_re1_mm']:.2f} mm. Eq. 14 is "
            "solved with the full Eq. 13, so v_st holds; the regime does not change t76 (row above)",
        ],
        [
            f"mass flow at rig A's θ = {theta:.0f}° (Jenike's conical limit, φ_x = φ_W)",
            "Eq. 6 is Jenike's criterion for mass-flow hoppers",
            f"φ_e {math.degrees(d_a.jenike.phi_e_rad):.1f}° (Tomas's stationary locus at the outlet's "
            f"σ_1 {d_a.jenike.outlet_major_stress_pa:.0f} Pa): θ_max,cone "
            f"{math.degrees(d_a.theta_max_cone_rad):.1f}° < {theta:.0f}°: {d_a.cone_flow} flow at rest; "
            f"Jenike's cone b_min (H(θ) {d_a.jenike.jenike_h_cone:.2f}) "
            f"{_mm(d_a.jenike.jenike_b_min_cone_m)} against Eq. 6's {_mm(d_a.b_min_rest_cone_m)} "
            f"(shape factor {d_a.jenike.eq6_shape_factor_cone:.2f}); the annular gap (plane flow) not "
            "checked",
            f"{d_b.cone_flow} flow at rest (same θ and powder)",
            "does not agree at rest: Eq. 6 and the discharge rates are outside their ground; vibration "
            "raises the limit (the paper's Fig. 4) by an amount the paper does not give. Eq. 6's shape "
            "factor is below Jenike's H(θ), so Eq. 6 is the less conservative of the two",
        ],
        [
            f"d_eff = the primary size d50 = {_um(a.primary_particle_size_m)} (no fit)",
            f"t_idle measured {_range(PAPER_T_IDLE_MEASURED_S)} s",
            f"v_outlet {d_primary.outlet.velocity_m_s * 1e3:.2f} mm/s, ṁ_II "
            f"{d_primary.outlet.mass_flow_kg_s:.4f} kg/s, t_idle {_s(d_primary.eqs_33_34_t_idle_s, 0)}",
            "—",
            f"does not agree: t_idle {d_primary.eqs_33_34_t_idle_s / idle_hi:.0f} times the measured upper "
            "bound, the bridge far too slow; that is why d_eff is fitted (to the air channels of the "
            "dilating bridge, the paper's remark)",
        ],
        [
            "calculated against measured flows",
            f"\"{PAPER_FLOW_CAVEAT}\" (the paper's own caveat)",
            "—",
            "—",
            "the paper says its model and its measurements differ, not by how much: the text gives no "
            "measured flow rate to compare with",
        ],
        [
            "continuous vibration lowers the discharge rate",
            "yes",
            "only through the optional consolidation model (§3)",
            "as A",
            "not in the paper's equations; a modelling choice of ours",
        ],
    ]


def _geometry_facts(sc: ReportScenarios) -> dict[str, Any]:
    """The numbers of §1 that no powder parameter moves, and the gap at which t_op = 30 s."""
    a, d_a = sc.a, sc.d_a
    out_b = a.hopper.outlet_width_m
    area_out = math.pi / 4.0 * out_b**2
    floors = {g: _gap_area(sc.rig_a[g]) / area_out for g in (160, 170)}

    def t_op_at(b_m: float) -> float:
        probe = _variant(a, "t_op probe", **{"hopper.gap_width": f"{b_m * 1e3:.9g} mm"})
        return design_scenario(probe).t_op_s

    gap_30 = brentq(lambda b: t_op_at(b) - PAPER_T_OP_S, 0.10, 0.16, xtol=1e-7)
    # A_gap/A_outlet = 3: π(D·b − b²) = 3·A_outlet, the smaller root.
    diameter = a.hopper.diameter_m
    gap_floor3 = (diameter - math.sqrt(diameter**2 - 4.0 * 3.0 * area_out / math.pi)) / 2.0
    flowing = [(s, d) for s, d in ((sc.rig_a[g], sc.design_a[g]) for g in RIG_A_GAPS_MM) if not d.gap.bridges]
    drives = [G * (1.0 - d.gap.b_min_m / d.gap.width_m) for _, d in flowing]
    drives.append(G * (1.0 - d_a.outlet.b_min_m / d_a.outlet.width_m))
    outlet_drive = drives[-1]
    v_free = math.sqrt(
        out_b * outlet_drive / (4.0 * math.tan(a.hopper.half_angle_rad))
    )  # Eq. 14 without the drag term, the cone (m = 1)
    per_m3 = d_a.t76_t_idle_s2 / d_a.hopper_volume_m3
    # Re = (v/ε)·d·ρ_f/η = 1 at the axis's top velocity: the pore size that would leave the laminar regime.
    pore_re1 = a.powder.porosity * a.air.viscosity_pa_s / (PAPER_FIG6_AXIS_M_S * a.air.density_kg_m3)
    sizes = admissible_sizes(a)
    return {
        "floor": floors,
        "half_outlet_mm": out_b * 5e2,
        "floor_half": _gap_area(a, out_b / 2.0) / area_out,
        "gap_30_mm": gap_30 * 1e3,
        "gap_floor3_mm": gap_floor3 * 1e3,
        "t76_axis_ms": PAPER_FIG6_AXIS_M_S / min(drives) * 1e3,
        "v_for_tenth_m_s": PAPER_T76_S[0] * outlet_drive,
        "v_free_m_s": v_free,
        "t76_free_s": v_free / outlet_drive,
        "identity_per_m3": per_m3,
        "v_for_tenth_m3": PAPER_T76_S[0] * PAPER_T_IDLE_MEASURED_S[0] / per_m3,
        "pore_re1_mm": pore_re1 * 1e3,
        "size_lo_um": sizes[0] * 1e6,
        "size_hi_um": sizes[1] * 1e6,
    }


def _rig_a_table(sc: ReportScenarios) -> str:
    a = sc.a
    rows = [
        [
            _mm(s.hopper.gap_width_m),
            f"{_gap_area(s):.4f}",
            "bridges" if d.gap.bridges else f"{d.gap.velocity_m_s * 1e3:.1f}",
            _s(d.t_op_s),
            _s(d.t_idle_s),
        ]
        for s, d in ((sc.rig_a[g], sc.design_a[g]) for g in RIG_A_GAPS_MM)
    ]
    v_peak = float(peak_velocity(a.drive.frequency_hz, a.drive.amplitude_m))
    return (
        f"Rig A (D {_mm(a.hopper.diameter_m)}, outlet {_mm(a.hopper.outlet_width_m)}) gap by gap, at "
        f"{_drive(a)} (v_peak {v_peak:.3f} m/s):\n\n"
        + _table(["b_gap", "A_gap (m²)", "v_st,gap (mm/s)", "t_op", "t_idle"], rows)
        + "\n"
    )


def _rig_b_table(sc: ReportScenarios) -> str:
    o1, o2 = RIG_B_OUTLETS_MM
    rows = []
    for g in RIG_B_GAPS_MM:
        s, d1, d2 = sc.rig_b[(g, o1)], sc.design_b[(g, o1)], sc.design_b[(g, o2)]
        rows.append(
            [
                _mm(s.hopper.gap_width_m),
                f"{_gap_area(s):.4f}",
                f"{d1.gap.velocity_m_s * 1e3:.1f}",
                _s(d1.t_op_s),
                _s(d1.t_idle_s, 0),
                _s(d2.t_op_s),
                _s(d2.t_idle_s, 0),
            ]
        )
    head = ["b_gap", "A_gap (m²)", "v_st,gap (mm/s)"]
    head += [f"{what}, {o}" for o in (o1, o2) for what in ("t_op", "t_idle")]
    return (
        f"Rig B (D {_mm(sc.b(o1).hopper.diameter_m)}, frustum volume below the gap "
        f"{sc.d_b(o1).hopper_volume_m3:.3f} m³ with the {o1} mm outlet):\n\n" + _table(head, rows) + "\n"
    )


def section_statements(sc: ReportScenarios) -> str:
    """§1: the paper's statements beside rigs A and B, then both rigs gap by gap."""
    return "\n".join(
        [
            "## 1. The paper's statements and what the model gives\n\n"
            + _table(["statement", "paper", "model, rig A", "model, rig B", "verdict"], _statement_rows(sc))
            + "\n",
            _rig_a_table(sc),
            _rig_b_table(sc),
        ]
    )


def section_fig6(sc: ReportScenarios, figures: Path, points: int) -> tuple[str, list[tuple[str, dict]]]:
    """§2: the Fig. 6 curves of rig A and of rig B with both outlets; also returns their summaries."""
    a = sc.a
    runs = [("rig A", sc.a, PAPER_BRIDGING_M2["A"])]
    runs += [("rig B", sc.b(o), PAPER_BRIDGING_M2["B"]) for o in RIG_B_OUTLETS_MM]
    curves, summaries = [], []
    for rig, s, _ in runs:
        label = f"{rig}, outlet {_mm(s.hopper.outlet_width_m)}"
        rows = _fig6_rows(s, points)
        curves.append((label, rows))
        summaries.append((label, _fig6_summary(rows, s)))
    plot_fig6(
        figures / "fig6_rigs.png",
        curves,
        title=f"Fig. 6 of the model: steady gap velocity against A_gap ({_drive(a)}, reference limestone)",
        thresholds_m2=[paper for _, _, paper in runs],
        paper_axis_top_m_s=PAPER_FIG6_AXIS_M_S,
    )
    rows = [
        [
            label,
            f"{x['threshold_m2']:.3f} m²",
            f"{x['region_ii_from_m2']:.3f} m²",
            f"{x['peak_v_m_s'] * 1e3:.1f} mm/s at {x['peak_at_m2']:.3f} m²",
        ]
        for label, x in summaries
    ]
    text = (
        "## 2. Fig. 6: steady gap velocity against the gap area\n\n"
        "![Fig. 6 of the model for rigs A and B](figures/fig6_rigs.png)\n\n"
        "Each panel sweeps `hopper.gap_width` (`pulsectl sweep`). The solid line is the realised gap "
        "velocity: v_st,gap of Eq. 14 where the gap limits (region I), ṁ_II/(ρ_b·A_gap) where the outlet "
        "limits and throttles the gap (region II); dashed, what the gap alone would pass. The dotted line "
        "is the paper's bridging threshold. Shape as in the paper: bridging, a rise to a maximum, then the "
        "fall of region II.\n\n"
        + _table(["curve", "bridges below", "region II from", "highest realised v_gap"], rows)
        + "\n\nWhat the text gives of Fig. 6 is its axes (v_st,gap 0 to "
        f"{PAPER_FIG6_AXIS_M_S:g} m/s over A_gap 0 to 1 m²), the thresholds (compared in §1) and the shape; "
        "the model's curves lie within the axes and have the shape. The text gives no measured point, so "
        "no comparison of the velocities follows from it; what a reading of the plotted points would imply "
        "is §7, conditionally.\n"
    )
    return text, summaries


def _runs_of_the_same_silo(a: Scenario) -> dict[str, Scenario]:
    return {
        "pulsed, Eqs. 33-34": a,
        "continuous": _variant(a, "continuous", **{"control.mode": "continuous"}),
        "continuous, consolidation step model": _variant(
            a, "continuous, step", **{"control.mode": "continuous", "consolidation.model": "step"}
        ),
        "pulsed, consolidation step model": _variant(a, "pulsed, step", **{"consolidation.model": "step"}),
    }


def _plot_runs(path: Path, results: dict[str, SimulationResult], a: Scenario) -> None:
    """The two step-model runs that match a plain one in Ψ are drawn only where they differ."""
    styles = {
        "pulsed, Eqs. 33-34": dict(color="tab:blue", lw=2.6, ls="-"),
        "continuous": dict(color="tab:orange", lw=1.8, ls="--"),
        "continuous, consolidation step model": dict(color="tab:red", lw=1.6, ls="-", psi=False),
    }
    plot_pulsed_vs_continuous(
        path,
        results,
        styles=styles,
        title=f"Rig A, {_mm(a.hopper.gap_width_m)} gap, {a.fill_volume_m3:g} m³: pulsed (Eqs. 33-34) "
        "against continuous vibration",
        psi_window_s=PSI_WINDOW_S,
    )


def section_pulsed_vs_continuous(sc: ReportScenarios, figures: Path) -> str:
    """§3: the same silo run pulsed and continuous, with and without the consolidation step model."""
    a = sc.a
    runs = _runs_of_the_same_silo(a)
    results = {name: simulate(s) for name, s in runs.items()}
    rows = []
    for name, res in results.items():
        sm = res.summary
        rows.append(
            [
                name,
                sm["status"],
                f"{sm['mean_throughput_kg_s']:.3f}",
                f"{sm['duration_s'] / 3600:.2f} h",
                f"{sm['max_psi']:.3f}",
                f"{sm['time_above_psi_max_vibrating_s']:.0f} s",
                f"{sm['time_full_vibrating_s']:.0f} s",
            ]
        )
    _plot_runs(figures / "pulsed_vs_continuous.png", results, a)
    step = runs["pulsed, consolidation step model"].consolidation
    ramps = f"{a.drive.ramp_up_s:g} s" if a.drive.ramp_up_s == a.drive.ramp_down_s else "asymmetric"
    head = [
        "run",
        "end",
        "mean throughput (kg/s)",
        "silo empty after",
        "max Ψ",
        "vibrated with Ψ > Ψ_max",
        "vibrated full (Ψ = 1)",
    ]
    return (
        "## 3. Pulsed against continuous operation of the same silo\n\n"
        f"Rig A, {_mm(a.hopper.gap_width_m)} gap, {ramps} ramps, {a.fill_volume_m3:g} m³ of powder, run on "
        "the event-driven plant (`pulsectl simulate`) from full to empty.\n\n"
        + _table(head, rows)
        + "\n\n![Ψ and discharged mass, pulsed against continuous](figures/pulsed_vs_continuous.png)\n\n"
        "The paper's equations alone do not lower the throughput of continuous vibration: once the volume "
        "below the gap is full the gap is throttled to ṁ_II (region II), and the silo still discharges at "
        "ṁ_II. What continuous vibration does is keep the volume full and vibrated for "
        f"{results['continuous'].summary['time_full_vibrating_s'] / 3600:.2f} h, the condition under which "
        "the paper reports consolidation. Only with the optional consolidation model (`[consolidation] "
        f'model = "step"`: after {step.exposure_time_s:g} s vibrated above Ψ_max the outlet passes '
        f"{_fraction(step.outlet_flow_factor)} until the volume empties, "
        "our modelling choice, not the paper's numbers) does continuous running lose throughput, while the "
        "pulsed schedule, which never exceeds Ψ_max, keeps it.\n"
    )


def section_tuning(sc: ReportScenarios, figures: Path) -> str:
    """§4: the knife edge of the Eqs. 33-34 timer with drive ramps, and what ``pulsectl tune`` finds."""
    a, ramped = sc.a, sc.rig_a_ramps
    d_a, d_ramped = sc.d_a, design_scenario(ramped)
    # The timer as set by hand: Eqs. 33-34 to a tenth of a second, a little more, the paper's t_op.
    t_idle = round(d_ramped.t_idle_s, 1)
    knife = [round(d_ramped.t_op_s, 1), KNIFE_PROBE_T_OP_S, PAPER_T_OP_S]
    r = RampCycleMap([plant_inputs(ramped)]).evaluate(knife, t_idle)
    creep = plant_cycles(plant_inputs(ramped), KNIFE_PROBE_T_OP_S, t_idle).peaks
    reached = next((k + 1 for k, p in enumerate(creep) if p >= EARLY_ESTIMATE_PEAK), len(creep))
    tuned = tune_schedule(ramped)
    plot_tune_heatmap(figures / "tune_rig_a_ramps3s.png", tuned)
    tuned_0 = tune_schedule(a, resolution_s=0.0, verify=False)
    rows = [
        [
            _s(t),
            _s(t_idle),
            f"{r.max_psi[0, i]:.3f}",
            f"{r.mean_throughput_kg_s[0, i]:.4f}",
            str(r.status[0, i]),
        ]
        for i, t in enumerate(knife)
    ]
    rec, base = tuned.recommended, tuned.baseline
    rows.append(
        [
            f"{_s(rec.t_op_s)} (tuned)",
            _s(rec.t_idle_s),
            f"{rec.max_psi:.3f}",
            f"{rec.mean_throughput_kg_s:.4f}",
            rec.status,
        ]
    )
    return (
        "## 4. Pulse timing with drive ramps: the knife edge and the tuned schedule\n\n"
        f"Rig A, {_mm(ramped.hopper.gap_width_m)} gap, {ramped.drive.ramp_up_s:g} s VFD ramps "
        f"(`scenarios/{RAMPS_FILE}`), every cycle from "
        "start-up to steady cycling (ramp cycle map, checked against the event-driven plant):\n\n"
        + _table(["t_op", "t_idle", "max Ψ", "mean throughput (kg/s)", "steady state"], rows)
        + "\n\n"
        f"With {KNIFE_PROBE_T_OP_S:g} s the peaks creep {', '.join(f'{p:.3f}' for p in creep[:5])}, ... to 1 "
        f"in {len(creep)} cycles (the first estimate said {EARLY_ESTIMATE_PEAK:g} within three cycles; the "
        f"exact plant takes {_words(reached)}). "
        f"The plain Eqs. 33-34 schedule ({_s(base.t_op_s, 2)} / {_s(base.t_idle_s, 2)}) keeps the limit "
        f"(max Ψ {base.max_psi:.3f}) but discharges only {base.mean_throughput_kg_s:.4f} kg/s of "
        f"ṁ_II = {tuned.outlet_flow_kg_s:.4f} kg/s: the outlet starves late in the idle and early in the "
        f"ramp-up. `pulsectl tune` recommends {_s(rec.t_op_s)} / {_s(rec.t_idle_s)}: max Ψ {rec.max_psi:.4f} "
        f"in every cycle, {rec.mean_throughput_kg_s:.4f} kg/s "
        f"({rec.mean_throughput_kg_s / base.mean_throughput_kg_s - 1:+.1%}); with "
        f"{a.drive.ramp_up_s:g} s ramps it finds "
        f"{_s(tuned_0.optimum_unrounded[0], 2)} / {_s(tuned_0.optimum_unrounded[1], 2)}, the Eqs. 33-34 "
        f"schedule itself ({_s(d_a.t_op_s, 2)} / {_s(d_a.t_idle_s, 2)}), at "
        f"{tuned_0.recommended.mean_throughput_kg_s:.4f} kg/s = ṁ_II.\n\n"
        "![max Ψ and throughput over the (t_op, t_idle) plane](figures/tune_rig_a_ramps3s.png)\n"
    )


def section_tension(sc: ReportScenarios, summaries: list[tuple[str, dict]], points: int) -> str:
    """§5: what one parameter set for two rigs cannot reproduce, stated plainly, with what it rests on."""
    a = sc.a
    o1 = RIG_B_OUTLETS_MM[0]
    # V_hopper = t_idle·ṁ_II/(Ψ_max·ρ_b), Eq. 34 solved for the volume at the paper's idle time.
    v_needed = {
        o: PAPER_T_IDLE_S
        * sc.d_b(o).outlet.mass_flow_kg_s
        / (sc.b(o).control.psi_max * sc.b(o).powder.bulk_density_kg_m3)
        for o in RIG_B_OUTLETS_MM
    }
    o2 = RIG_B_OUTLETS_MM[1]
    thr_b = _gap_area(sc.b(o1), sc.d_b(o1).gap.b_min_m)
    return (
        "## 5. Known tension: what this calibration cannot reproduce\n\n"
        "Stated plainly, each with what it rests on; they follow from one estimated powder parameter set "
        "for two rigs.\n\n"
        f"1. **Rig B's idle times** (rests on assigning the measured ranges to rig B: the sentence names no "
        f"rig). The frustum below rig B's gap ({sc.d_b(o1).hopper_volume_m3:.3f} m³) "
        f"gives t_idle {_idle_b(sc)} by Eq. 34, far above the measured {_range(PAPER_T_IDLE_MEASURED_S)} s. "
        f"A {PAPER_T_IDLE_S:g} s idle on rig B needs V_hopper = t_idle·ṁ_II/(Ψ_max·ρ_b) = "
        f"{v_needed[o1]:.4f} m³ ({o1} mm) or {v_needed[o2]:.4f} m³ ({o2} mm): the volume a pulse fills "
        "there is far smaller than the cone, or the outlet passes far more than Eq. 14 gives, or the "
        "ranges are rig A's alone. Set `[hopper] volume_below_gap` from a measured idle time "
        '(scenarios/README.md, "Calibrating").\n'
        f"2. **Rig B's bridging threshold** (the text's data) comes out at {thr_b:.3f} m² against the "
        f"paper's {PAPER_BRIDGING_M2['B']:g} m²: the "
        f"vibration curve (k_inf {a.vibration.k_inf:g}, v_c {a.vibration.v_c:g} m/s) was set on rig A; rig "
        "B's drive and vibrating mass are not in the paper.\n"
        "3. **The vibration curve is set on one point.** k_inf and v_c were chosen on rig A's threshold at "
        "one drive setting; away from it b_min is an extrapolation, and curve shapes through the same "
        "point differ (`design` warns and gives the spread: at v_peak 0.10 m/s the gap's b_min is "
        f"{_spread_mm(a, 0.10)} over three shapes, so the 90 mm gap flows or bridges depending on the "
        "shape).\n"
        "4. **The throughput loss of continuous vibration** is not in the paper's equations (§3); its size "
        "here is that of our optional consolidation model.\n"
        "5. **Fig. 6's velocities** are not in the text; what a reading of them would imply is §7, "
        "conditionally.\n"
    )


def _spread_mm(s: Scenario, v_peak_m_s: float) -> str:
    d = design_hopper_at(s, v_peak_m_s)
    lo, hi = d.vibration_extrapolation.spread_m
    return f"{lo * 1e3:.0f}-{hi * 1e3:.0f} mm"


def design_hopper_at(s: Scenario, v_peak_m_s: float) -> HopperDesign:
    """The scenario's design at another v_peak (the drive's amplitude scaled to it)."""
    amplitude = v_peak_m_s / (2.0 * math.pi * s.drive.frequency_hz)
    return design_scenario(_variant(s, "v_peak probe", **{"drive.amplitude": f"{amplitude * 1e3:.9g} mm"}))


def build_report(out: Path, *, fig6_points: int = 120, scenarios: str | Path | None = None) -> Path:
    """Compute everything, write ``out/validation.md`` and ``out/figures/*.png``; return the report's path.

    ``scenarios`` is the folder of scenario files (default :func:`default_scenarios_dir`).
    """
    sc = ReportScenarios.load(default_scenarios_dir() if scenarios is None else scenarios)
    figures = out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    fig6, summaries = section_fig6(sc, figures, fig6_points)
    parts = [
        _section_header(sc),
        section_statements(sc),
        fig6,
        section_pulsed_vs_continuous(sc, figures),
        section_tuning(sc, figures),
        section_tension(sc, summaries, fig6_points),
        section_paper_calibration(sc.folder, out),
    ]
    path = out / "validation.md"
    with atomic_write(path) as f:
        f.write("\n".join(parts))
    return path


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m pulsectl.report [--out DIR] [--scenarios DIR]``: write DIR/validation.md, DIR/figures/."""
    parser = argparse.ArgumentParser(prog="python -m pulsectl.report", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out", default=str(ROOT / "docs"), help="output folder (default: docs/ of the repo)"
    )
    parser.add_argument(
        "--scenarios",
        default=str(default_scenarios_dir()),
        help="folder of the scenario files the report reads (default: scenarios/ of the repo)",
    )
    args = parser.parse_args(argv)
    try:
        path = build_report(Path(args.out), scenarios=args.scenarios)
    except (PulsectlError, OSError) as exc:
        print(f"pulsectl.report: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {path} and its figures in {path.parent / 'figures'}")
    return 0

