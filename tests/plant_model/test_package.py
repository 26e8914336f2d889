"""plant_model's public names are imported on first use (PEP 562), each from the module it lives in."""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

import plant_model

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", plant_model.__all__)
def test_each_public_name_is_the_object_of_its_module(name):
    module = importlib.import_module(f"plant_model.{plant_model._WHERE[name]}")
    assert getattr(plant_model, name) is getattr(module, name)
    assert name in dir(plant_model)


def test_the_table_lists_exactly_the_public_names_and_an_unknown_one_is_an_attribute_error():
    assert set(plant_model._WHERE) == set(plant_model.__all__)
    with pytest.raises(AttributeError, match="has no attribute 'no_such_name'"):
        _ = plant_model.no_such_name


def test_importing_the_package_and_the_closed_form_imports_no_scipy_and_no_simpy():
    code = (
        "import sys, plant_model, plant_model.design, plant_model.plant\n"
        "from plant_model import design_hopper, HopperGeometry\n"
        "print(sorted({'scipy', 'simpy'} & {m.split('.')[0] for m in sys.modules}))"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"
