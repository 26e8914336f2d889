"""The closed-form design of a pulsed vibrating hopper: both bottlenecks and the Ψ_max schedule.

:func:`design_hopper` puts Eqs. 6, 14, 17, 23 and 27-34 together for one silo,
hopper, powder and drive: what ``pulsectl design`` prints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from plant_model.bridge import CONE, WEDGE, powder_minimum_outlet_width
from plant_model.discharge import discharge_time, incipient_time, steady_discharge_velocity
from plant_model.hopper import HopperGeometry, idle_time, mass_flow, operation_time
from plant_model.materials import AIR, Fluid, Powder
from plant_model.vibration import VibrationCurve


@dataclass(frozen=True)
class Bottleneck:
    """One bottleneck of the hopper: the annular gap (region I) or the outlet (region II)."""

    width_m: float
    b_min_m: float
    velocity_m_s: float
    mass_flow_kg_s: float
    area_m2: float
    t76_s: float | None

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


@dataclass(frozen=True)
class HopperDesign:
    """Result of :func:`design_hopper`, SI units; ``None`` where a time does not exist.

    Attributes
    ----------
    t_op_s : float or None
        Eq. 33; None where ṁ_I <= ṁ_II (the drive may run continuously) and
        where the gap bridges.
    t_idle_s : float or None
        Eq. 34; 0 where the drive may run continuously, None where the gap
        bridges or where the outlet bridges under vibration (ṁ_II = 0: the
        volume never empties).
    duty_cycle : float or None
        t_op / (t_op + t_idle); 1 for continuous running, None where undefined.
    mean_throughput_kg_s : float
        The discharge rate the schedule sustains: min(ṁ_I, ṁ_II).
    silo_discharge_time_s : float or None
        Eq. 23 for the silo's fill volume through the limiting bottleneck; None
        where nothing flows.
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
    mean_throughput_kg_s: float
    silo_fill_volume_m3: float
    silo_discharge_time_s: float | None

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
) -> HopperDesign:
    """Both bottlenecks at the given vibration and the Ψ_max pulse schedule (Eqs. 6-34).

    Examples
    --------
    >>> import math
    >>> from plant_model.materials import REFERENCE_LIMESTONE
    >>> rig_a = HopperGeometry(0.6, 0.16, 0.273, math.radians(30))
    >>> d = design_hopper(rig_a, REFERENCE_LIMESTONE, peak_velocity_m_s=0.157)
    >>> d.limiting, round(d.t_op_s, 1), round(d.t_idle_s)
    ('outlet', 19.6, 60)
    """
    curve = vibration or VibrationCurve()
    rest = powder_minimum_outlet_width([WEDGE, CONE], half_angle_rad=hopper.half_angle_rad, powder=powder)
    b_min_wedge, b_min_cone = curve.b_min(peak_velocity_m_s, shape=[WEDGE, CONE], b_min_rest_wedge_m=rest[0])
    gap = _bottleneck(hopper.gap_width_m, float(b_min_wedge), WEDGE, hopper.gap_area_m2, hopper, powder, air)
    outlet = _bottleneck(
        hopper.outlet_width_m, float(b_min_cone), CONE, hopper.outlet_area_m2, hopper, powder, air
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
    throughput = min(m1, m2)
    silo_time = None
    if throughput > 0.0 and silo_fill_volume_m3 > 0.0:
        silo_time = float(discharge_time(silo_fill_volume_m3, neck.area_m2, neck.velocity_m_s, neck.t76_s))
    return HopperDesign(
        gap=gap,
        outlet=outlet,
        b_min_rest_wedge_m=float(rest[0]),
        b_min_rest_cone_m=float(rest[1]),
        peak_velocity_m_s=float(peak_velocity_m_s),
        hopper_volume_m3=volume,
        psi_max=psi_max,
        limiting=limiting,
        t_op_s=t_op,
        t_idle_s=t_idle,
        duty_cycle=duty,
        mean_throughput_kg_s=throughput,
        silo_fill_volume_m3=silo_fill_volume_m3,
        silo_discharge_time_s=silo_time,
    )


def _bottleneck(width, b_min, shape, area, hopper: HopperGeometry, powder: Powder, air: Fluid) -> Bottleneck:
    v = float(
        steady_discharge_velocity(
            width,
            b_min,
            shape=shape,
            half_angle_rad=hopper.half_angle_rad,
            bulk_density_kg_m3=powder.bulk_density_kg_m3,
            porosity=powder.porosity,
            permeation_size_m=powder.permeation_size_m,
            fluid_density_kg_m3=air.density_kg_m3,
            viscosity_pa_s=air.viscosity_pa_s,
        )
    )
    t76 = float(incipient_time(v, width, b_min)) if v > 0.0 else None
    return Bottleneck(
        width_m=float(width),
        b_min_m=float(b_min),
        velocity_m_s=v,
        mass_flow_kg_s=float(mass_flow(powder.bulk_density_kg_m3, area, v)),
        area_m2=float(area),
        t76_s=t76,
    )


def _finite_or_none(x) -> float | None:
    value = float(np.asarray(x))
    return value if math.isfinite(value) else None
