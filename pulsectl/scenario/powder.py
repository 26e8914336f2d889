"""ρ_b and ε moved together through the particle density, for anything that changes one of them.

Where ``[powder] particle_density`` (ρ_s) is given, the loader holds ρ_b = ρ_s·(1 − ε); a
calibration or a sweep that moves ``powder.porosity`` alone would break that rule (and change
ṁ_I, ṁ_II through ρ_b at fixed ε, which is not the same powder). :func:`coupled_density_overrides`
completes a set of overrides so that the other key follows; :meth:`plant_model.materials.Powder.
with_porosity` and ``with_bulk_density`` do the same on a parsed powder.

A calibration that fits ``powder.porosity`` or ``powder.bulk_density`` passes its overrides
through :func:`coupled_density_overrides` before :func:`pulsectl.scenario.load.apply_overrides`.
"""

from __future__ import annotations

from collections.abc import Mapping

from pulsectl import units
from pulsectl.scenario.settings import Scenario

__all__ = ["coupled_density_overrides"]

_POROSITY, _BULK, _PARTICLE = "powder.porosity", "powder.bulk_density", "powder.particle_density"


def _si(value: object, dimension: str | None) -> float:
    """An override's value in SI: a bare number, or a string with a unit of ``dimension``."""
    if dimension is None or isinstance(value, int | float):
        return float(value)  # type: ignore[arg-type]
    return units.parse_quantity(str(value), dimension)


def coupled_density_overrides(scenario: Scenario, overrides: Mapping[str, object]) -> dict[str, object]:
    """``overrides`` with ρ_b or ε added so that ρ_b = ρ_s·(1 − ε) still holds (see the module).

    Where the scenario (or the overrides) give ``powder.particle_density`` and the overrides set
    one of ``powder.porosity`` and ``powder.bulk_density`` but not the other, the other follows:
    ρ_b = ρ_s·(1 − ε) or ε = 1 − ρ_b/ρ_s. Where ρ_s is overridden alone, ρ_b follows at the
    scenario's ε. Without a particle density, or with both keys overridden, nothing is added
    (the loader's rule then judges the values as given).

    Examples
    --------
    >>> from pathlib import Path
    >>> import pulsectl
    >>> from pulsectl.scenario.load import apply_overrides, load_scenario, parse_scenario
    >>> s = load_scenario(Path(pulsectl.__file__).parents[1] / "scenarios" / "rig_a_gap160.toml")
    >>> s = parse_scenario(apply_overrides(s.raw, {"powder.particle_density": "2701.4 kg/m^3"}), source="x")
    >>> coupled_density_overrides(s, {"powder.porosity": 0.70})["powder.bulk_density"]
    '810.42 kg/m^3'
    """
    out = dict(overrides)
    if _PARTICLE in out:
        rho_s = _si(out[_PARTICLE], "density")
    elif scenario.powder.particle_density_kg_m3 is not None:
        rho_s = scenario.powder.particle_density_kg_m3
    else:
        return out
    has_eps, has_rho = _POROSITY in out, _BULK in out
    if has_eps and not has_rho:
        out[_BULK] = f"{rho_s * (1.0 - _si(out[_POROSITY], None)):.12g} kg/m^3"
    elif has_rho and not has_eps:
        out[_POROSITY] = float(f"{1.0 - _si(out[_BULK], 'density') / rho_s:.12g}")
    elif _PARTICLE in out and not has_eps and not has_rho:
        out[_BULK] = f"{rho_s * (1.0 - scenario.powder.porosity):.12g} kg/m^3"
    return out
