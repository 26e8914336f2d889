"""The closed-form design of a pulsed vibrating hopper: both bottlenecks and the Ψ_max schedule.

:func:`design_hopper` puts Eqs. 6, 14, 17, 23 and 27-34 together for one silo,
hopper, powder and drive: what ``pulsectl design`` prints. It also says where
those equations stop holding (:attr:`HopperDesign.schedule_applies`,
:attr:`HopperDesign.warnings`): a gap that does not bridge at rest, an outlet
that stops while the drive is off, funnel flow (Jenike's mass-flow limit) and
the permeation regime of Eq. 14. Beside them it gives what no powder parameter moves
(:func:`ratio_floor`, the t76 identity of :attr:`HopperDesign.t76_t_idle_s2`), Jenike's own
criterion at the stresses that act (:func:`jenike_check`) and whether the vibrated b_min is an
extrapolation of the vibration curve (:meth:`plant_model.vibration.VibrationCurve.extrapolation`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from plant_model.bottleneck import bottleneck_flow
from plant_model.bridge import (
    CONE,
    WEDGE,
    G,
    critical_major_stress,
    eq6_shape_factor,
    jenike_cone_shape_factor,
    jenike_minimum_outlet_width,
    powder_minimum_outlet_width,
)
from plant_model.discharge import discharge_time
from plant_model.errors import ModelError
from plant_model.hopper import HopperGeometry, idle_time, operation_time
from plant_model.mass_flow import conical_mass_flow_limit
from plant_model.materials import AIR, Fluid, Powder
from plant_model.permeation import (
    LAMINAR_RE,
    TURBULENT_RE,
    flow_regime,
)
from plant_model.settings import OUTLET_IDLE_BEHAVIOURS
from plant_model.shear import YieldLocusFit, effective_friction_angle, pre_shear_major_stress
from plant_model.vibration import Extrapolation, VibrationCurve


@dataclass(frozen=True)
class Bottleneck:
    """One bottleneck of the hopper: the annular gap (region I) or the outlet (region II)."""

    width_m: float
    b_min_m: float
    velocity_m_s: float
    mass_flow_kg_s: float
    area_m2: float
    t76_s: float | None
    reynolds: float = 0.0
    viscous_share: float | None = None

    @property
    def bridges(self) -> bool:
        """True where the bridge holds: width <= b_min at the present vibration."""
        return self.width_m <= self.b_min_m

    def to_dict(self) -> dict[str, Any]:
        return {
            "width_m": self.width_m,
            "b_min_m": self.b_min_m,
            "bridges": self.bridges,
            "velocity_m_s": self.velocity_m_s,
            "mass_flow_kg_s": self.mass_flow_kg_s,
            "area_m2": self.area_m2,
            "t76_s": self.t76_s,
        }

    def regime_dict(self) -> dict[str, Any]:
        """Re of Eq. 10 at v_st, its regime and the share of the viscous term in Eu_B (Eq. 13)."""
        return {
            "reynolds": self.reynolds,
            "regime": str(flow_regime(self.reynolds)) if self.velocity_m_s > 0.0 else None,
            "viscous_share": self.viscous_share,
        }


#: Where the effective angle of internal friction φ_e comes from (``mass_flow.phi_e_source``).
PHI_E_SOURCES = ("given", "shear_test", "yield_locus")
#: :data:`PHI_E_SOURCES` in words.
PHI_E_SOURCE_WORDS = {
    "given": "[powder] effective_friction_angle",
    "shear_test": "the shear test's stationary locus at the outlet's σ_1",
    "yield_locus": "Tomas's stationary locus at the outlet's σ_1",
}
#: The annular gap is plane flow; its mass-flow limit is not computed (see :func:`jenike_check`).
PLANE_FLOW_NOT_CHECKED = "not checked"


@dataclass(frozen=True)
class JenikeCheck:
    """Jenike's criteria at the stresses that act on the outlet (:func:`jenike_check`), SI units.

    ``phi_e_source`` is one of :data:`PHI_E_SOURCES`; ``tested_major_stress_pa`` the σ_1 range of a
    shear test's pre-shears (None without one); ``plane_flow`` is :data:`PLANE_FLOW_NOT_CHECKED`.
    """

    phi_e_rad: float
    phi_e_source: str
    outlet_major_stress_pa: float
    theta_max_cone_rad: float
    eq6_shape_factor_cone: float
    jenike_h_cone: float
    eq6_b_min_cone_m: float
    jenike_b_min_cone_m: float
    flow_factor: float
    plane_flow_factor: float
    plane_flow_factor_given: bool
    tested_major_stress_pa: tuple[float, float] | None = None
    plane_flow: str = PLANE_FLOW_NOT_CHECKED

    def to_dict(self) -> dict[str, Any]:
        return {
            "phi_e_deg": math.degrees(self.phi_e_rad),
            "phi_e_source": self.phi_e_source,
            "outlet_major_stress_pa": self.outlet_major_stress_pa,
            "tested_major_stress_pa": None
            if self.tested_major_stress_pa is None
            else list(self.tested_major_stress_pa),
            "eq6_shape_factor_cone": self.eq6_shape_factor_cone,
            "jenike_h_cone": self.jenike_h_cone,
            "eq6_b_min_cone_m": self.eq6_b_min_cone_m,
            "jenike_b_min_cone_m": self.jenike_b_min_cone_m,
            "flow_factor": self.flow_factor,
            "plane_flow_factor": self.plane_flow_factor,
            "plane_flow_factor_given": self.plane_flow_factor_given,
            "plane_flow_mass_flow": self.plane_flow,
        }


def effective_friction(powder: Powder, shear_test: YieldLocusFit | None = None) -> tuple[float, str, float]:
    """φ_e for Jenike's mass-flow limit, where it comes from, and the outlet's major stress σ_1 (Pa).

    ``given`` where the powder carries φ_e; else Tomas's stationary yield locus at the critical
    outlet's σ_1 (:func:`plant_model.bridge.critical_major_stress`,
    :func:`plant_model.shear.effective_friction_angle`), ``shear_test`` where φ_st and σ0 are the
    shear test's fit, ``yield_locus`` where they are the powder's own keys. σ0 = 0 gives φ_st exactly.

    >>> from plant_model.materials import REFERENCE_LIMESTONE
    >>> phi, source, sigma_1 = effective_friction(REFERENCE_LIMESTONE)
    >>> round(math.degrees(phi), 2), source, round(sigma_1)
    (58.48, 'yield_locus', 4623)
    """
    sigma_1 = float(
        critical_major_stress(
            internal_friction_angle_rad=powder.internal_friction_angle_rad,
            stationary_friction_angle_rad=powder.stationary_friction_angle_rad,
            tensile_strength_pa=powder.tensile_strength_pa,
            flow_factor=powder.flow_factor,
        )
    )
    if powder.effective_friction_angle_rad is not None:
        return powder.effective_friction_angle_rad, "given", sigma_1
    source = "shear_test" if shear_test is not None else "yield_locus"
    if powder.tensile_strength_pa == 0.0:
        return powder.stationary_friction_angle_rad, source, sigma_1
    phi_e = effective_friction_angle(
        sigma_1,
        stationary_friction_angle_rad=powder.stationary_friction_angle_rad,
        tensile_strength_pa=powder.tensile_strength_pa,
    )
    return float(phi_e), source, sigma_1


def jenike_check(
    powder: Powder, half_angle_rad: float, shear_test: YieldLocusFit | None = None
) -> JenikeCheck:
    """φ_e at the acting stress, the conical mass-flow limit with it, and Jenike's b_min beside Eq. 6's.

    Plane flow (the annular gap, a wedge) is not checked: Jenike's plane-flow boundary is a chart,
    its radial stress field exists far beyond any hopper angle of interest, so no closed-form limit
    follows from it, and no approximation of the chart could be taken from a primary source here.
    """
    phi_e, source, sigma_1 = effective_friction(powder, shear_test)
    tested = None
    if shear_test is not None and shear_test.pre_shear_normal_stress_pa:
        s1 = pre_shear_major_stress(
            np.asarray(shear_test.pre_shear_normal_stress_pa),
            stationary_friction_angle_rad=shear_test.stationary_friction_angle_rad,
            tensile_strength_pa=shear_test.tensile_strength_pa,
        )
        tested = (float(np.min(s1)), float(np.max(s1)))
    theta_max = float(conical_mass_flow_limit(phi_e, powder.wall_friction_angle_rad))
    eq6_factor = float(
        eq6_shape_factor(
            CONE, half_angle_rad=half_angle_rad, wall_friction_angle_rad=powder.wall_friction_angle_rad
        )
    )
    eq6_cone = float(powder_minimum_outlet_width(CONE, half_angle_rad=half_angle_rad, powder=powder))
    return JenikeCheck(
        phi_e_rad=float(phi_e),
        phi_e_source=source,
        outlet_major_stress_pa=sigma_1,
        theta_max_cone_rad=theta_max,
        eq6_shape_factor_cone=eq6_factor,
        jenike_h_cone=float(jenike_cone_shape_factor(half_angle_rad)),
        eq6_b_min_cone_m=eq6_cone,
        jenike_b_min_cone_m=float(jenike_minimum_outlet_width(half_angle_rad=half_angle_rad, powder=powder)),
        flow_factor=powder.flow_factor,
        plane_flow_factor=powder.plane_flow_factor_or_default,
        plane_flow_factor_given=powder.plane_flow_factor is not None,
        tested_major_stress_pa=tested,
    )


def ratio_floor(
    *,
    gap_width_m: float,
    outlet_width_m: float,
    gap_b_min_m: float,
    outlet_b_min_m: float,
    gap_area_m2: float,
    outlet_area_m2: float,
) -> float | None:
    """A_gap/A_outlet where it bounds ṁ_I/ṁ_II from below for any powder, else None.

    Eq. 14 is g(1 − b_min/b) = (2(m+1)·tan θ/b)·v² + (dp/dh_B)(v)/ρ_b, with one drag law
    (dp/dh_B)(v) and one ρ_b for gap (m = 0) and outlet (m = 1). Where b_gap >= b_outlet/2 the
    gap's inertial coefficient 2·tan θ/b_gap is at most the outlet's 4·tan θ/b_outlet, and where
    b_min,gap/b_gap <= b_min,outlet/b_outlet its drive is at least the outlet's; then at every v
    the gap's resistance is below the outlet's and its drive above, so v_gap >= v_outlet whatever
    the drag, ε, d_eff or ρ_b, and ṁ_I/ṁ_II = (A_gap·v_gap)/(A_outlet·v_outlet) >= A_gap/A_outlet.
    (With b_min,cone = 2·b_min,wedge, Eq. 6 and the vibration curve, both conditions are
    b_gap >= b_outlet/2.) Eqs. 33-34 then give t_op/t_idle = 1/(ṁ_I/ṁ_II − 1), so
    t_op <= t_idle/(A_gap/A_outlet − 1).

    >>> round(ratio_floor(gap_width_m=0.16, outlet_width_m=0.273, gap_b_min_m=0.0454, outlet_b_min_m=0.0908,
    ...                   gap_area_m2=0.2212, outlet_area_m2=0.05853), 2)
    3.78
    """
    if gap_width_m < 0.5 * outlet_width_m or gap_b_min_m / gap_width_m > outlet_b_min_m / outlet_width_m:
        return None
    if gap_width_m <= gap_b_min_m or outlet_width_m <= outlet_b_min_m:
        return None
    return gap_area_m2 / outlet_area_m2


@dataclass(frozen=True)
class HopperDesign:
    """Result of :func:`design_hopper`, SI units; ``None`` where a time does not exist.

    Attributes
    ----------
    t_op_s : float or None
        Eq. 33; None where ṁ_I <= ṁ_II (the drive may run continuously) and
        where the schedule does not apply (:attr:`schedule_applies`).
    t_idle_s : float or None
        Eq. 34; 0 where the drive may run continuously, None where the
        schedule does not apply (a gap or outlet that bridges under vibration,
        a gap open at rest, an outlet that stops while idle).
    duty_cycle : float or None
        t_op / (t_op + t_idle); 1 for continuous running, None where undefined.
    mean_throughput_kg_s : float or None
        The discharge rate the schedule sustains, min(ṁ_I, ṁ_II); None where
        the closed form cannot promise it (the outlet stops while idle).
    silo_discharge_time_s : float or None
        Eq. 23 for the silo's fill volume through the limiting bottleneck; None
        where nothing flows or the throughput is not promised.
    schedule_applies : bool
        Eqs. 33-34 hold for this hopper: the gap bridges at rest (stopping the
        drive stops ṁ_I), flows under vibration, and the outlet discharges ṁ_II
        throughout. Where False, ``t_op_s``, ``t_idle_s`` and ``duty_cycle`` are
        None and :attr:`warnings` says why; ``eqs_33_34_*`` keep what the
        equations would give (the timer ``simulate`` runs in schedule mode).
    warnings : tuple of str
        Plain sentences on every equation that does not hold here; empty if none.
    schedule_reasons : tuple of str
        Those of :attr:`warnings` that make ``schedule_applies`` False.
    theta_max_cone_rad : float
        Jenike's conical mass-flow limit for φ_e and φ_W
        (:func:`plant_model.mass_flow.conical_mass_flow_limit`).
    """

    gap: Bottleneck
    outlet: Bottleneck
    b_min_rest_wedge_m: float
    b_min_rest_cone_m: float
    peak_velocity_m_s: float
    hopper_volume_m3: float
    psi_max: float
    limiting: str
    t_op_s: float | None
    t_idle_s: float | None
    duty_cycle: float | None
    mean_throughput_kg_s: float | None
    silo_fill_volume_m3: float
    silo_discharge_time_s: float | None
    half_angle_rad: float = 0.0
    gap_at_rest: Bottleneck | None = None
    outlet_at_rest: Bottleneck | None = None
    outlet_when_idle: str = "keeps_flowing"
    schedule_applies: bool = True
    warnings: tuple[str, ...] = ()
    schedule_reasons: tuple[str, ...] = ()
    theta_max_cone_rad: float = math.pi / 2
    eqs_33_34_t_op_s: float | None = None
    eqs_33_34_t_idle_s: float | None = None
    eq23_silo_discharge_time_s: float | None = None
    ratio_floor: float | None = None
    t_op_ceiling_s: float | None = None
    t76_t_idle_s2: float | None = None
    jenike: JenikeCheck | None = None
    vibration_extrapolation: Extrapolation | None = None

    @property
    def mass_flow_ratio(self) -> float | None:
        """ṁ_I/ṁ_II, None where the outlet passes nothing."""
        m2 = self.outlet.mass_flow_kg_s
        return self.gap.mass_flow_kg_s / m2 if m2 > 0.0 else None

    @property
    def bridges_at_rest(self) -> dict[str, bool]:
        """Whether gap and outlet bridge with the drive off (b <= b_min at v_peak = 0)."""
        return {
            "gap": self.gap_at_rest is None or self.gap_at_rest.bridges,
            "outlet": self.outlet_at_rest is None or self.outlet_at_rest.bridges,
        }

    @property
    def cone_flow(self) -> str:
        """``mass`` where θ <= θ_max,cone (Eq. 6 holds), else ``funnel``."""
        return "mass" if self.half_angle_rad <= self.theta_max_cone_rad + 1e-12 else "funnel"

    def to_dict(self) -> dict[str, Any]:
        """The JSON of ``pulsectl design --json``."""
        return {
            "gap": self.gap.to_dict(),
            "outlet": self.outlet.to_dict(),
            "b_min_rest": {"wedge_m": self.b_min_rest_wedge_m, "cone_m": self.b_min_rest_cone_m},
            "peak_velocity_m_s": self.peak_velocity_m_s,
            "hopper_volume_m3": self.hopper_volume_m3,
            "psi_max": self.psi_max,
            "limiting": self.limiting,
            "t_op_s": self.t_op_s,
            "t_idle_s": self.t_idle_s,
            "duty_cycle": self.duty_cycle,
            "mean_throughput_kg_s": self.mean_throughput_kg_s,
            "silo_fill_volume_m3": self.silo_fill_volume_m3,
            "silo_discharge_time_s": self.silo_discharge_time_s,
            "bridges_at_rest": self.bridges_at_rest,
            "schedule_applies": self.schedule_applies,
            "warnings": list(self.warnings),
            "eqs_33_34": {"t_op_s": self.eqs_33_34_t_op_s, "t_idle_s": self.eqs_33_34_t_idle_s},
            "mass_flow": {
                "theta_max_cone_deg": math.degrees(self.theta_max_cone_rad),
                "cone": self.cone_flow,
                **(
                    {}
                    if self.jenike is None
                    else {
                        "phi_e_deg": math.degrees(self.jenike.phi_e_rad),
                        "phi_e_source": self.jenike.phi_e_source,
                        "plane_flow": self.jenike.plane_flow,
                    }
                ),
            },
            "ratio_floor": self.ratio_floor,
            "mass_flow_ratio": self.mass_flow_ratio,
            "t_op_ceiling_s": self.t_op_ceiling_s,
            "t76_t_idle_s2": self.t76_t_idle_s2,
            "jenike_b_min_cone_m": None if self.jenike is None else self.jenike.jenike_b_min_cone_m,
            "jenike": None if self.jenike is None else self.jenike.to_dict(),
            "vibration_extrapolation": (
                None if self.vibration_extrapolation is None else self.vibration_extrapolation.to_dict()
            ),
            "flow_regime": {
                "gap": self.gap.regime_dict(),
                "outlet": self.outlet.regime_dict(),
                "thresholds": {"laminar_below_re": LAMINAR_RE, "turbulent_above_re": TURBULENT_RE},
            },
            "outlet_when_idle": self.outlet_when_idle,
        }


def design_hopper(
    hopper: HopperGeometry,
    powder: Powder,
    *,
    peak_velocity_m_s: float,
    vibration: VibrationCurve | None = None,
    air: Fluid = AIR,
    psi_max: float = 0.8,
    silo_fill_volume_m3: float = 0.0,
    outlet_when_idle: str = "keeps_flowing",
    shear_test: YieldLocusFit | None = None,
) -> HopperDesign:
    """Both bottlenecks at the given vibration and the Ψ_max pulse schedule (Eqs. 6-34).

    ``outlet_when_idle`` is ``keeps_flowing`` (Eq. 34's assumption) or
    ``bridges_below_b_min`` (the outlet follows the present vibration, so it
    discharges its at-rest flow, often 0, while the drive is off). ``shear_test``, the fit of
    ``[powder.shear_test]`` where the scenario has one, names the source of φ_e.

    Examples
    --------
    >>> import math
    >>> from plant_model.materials import REFERENCE_LIMESTONE
    >>> rig_a = HopperGeometry(0.6, 0.16, 0.273, math.radians(30))
    >>> d = design_hopper(rig_a, REFERENCE_LIMESTONE, peak_velocity_m_s=0.157)
    >>> d.limiting, round(d.t_op_s, 1), round(d.t_idle_s), d.schedule_applies
    ('outlet', 19.6, 60, True)
    >>> d.cone_flow, round(math.degrees(d.theta_max_cone_rad), 1)
    ('funnel', 23.4)
    >>> round(d.ratio_floor, 2), round(d.t_op_ceiling_s, 1), round(d.t76_t_idle_s2 / d.hopper_volume_m3, 2)
    (3.78, 21.5, 2.09)
    """
    if outlet_when_idle not in OUTLET_IDLE_BEHAVIOURS:
        raise ModelError(
            f"outlet_when_idle must be one of {', '.join(OUTLET_IDLE_BEHAVIOURS)}, got {outlet_when_idle!r}"
        )
    curve = vibration or VibrationCurve()
    rest = powder_minimum_outlet_width([WEDGE, CONE], half_angle_rad=hopper.half_angle_rad, powder=powder)
    b_min_wedge, b_min_cone = curve.b_min(peak_velocity_m_s, shape=[WEDGE, CONE], b_min_rest_wedge_m=rest[0])
    gap = _bottleneck(hopper.gap_width_m, float(b_min_wedge), WEDGE, hopper.gap_area_m2, hopper, powder, air)
    outlet = _bottleneck(
        hopper.outlet_width_m, float(b_min_cone), CONE, hopper.outlet_area_m2, hopper, powder, air
    )
    # With the drive off: the vibration curve at v_peak = 0 (what the plant uses, = Eq. 6 by default).
    rest_wedge, rest_cone = curve.b_min(0.0, shape=[WEDGE, CONE], b_min_rest_wedge_m=rest[0])
    gap_rest = _bottleneck(
        hopper.gap_width_m, float(rest_wedge), WEDGE, hopper.gap_area_m2, hopper, powder, air
    )
    outlet_rest = _bottleneck(
        hopper.outlet_width_m, float(rest_cone), CONE, hopper.outlet_area_m2, hopper, powder, air
    )
    volume = hopper.hopper_volume_m3
    rho = powder.bulk_density_kg_m3
    m1, m2 = gap.mass_flow_kg_s, outlet.mass_flow_kg_s
    limiting = "gap" if m1 <= m2 else "outlet"
    t_op = _finite_or_none(operation_time(psi_max, rho, volume, m1, m2))
    if m1 == 0.0:
        # The gap bridges at this vibration: no schedule discharges anything.
        t_idle, duty = None, None
    elif t_op is None:
        t_idle: float | None = 0.0
        duty: float | None = 1.0
    else:
        t_idle = _finite_or_none(idle_time(psi_max, rho, volume, m2))
        duty = None if t_idle is None else t_op / (t_op + t_idle)
    neck = gap if limiting == "gap" else outlet
    throughput: float | None = min(m1, m2)
    silo_time = None
    if throughput > 0.0 and silo_fill_volume_m3 > 0.0:
        silo_time = float(discharge_time(silo_fill_volume_m3, neck.area_m2, neck.velocity_m_s, neck.t76_s))
    jenike = jenike_check(powder, hopper.half_angle_rad, shear_test)
    phi_e = jenike.phi_e_rad
    theta_max = jenike.theta_max_cone_rad
    pulsed = m1 > 0.0 and t_op is not None  # the drive must stop now and then
    outlet_idle_kg_s = outlet_rest.mass_flow_kg_s if outlet_when_idle == "bridges_below_b_min" else m2
    warnings, applies = _applicability(
        gap=gap,
        outlet=outlet,
        gap_rest=gap_rest,
        outlet_rest=outlet_rest,
        pulsed=pulsed,
        outlet_idle_kg_s=outlet_idle_kg_s,
        outlet_when_idle=outlet_when_idle,
        peak_velocity_m_s=float(peak_velocity_m_s),
    )
    reasons = tuple(warnings)
    promise_throughput = not (pulsed and outlet_idle_kg_s != m2)
    if half_angle_above(hopper.half_angle_rad, theta_max):
        warnings.append(
            f"funnel flow at rest: the half-angle θ {math.degrees(hopper.half_angle_rad):.1f}° is above "
            f"Jenike's conical mass-flow limit {math.degrees(theta_max):.1f}° "
            f"(φ_e {math.degrees(phi_e):.1f}° from {PHI_E_SOURCE_WORDS[jenike.phi_e_source]}, "
            f"φ_W {math.degrees(powder.wall_friction_angle_rad):.1f}°); "
            "Eq. 6 (b_min) and the discharge rates of Eqs. 14-28 presume mass flow and do not hold in "
            "funnel flow (vibration raises the limit, the paper's Fig. 4, by an amount it does not give)"
        )
    extrapolation = curve.extrapolation(float(peak_velocity_m_s), b_min_rest_wedge_m=float(rest[0]))
    if extrapolation.extrapolated:
        warnings.append(_extrapolation_warning(extrapolation))
    floor = ratio_floor(
        gap_width_m=hopper.gap_width_m,
        outlet_width_m=hopper.outlet_width_m,
        gap_b_min_m=gap.b_min_m,
        outlet_b_min_m=outlet.b_min_m,
        gap_area_m2=gap.area_m2,
        outlet_area_m2=outlet.area_m2,
    )
    ceiling = None
    if floor is not None and floor > 1.0 and t_idle is not None and t_idle > 0.0:
        ceiling = t_idle / (floor - 1.0)
    identity = None
    if outlet.width_m > outlet.b_min_m:
        # t76·t_idle with v_st cancelled: Eq. 17 times Eq. 34, free of the drag law.
        identity = psi_max * volume / (outlet.area_m2 * G * (1.0 - outlet.b_min_m / outlet.width_m))
    return HopperDesign(
        gap=gap,
        outlet=outlet,
        b_min_rest_wedge_m=float(rest[0]),
        b_min_rest_cone_m=float(rest[1]),
        peak_velocity_m_s=float(peak_velocity_m_s),
        hopper_volume_m3=volume,
        psi_max=psi_max,
        limiting=limiting,
        t_op_s=t_op if applies else None,
        t_idle_s=t_idle if applies else None,
        duty_cycle=duty if applies else None,
        mean_throughput_kg_s=throughput if promise_throughput else None,
        silo_fill_volume_m3=silo_fill_volume_m3,
        silo_discharge_time_s=silo_time if promise_throughput else None,
        half_angle_rad=float(hopper.half_angle_rad),
        gap_at_rest=gap_rest,
        outlet_at_rest=outlet_rest,
        outlet_when_idle=outlet_when_idle,
        schedule_applies=applies,
        warnings=tuple(warnings),
        schedule_reasons=reasons,
        theta_max_cone_rad=theta_max,
        eqs_33_34_t_op_s=t_op,
        eqs_33_34_t_idle_s=t_idle,
        eq23_silo_discharge_time_s=silo_time,
        ratio_floor=floor,
        t_op_ceiling_s=ceiling,
        t76_t_idle_s2=identity,
        jenike=jenike,
        vibration_extrapolation=extrapolation,
    )


def _extrapolation_warning(x: Extrapolation) -> str:
    lo, hi = x.calibrated_at_m_s
    where = f"{lo:.3f} m/s" if lo == hi else f"{lo:.3f}-{hi:.3f} m/s"
    text = (
        f"b_min under vibration is extrapolated: v_peak {x.peak_velocity_m_s:.3f} m/s is away from where the "
        f"vibration curve was set ({where})"
    )
    spread = x.spread_m
    if spread is None:
        return text + "; the table holds its end value there"
    return (
        text + f"; curve shapes through the same points give the gap b_min {spread[0] * 1e3:.1f}-"
        f"{spread[1] * 1e3:.1f} mm (the cone twice that), so the flows and times rest on the curve's shape"
    )


def half_angle_above(half_angle_rad: float, theta_max_rad: float) -> bool:
    """θ beyond the mass-flow limit, with a round-off margin (a hopper built at the limit is mass flow)."""
    return half_angle_rad > theta_max_rad + 1e-12


def _mm(x: float) -> str:
    return f"{x * 1e3:.1f} mm"


def _applicability(
    *, gap, outlet, gap_rest, outlet_rest, pulsed, outlet_idle_kg_s, outlet_when_idle, peak_velocity_m_s
) -> tuple[list[str], bool]:
    """The warnings on Eqs. 33-34 and whether they hold (see :attr:`HopperDesign.schedule_applies`)."""
    warnings: list[str] = []
    applies = True
    if gap.mass_flow_kg_s == 0.0:
        applies = False
        warnings.append(
            f"the gap bridges under vibration ({_mm(gap.width_m)} <= b_min {_mm(gap.b_min_m)} at v_peak "
            f"{peak_velocity_m_s:.3f} m/s): nothing discharges, there is no schedule"
        )
    elif outlet.mass_flow_kg_s == 0.0:
        applies = False
        warnings.append(
            f"the outlet bridges under vibration ({_mm(outlet.width_m)} <= b_min {_mm(outlet.b_min_m)} at "
            f"v_peak {peak_velocity_m_s:.3f} m/s): nothing leaves the hopper, there is no schedule"
        )
    if not gap_rest.bridges and pulsed:
        # (Run continuously, ṁ_I <= ṁ_II, the drive never stops and the gap's state at rest is moot.)
        applies = False
        m_rest = gap_rest.mass_flow_kg_s
        tail = (
            f"That is more than the outlet's {outlet_idle_kg_s:.3f} kg/s while idle, so the volume below "
            "the gap fills even with the drive off and no pulse timing can hold Ψ_max"
            if m_rest > outlet_idle_kg_s
            else "So Eqs. 33-34 do not give the pulse times (pulsectl tune searches for them)"
        )
        warnings.append(
            f"the gap does not bridge at rest: b_gap {_mm(gap.width_m)} > b_min,wedge "
            f"{_mm(gap_rest.b_min_m)} at rest, so it keeps flowing at {m_rest:.3f} kg/s with the drive off. "
            f"Pulsing cannot stop this gap: Eqs. 33-34 presume that it stops. {tail}"
        )
    if pulsed and outlet_idle_kg_s != outlet.mass_flow_kg_s and outlet.mass_flow_kg_s > 0.0:
        applies = False
        state = (
            f"it bridges at rest ({_mm(outlet.width_m)} <= b_min,cone {_mm(outlet_rest.b_min_m)})"
            if outlet_rest.bridges
            else f"it discharges {outlet_idle_kg_s:.3f} kg/s at rest"
        )
        warnings.append(
            f"outlet_when_idle = {outlet_when_idle}: Eq. 34 and the mean throughput presume the outlet keeps "
            f"discharging ṁ_II {outlet.mass_flow_kg_s:.3f} kg/s while the drive is off, but {state}; "
            "t_idle, the throughput and the silo's discharge time do not follow from the closed form "
            "(pulsectl simulate gives them)"
        )
    return warnings, applies


def _bottleneck(width, b_min, shape, area, hopper: HopperGeometry, powder: Powder, air: Fluid) -> Bottleneck:
    flow = bottleneck_flow(
        width, b_min, shape=shape, area_m2=area, half_angle_rad=hopper.half_angle_rad, powder=powder, air=air
    )
    v = float(flow.velocity_m_s)
    return Bottleneck(
        width_m=float(width),
        b_min_m=float(b_min),
        velocity_m_s=v,
        mass_flow_kg_s=float(flow.mass_flow_kg_s),
        area_m2=float(area),
        t76_s=float(flow.t76_s) if v > 0.0 else None,
        reynolds=float(flow.reynolds),
        viscous_share=float(flow.viscous_share) if v > 0.0 else None,
    )


def _finite_or_none(x) -> float | None:
    value = float(np.asarray(x))
    return value if math.isfinite(value) else None
