"""Scenario files: the schema, the loader (TOML with units in, SI out) and what is built from a scenario.

- :mod:`~pulsectl.scenario.load`: the schema table, :func:`load_scenario`, :func:`parse_scenario`,
  :func:`apply_overrides`, :func:`with_values` (SI values, the same rules);
- :mod:`~pulsectl.scenario.budget`: what one run may hold, checked at load and before a run;
- :mod:`~pulsectl.scenario.adapters`: a scenario to the objects of :mod:`plant_model` and the
  controller (the closed-form design, the plant's configuration, the pulse controller).
"""

from pulsectl.scenario.load import apply_overrides, load_scenario, parse_scenario, with_values
from pulsectl.scenario.settings import Scenario

__all__ = ["Scenario", "apply_overrides", "load_scenario", "parse_scenario", "with_values"]
