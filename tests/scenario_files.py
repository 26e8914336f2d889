"""Scenario files for the tests: the TOML writer and a scenario with every optional key set.

``tests/`` is on pytest's ``pythonpath`` (pyproject), so test modules import these as
``from scenario_files import ...``.
"""

from __future__ import annotations

import copy

from pulsectl.files import dumps_toml

#: The package's TOML writer (:func:`pulsectl.files.dumps_toml`), under the name the tests use.
to_toml = dumps_toml


def full_scenario(base: dict) -> dict:
    """Rig A 160 with every optional section and key set."""
    data = copy.deepcopy(base)
    data["hopper"]["volume_below_gap"] = "0.05 m^3"
    data["vibration"] = {
        "table_peak_velocity": ["0 m/s", "0.1 m/s", "0.2 m/s"],
        "table_wedge_b_min": ["452 mm", "80 mm", "40 mm"],
    }
    data["control"] = {
        "psi_max": 0.8,
        "mode": "level",
        "t_op": "30 s",
        "t_idle": "1 min",
        "psi_high": 0.7,
        "psi_low": 0.2,
    }
    data["sensors"] = {
        "level_switches": [0.2, 0.8],
        "mass_noise": "0.5 kg",
        "level_noise": 0.01,
        "mass_resolution": "100 g",
        "level_resolution": 0.001,
        "seed": 7,
        "level_probe": True,
        "hopper_load_cells": True,
        "hopper_mass_noise": "0.2 kg",
        "hopper_mass_resolution": "10 g",
    }
    data["truth"] = {  # the plant differs: a faster powder, another volume, the default curve, more swing
        "powder": {"permeation_size": "36 um"},
        "hopper": {"volume_below_gap": "0.045 m^3"},
        "vibration": {"k_inf": 0.07, "v_c": "0.06 m/s"},
        "drive": {"amplitude": "1.1 mm"},
    }
    data["consolidation"] = {"model": "step", "exposure_time": "10 s", "outlet_flow_factor": 0.5}
    data["simulation"] = {"until": "2 h", "sample_interval": "1 s"}
    return data
