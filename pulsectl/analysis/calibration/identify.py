"""Identifiability by the data at hand: what separates a key, and the combinations data cannot split.

:data:`ADVICE` says, per key, which data would determine it; a warning names only those the fit
does not have (:func:`advice`). :data:`DEGENERACIES` are the combinations some data determine
while the keys in them stay free: the fit holds one key of such a pair at its value, warns, and
reports the combination with its standard error (:func:`degenerate_pair`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from plant_model.permeation import separation_ratio
from pulsectl.scenario.adapters import design_scenario
from pulsectl.scenario.settings import Scenario

#: Per key: (data feature, what to add) that would determine it; a feature is a data kind's name or
#: an optional column of one (``level_psi``, ``drive_on``), as :meth:`.kinds.DataKind.features` gives.
ADVICE: dict[str, tuple[tuple[str, str], ...]] = {
    "hopper.volume_below_gap": (
        ("cycle_times", "measured cycle times (t_op_s, t_idle_s)"),
        ("level_psi", "a level probe (level_psi, with drive_on) or a weighed vibrating hopper"),
    ),
    "powder.permeation_size": (
        ("steady_flows", "steady flows (gap velocity or outlet mass flow) at several widths"),
        ("load_cell_trace", "a load-cell trace of a discharge"),
    ),
    "powder.porosity": (
        ("steady_flows", "flows in both laminar and turbulent permeation, or a measured bulk porosity"),
    ),
    "powder.tensile_strength": (("bridging", "bridging observations at rest and at several drive settings"),),
    "vibration.k_inf": (
        ("bridging", "bridging observations (the smallest gap that flows) at several peak velocities"),
    ),
    "vibration.v_c": (
        ("bridging", "bridging observations (the smallest gap that flows) at several peak velocities"),
    ),
    "drive.amplitude": (("accelerometer", "an accelerometer on the hopper"),),
}


def advice(key: str, features: set[str]) -> str:
    """What to add to determine ``key``, naming only data the fit does not have."""
    missing = [text for feature, text in ADVICE.get(key, ()) if feature not in features]
    if not missing:
        return (
            "the data at hand should determine it: measure where it matters more (wider ranges of "
            "gap, drive or time), or with less noise"
        )
    return "add " + ", or ".join(missing)


@dataclass(frozen=True)
class Degeneracy:
    """Two keys some data determine only through one combination of them."""

    keys: tuple[str, str]
    #: The data features whose presence makes it (all of ``only`` present and none of ``unless``).
    only: frozenset[str]
    unless: frozenset[str]
    name: str
    formula: str
    #: The combination's value at a scenario (SI).
    value: Callable[[Scenario], float]
    unit: str
    #: What would separate the two keys.
    separate: str
    #: The key held at its value when the pair is degenerate.
    held: str


def _laminar_permeability(s: Scenario) -> float:
    d, eps = s.powder.permeation_size_m, s.powder.porosity
    x = float(separation_ratio(eps))
    return d * d * eps / ((1.0 - eps) * (1.0 + 0.692 * (x + 0.5 * x * x)))


def _volume_per_outlet_flow(s: Scenario) -> float:
    d = design_scenario(s)
    return s.hopper.hopper_volume_m3 / d.outlet.mass_flow_kg_s if d.outlet.mass_flow_kg_s > 0 else np.inf


DEGENERACIES: tuple[Degeneracy, ...] = (
    Degeneracy(
        keys=("powder.permeation_size", "powder.porosity"),
        only=frozenset(),
        unless=frozenset(),
        name="the laminar d_eff-ε combination",
        formula="d²·ε/((1−ε)(1 + 0.692(x + x²/2)))",
        value=_laminar_permeability,
        unit="m^2",
        separate="flows in the transition regime (Re near 1 and above), or a measured bulk porosity",
        held="powder.porosity",
    ),
    Degeneracy(
        keys=("powder.permeation_size", "hopper.volume_below_gap"),
        only=frozenset({"cycle_times"}),
        unless=frozenset({"steady_flows", "load_cell_trace"}),
        name="V with ṁ_II from cycle times alone",
        formula="V/ṁ_II (= t_idle/(Ψ_max·ρ_b), Eq. 34)",
        value=_volume_per_outlet_flow,
        unit="s*m^3/kg",
        separate="steady flows or a load-cell trace (they measure ṁ_II itself)",
        held="powder.permeation_size",
    ),
)


def degenerate_pair(
    keys: Sequence[str], correlation: np.ndarray, features: set[str], *, limit: float
) -> Degeneracy | None:
    """The known degeneracy among ``keys`` that these data make (|correlation| > ``limit``), or None."""
    for d in DEGENERACIES:
        if not set(d.keys) <= set(keys) or not d.only <= features or d.unless & features:
            continue
        i, j = keys.index(d.keys[0]), keys.index(d.keys[1])
        c = correlation[i, j]
        if np.isfinite(c) and abs(c) > limit:
            return d
    return None


__all__ = ["ADVICE", "DEGENERACIES", "Degeneracy", "advice", "degenerate_pair"]
