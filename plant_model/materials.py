"""Material and fluid parameters, as frozen dataclasses in SI units.

The values of :data:`REFERENCE_LIMESTONE` and :data:`AIR` are the calibrated
default powder of docs/model.md §7 (Tomas & Kache 2012 give no material data;
this set reproduces their b_min and rig A's pulse times).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from plant_model.errors import ModelError

#: Largest packing density (1 - ε) that Eq. 12 allows: 0.95³.
MAX_PACKING_DENSITY = 0.95**3
#: ρ_b = ρ_s·(1 − ε) must hold to this share of ρ_b where all three are given: three values read to
#: three digits (751 kg/m³, 2700 kg/m³, ε 0.722 ± 0.0005, which alone moves ρ_s·(1 − ε) 0.18 %) agree to
#: about 0.2 %; 0.5 % admits that rounding and refuses a ρ_b set apart from ε (a 13 % change, say).
DENSITY_TOLERANCE = 0.005


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ModelError(f"{name} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class Fluid:
    """The interstitial fluid that permeates the bridge (Eqs. 9-10).

    Parameters
    ----------
    density_kg_m3 : float
        ρ_f, in kg/m³. Must be > 0.
    viscosity_pa_s : float
        Dynamic viscosity η, in Pa·s. Must be > 0.
    """

    density_kg_m3: float = 1.2
    viscosity_pa_s: float = 1.8e-5

    def __post_init__(self) -> None:
        _positive("density_kg_m3", self.density_kg_m3)
        _positive("viscosity_pa_s", self.viscosity_pa_s)


#: Air at room conditions, as in docs/model.md §7.
AIR = Fluid()


@dataclass(frozen=True)
class Powder:
    """A cohesive powder, as Eqs. 6-14 see it.

    Parameters
    ----------
    bulk_density_kg_m3 : float
        ρ_b = ρ_b,crit, in kg/m³ (the paper does not distinguish the two at
        the outlet). Must be > 0.
    porosity : float
        ε of the bulk and of the moving bridge, dimensionless, in the open
        interval (1 - 0.95³, 1) that Eq. 12 allows.
    permeation_size_m : float
        d_eff, used as d_ST in Eqs. 9-13, in m. Must be > 0.
    internal_friction_angle_rad, stationary_friction_angle_rad, wall_friction_angle_rad : float
        φ_i, φ_st, φ_W in rad, each in (0, π/2).
    tensile_strength_pa : float
        σ0, isostatic tensile strength of the unconsolidated powder, in Pa; >= 0.
    flow_factor : float
        Jenike's ff, dimensionless, >= 1.
    effective_friction_angle_rad : float, optional
        φ_e, Jenike's effective angle of internal friction, in rad, in (0, π/2);
        only the mass-flow limit uses it. None (the default): ``design`` takes it from
        Tomas's stationary yield locus at the outlet's major stress
        (:func:`plant_model.design.effective_friction`); :attr:`effective_friction_angle_or_default_rad`
        is φ_st.
    particle_density_kg_m3 : float, optional
        ρ_s, in kg/m³, > 0. Where given, ρ_b = ρ_s·(1 − ε) must hold within
        :data:`DENSITY_TOLERANCE`, and :meth:`with_porosity` / :meth:`with_bulk_density` move
        ρ_b and ε together.
    plane_flow_factor : float, optional
        Jenike's ff of plane flow (the wedge, the annular gap), >= 1. None (the default): the
        conical ``flow_factor``, as the paper's Eq. 6 has one ff for both. Only ``design``'s Jenike
        comparison uses it (:func:`plant_model.design.jenike_check`); the model's Eq. 6 keeps one ff.
    """

    bulk_density_kg_m3: float
    porosity: float
    permeation_size_m: float
    internal_friction_angle_rad: float
    stationary_friction_angle_rad: float
    wall_friction_angle_rad: float
    tensile_strength_pa: float
    flow_factor: float
    effective_friction_angle_rad: float | None = None
    particle_density_kg_m3: float | None = None
    plane_flow_factor: float | None = None

    @property
    def plane_flow_factor_or_default(self) -> float:
        """Jenike's plane-flow ff as given, else the conical ``flow_factor``."""
        return self.flow_factor if self.plane_flow_factor is None else self.plane_flow_factor

    def density_mismatch(self) -> float | None:
        """ρ_b/(ρ_s·(1 − ε)) − 1 where ρ_s is given, else None."""
        if self.particle_density_kg_m3 is None:
            return None
        return self.bulk_density_kg_m3 / (self.particle_density_kg_m3 * (1.0 - self.porosity)) - 1.0

    def with_porosity(self, porosity: float) -> Powder:
        """This powder at another ε; where ρ_s is given, ρ_b = ρ_s·(1 − ε) moves with it.

        >>> p = dataclasses.replace(REFERENCE_LIMESTONE, particle_density_kg_m3=2700.0,
        ...                         bulk_density_kg_m3=2700.0 * (1 - 0.722))
        >>> round(p.with_porosity(0.70).bulk_density_kg_m3, 6)
        810.0
        """
        if self.particle_density_kg_m3 is None:
            return dataclasses.replace(self, porosity=porosity)
        return dataclasses.replace(
            self, porosity=porosity, bulk_density_kg_m3=self.particle_density_kg_m3 * (1.0 - porosity)
        )

    def with_bulk_density(self, bulk_density_kg_m3: float) -> Powder:
        """This powder at another ρ_b; where ρ_s is given, ε = 1 − ρ_b/ρ_s moves with it."""
        if self.particle_density_kg_m3 is None:
            return dataclasses.replace(self, bulk_density_kg_m3=bulk_density_kg_m3)
        return dataclasses.replace(
            self,
            bulk_density_kg_m3=bulk_density_kg_m3,
            porosity=1.0 - bulk_density_kg_m3 / self.particle_density_kg_m3,
        )

    @property
    def effective_friction_angle_or_default_rad(self) -> float:
        """φ_e as given, else the stationary angle φ_st (``[powder] effective_friction_angle``'s default)."""
        if self.effective_friction_angle_rad is None:
            return self.stationary_friction_angle_rad
        return self.effective_friction_angle_rad

    def __post_init__(self) -> None:
        _positive("bulk_density_kg_m3", self.bulk_density_kg_m3)
        _positive("permeation_size_m", self.permeation_size_m)
        lo = 1.0 - MAX_PACKING_DENSITY
        if not lo < self.porosity < 1.0:
            raise ModelError(f"porosity must be in ({lo:.6f}, 1) for Eq. 12, got {self.porosity!r}")
        for name in (
            "internal_friction_angle_rad",
            "stationary_friction_angle_rad",
            "wall_friction_angle_rad",
        ):
            value = getattr(self, name)
            if not 0.0 < value < math.pi / 2:  # NaN fails too
                raise ModelError(f"{name} must be in (0, π/2), got {value!r}")
        phi_e = self.effective_friction_angle_rad
        if phi_e is not None and not 0.0 < phi_e < math.pi / 2:
            raise ModelError(f"effective_friction_angle_rad must be in (0, π/2), got {phi_e!r}")
        if not (math.isfinite(self.tensile_strength_pa) and self.tensile_strength_pa >= 0.0):
            raise ModelError(f"tensile_strength_pa must be >= 0, got {self.tensile_strength_pa!r}")
        if not (math.isfinite(self.flow_factor) and self.flow_factor >= 1.0):
            raise ModelError(f"flow_factor must be >= 1, got {self.flow_factor!r}")
        ff_plane = self.plane_flow_factor
        if ff_plane is not None and not (math.isfinite(ff_plane) and ff_plane >= 1.0):
            raise ModelError(f"plane_flow_factor must be >= 1, got {ff_plane!r}")
        if self.particle_density_kg_m3 is not None:
            _positive("particle_density_kg_m3", self.particle_density_kg_m3)
            off = self.density_mismatch()
            if abs(off) > DENSITY_TOLERANCE:
                raise ModelError(
                    f"bulk_density_kg_m3 must equal particle_density_kg_m3·(1 − porosity) = "
                    f"{self.particle_density_kg_m3:g}·(1 − {self.porosity:g}) = "
                    f"{self.particle_density_kg_m3 * (1.0 - self.porosity):.4g} kg/m³ within "
                    f"{DENSITY_TOLERANCE:.1%}, got {self.bulk_density_kg_m3:.4g} kg/m³ ({off:+.1%})"
                )


#: The calibrated default powder of docs/model.md §7 (ultrafine limestone).
REFERENCE_LIMESTONE = Powder(
    bulk_density_kg_m3=751.0,
    porosity=0.722,
    permeation_size_m=33e-6,
    internal_friction_angle_rad=math.radians(32.0),
    stationary_friction_angle_rad=math.radians(40.0),
    wall_friction_angle_rad=math.radians(22.0),
    tensile_strength_pa=814.0,
    flow_factor=1.35,
)
