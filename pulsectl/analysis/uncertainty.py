"""Sampled parameter sets of a scenario's ``[uncertainty]`` section: seeded, reproducible, clipped.

Each parameter of :data:`pulsectl.scenario.settings.UNCERTAIN_PARAMETERS` named in the
section is drawn around its nominal value (the scenario's), independently of
the others: normal with the spread as standard deviation (default), or uniform
with the spread as half-width; a relative spread ("15 %") scales the nominal
value. Each parameter has its own stream of random numbers, seeded by
``(seed, its index in UNCERTAIN_PARAMETERS)``, so adding a parameter to the
section does not change the draws of the others, and the same seed gives the
same samples on every machine.

Draws are clipped to valid ranges: porosity into (1 − 0.95³, 1) by 1e-6
(Eq. 12), k_inf into [0, 1], every other parameter to at least ``[uncertainty] floor``
of its nominal value (default 25 %: a physical bound, see
:class:`~pulsectl.scenario.settings.UncertaintySettings`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from plant_model.materials import MAX_PACKING_DENSITY
from plant_model.plant import PlantInputs
from pulsectl.analysis.cycles import with_parameters
from pulsectl.errors import ScenarioError
from pulsectl.scenario.adapters import plant_inputs
from pulsectl.scenario.settings import UNCERTAIN_PARAMETERS, Scenario

__all__ = ["ParameterSamples", "nominal_value", "sample_parameters"]

_POROSITY_MARGIN = 1e-6


@dataclass(frozen=True)
class ParameterSamples:
    """Parameter sets drawn from an ``[uncertainty]`` section.

    Attributes
    ----------
    names : tuple of str
        The varied parameters, keys of :data:`~pulsectl.scenario.settings.UNCERTAIN_PARAMETERS`.
    nominal : ndarray, shape (k,)
        Their nominal values, SI.
    values : ndarray, shape (n, k)
        The samples, SI, one row per parameter set.
    share : float
        The share of the samples that must keep the limit.
    seed : int
    distribution : str
    """

    names: tuple[str, ...]
    nominal: NDArray[np.float64]
    values: NDArray[np.float64]
    share: float
    seed: int
    distribution: str

    def __len__(self) -> int:
        return int(self.values.shape[0])

    def inputs(self, base: PlantInputs) -> list[PlantInputs]:
        """One :class:`~plant_model.plant.PlantInputs` per sample, ``base`` with the sampled values."""
        return [with_parameters(base, **dict(zip(self.names, row, strict=True))) for row in self.values]

    def summary(self) -> dict[str, dict[str, float]]:
        """Per parameter: nominal, mean, std, min, max of the samples (SI)."""
        return {
            name: {
                "nominal": float(self.nominal[j]),
                "mean": float(np.mean(self.values[:, j])),
                "std": float(np.std(self.values[:, j])),
                "min": float(np.min(self.values[:, j])),
                "max": float(np.max(self.values[:, j])),
            }
            for j, name in enumerate(self.names)
        }


def nominal_value(scenario: Scenario, name: str) -> float:
    """The scenario's value of an uncertain parameter, SI.

    Raises
    ------
    ScenarioError
        For ``k_inf`` or ``v_c`` where ``[vibration]`` is a measured table.
    """
    if name in ("k_inf", "v_c") and scenario.vibration.is_table:
        raise ScenarioError(
            f"{scenario.source}: [uncertainty] {name} cannot vary a measured b_min table "
            "([vibration] table_peak_velocity, table_wedge_b_min): remove it or the table"
        )
    parameter = UNCERTAIN_PARAMETERS[name]
    return float(getattr(getattr(scenario, parameter.section), parameter.nominal or parameter.field))


def sample_parameters(scenario: Scenario, *, samples: int | None = None) -> ParameterSamples | None:
    """The parameter sets of the scenario's ``[uncertainty]`` section; None where it has none.

    Parameters
    ----------
    scenario : Scenario
    samples : int, optional
        Override the section's number of samples (the first ``samples`` draws of
        each parameter are the same whatever the number).

    Examples
    --------
    >>> from pulsectl.scenario.load import load_scenario
    >>> base = load_scenario("scenarios/rig_a_gap160.toml")
    >>> s = base.with_values({"uncertainty.porosity": 0.02, "uncertainty.seed": 1})
    >>> draws = sample_parameters(s)
    >>> draws.names, draws.values.shape, bool(abs(draws.values.mean() - 0.722) < 0.005)
    (('porosity',), (100, 1), True)
    """
    u = scenario.uncertainty
    if u is None:
        return None
    n = u.samples if samples is None else int(samples)
    if n < 1:
        raise ScenarioError(f"{scenario.source}: [uncertainty] samples must be >= 1, got {n}")
    order = list(UNCERTAIN_PARAMETERS)
    names = tuple(sp.name for sp in u.spreads)
    nominal = np.array([nominal_value(scenario, name) for name in names])
    columns = []
    for spread, x0 in zip(u.spreads, nominal, strict=True):
        rng = np.random.default_rng([u.seed, order.index(spread.name)])
        z = rng.standard_normal(n) if u.distribution == "normal" else rng.uniform(-1.0, 1.0, n)
        width = spread.spread * abs(x0) if spread.relative else spread.spread
        columns.append(_clip(spread.name, x0 + width * z, x0, u.floor))
    return ParameterSamples(
        names=names,
        nominal=nominal,
        values=np.column_stack(columns),
        share=u.share,
        seed=u.seed,
        distribution=u.distribution,
    )


def _clip(name: str, x: np.ndarray, nominal: float, floor: float) -> np.ndarray:
    if name == "porosity":
        return np.clip(x, 1.0 - MAX_PACKING_DENSITY + _POROSITY_MARGIN, 1.0 - _POROSITY_MARGIN)
    if name == "k_inf":
        return np.clip(x, 0.0, 1.0)
    return np.maximum(x, floor * nominal)


def sample_inputs(scenario: Scenario, draws: ParameterSamples | None) -> list[PlantInputs]:
    """The nominal inputs followed by one per sample (index 0 is always the scenario itself)."""
    base = plant_inputs(scenario)
    return [base] + ([] if draws is None else draws.inputs(base))
