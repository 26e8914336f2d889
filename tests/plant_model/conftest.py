"""Shared fixtures of the plant_model tests: the reference limestone of validation.md at θ = 30°."""

from __future__ import annotations

import math

import pytest

from plant_model.materials import REFERENCE_LIMESTONE

#: Hopper half-angle θ of both rigs (Table 1), in rad.
THETA_30 = math.radians(30.0)


@pytest.fixture(scope="session")
def limestone():
    """The calibrated reference powder of validation.md."""
    return REFERENCE_LIMESTONE


@pytest.fixture(scope="session")
def limestone_kwargs(limestone):
    """The powder and air keyword arguments of steady_discharge_velocity for the limestone, θ = 30°."""
    return {
        "half_angle_rad": THETA_30,
        "bulk_density_kg_m3": limestone.bulk_density_kg_m3,
        "porosity": limestone.porosity,
        "permeation_size_m": limestone.permeation_size_m,
        "fluid_density_kg_m3": 1.2,
        "viscosity_pa_s": 1.8e-5,
    }
