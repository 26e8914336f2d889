"""One bottleneck's steady flow, broadcast: b_min at the vibration, v_st (Eq. 14), ṁ (Eqs. 27-28).

The one closed form of a gap or an outlet that :func:`plant_model.design.design_hopper`, the
plant's :class:`plant_model.flows.FlowModel` and the calibration's row model all evaluate: a
width, its b_min and its area in, the steady velocity and mass flow out, over any array shape.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant_model.bridge import WEDGE, powder_minimum_outlet_width
from plant_model.discharge import incipient_time, steady_discharge_velocity
from plant_model.hopper import mass_flow
from plant_model.materials import AIR, Fluid, Powder
from plant_model.permeation import reynolds_number, separation_ratio, viscous_share
from plant_model.vibration import VibrationCurve


@dataclass(frozen=True)
class BottleneckFlow:
    """The steady flow of one or many bottlenecks: arrays of the broadcast shape of the inputs.

    ``reynolds``, ``t76_s`` and ``viscous_share`` are derived on demand (the calibration needs
    only the velocity and the mass flow; ``pulsectl design`` prints all of them).
    """

    width_m: NDArray[np.float64]
    b_min_m: NDArray[np.float64]
    velocity_m_s: NDArray[np.float64]
    mass_flow_kg_s: NDArray[np.float64]
    powder: Powder
    air: Fluid

    @property
    def reynolds(self) -> NDArray[np.float64]:
        """Re of Eq. 10 at v_st (0 where the bridge holds)."""
        return reynolds_number(
            self.velocity_m_s,
            porosity=self.powder.porosity,
            permeation_size_m=self.powder.permeation_size_m,
            fluid_density_kg_m3=self.air.density_kg_m3,
            viscosity_pa_s=self.air.viscosity_pa_s,
        )

    @property
    def t76_s(self) -> NDArray[np.float64]:
        """t76 of Eq. 17, in s; NaN where the bridge holds."""
        return incipient_time(self.velocity_m_s, self.width_m, self.b_min_m)

    @property
    def viscous_share(self) -> NDArray[np.float64]:
        """The viscous term's share of Eu_B (Eq. 13) at v_st; NaN where nothing flows."""
        share = viscous_share(self.reynolds, separation_ratio(self.powder.porosity))
        return np.where(self.velocity_m_s > 0.0, share, np.nan)


def bottleneck_b_min(
    peak_velocity_m_s: ArrayLike,
    *,
    shape: ArrayLike,
    half_angle_rad: float,
    powder: Powder,
    vibration: VibrationCurve | None = None,
) -> NDArray[np.float64]:
    """b_min of a wedge (shape 0) or cone (1) at the peak vibration velocity, in m (Eq. 6 and §6.4).

    Parameters
    ----------
    peak_velocity_m_s : array_like
        v_peak = 2π·f·A, in m/s, >= 0.
    shape : array_like
        0 for the annular gap (wedge), 1 for the outlet (cone).
    half_angle_rad : float
        θ of the hopper, in rad.
    powder : Powder
        The bulk solid (Eq. 6's friction angles, σ0, ff and ρ_b).
    vibration : VibrationCurve, optional
        How b_min falls with v_peak (default: the exponential curve's defaults).

    Returns
    -------
    ndarray
        b_min in m, broadcast over ``peak_velocity_m_s`` and ``shape``.

    Examples
    --------
    >>> import math
    >>> from plant_model.materials import REFERENCE_LIMESTONE
    >>> b = bottleneck_b_min(
    ...     [0.0, 0.157], shape=0, half_angle_rad=math.radians(30), powder=REFERENCE_LIMESTONE
    ... )
    >>> bool(b[1] < b[0])
    True
    """
    rest_wedge = powder_minimum_outlet_width(WEDGE, half_angle_rad=half_angle_rad, powder=powder)
    curve = vibration or VibrationCurve()
    return curve.b_min(peak_velocity_m_s, shape=shape, b_min_rest_wedge_m=rest_wedge)


def bottleneck_flow(
    width_m: ArrayLike,
    b_min_m: ArrayLike,
    *,
    shape: ArrayLike,
    area_m2: ArrayLike,
    half_angle_rad: float,
    powder: Powder,
    air: Fluid = AIR,
) -> BottleneckFlow:
    """Steady velocity (Eq. 14) and mass flow (Eq. 27 for the gap, 28 for the outlet) of bottlenecks.

    Parameters
    ----------
    width_m : array_like
        Gap or outlet width b, in m, > 0.
    b_min_m : array_like
        b_min at the present vibration, in m (:func:`bottleneck_b_min`).
    shape : array_like
        0 wedge (annular gap), 1 cone (outlet).
    area_m2 : array_like
        Cross-section the flow passes, in m² (the gap's annulus or the outlet's circle).
    half_angle_rad : float
        θ of the hopper, in rad.
    powder, air : Powder, Fluid
        ρ_b, ε and d_eff of the bulk; ρ_f and η of the air.

    Returns
    -------
    BottleneckFlow
        Arrays of the inputs' broadcast shape; velocity and mass flow 0 where width <= b_min.

    Examples
    --------
    >>> from plant_model.materials import REFERENCE_LIMESTONE
    >>> f = bottleneck_flow([0.04, 0.2], 0.05, shape=0, area_m2=0.1, half_angle_rad=0.5,
    ...                     powder=REFERENCE_LIMESTONE)
    >>> f.mass_flow_kg_s.shape, float(f.mass_flow_kg_s[0]), bool(f.mass_flow_kg_s[1] > 0)
    ((2,), 0.0, True)
    """
    v = steady_discharge_velocity(
        width_m,
        b_min_m,
        shape=shape,
        half_angle_rad=half_angle_rad,
        bulk_density_kg_m3=powder.bulk_density_kg_m3,
        porosity=powder.porosity,
        permeation_size_m=powder.permeation_size_m,
        fluid_density_kg_m3=air.density_kg_m3,
        viscosity_pa_s=air.viscosity_pa_s,
    )
    m = mass_flow(powder.bulk_density_kg_m3, area_m2, v)
    width, b_min, v, m = np.broadcast_arrays(
        np.asarray(width_m, dtype=float), np.asarray(b_min_m, dtype=float), v, m
    )
    return BottleneckFlow(
        width_m=width,
        b_min_m=b_min,
        velocity_m_s=v,
        mass_flow_kg_s=m,
        powder=powder,
        air=air,
    )


__all__ = ["BottleneckFlow", "bottleneck_b_min", "bottleneck_flow"]
