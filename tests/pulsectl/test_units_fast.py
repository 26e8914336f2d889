"""pulsectl.units reads the usual units from a table without pint (issue 24 item 1): the table must
give exactly what pint gives, and everything else must still go through pint."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pulsectl import units
from pulsectl.errors import QuantityError

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("unit", sorted(units.KNOWN_UNITS))
def test_each_unit_of_the_table_is_the_float_pint_gives_in_its_dimension(unit):
    dimension, factor = units.KNOWN_UNITS[unit]
    assert units._pint_si_factor(unit, dimension, "", "") == factor


def test_the_table_knows_each_dimension_and_its_si_unit_at_factor_one():
    for name, dimension in units.DIMENSIONS.items():
        if name != "static_moment":  # "kg*m" is written with a star in the table and in DIMENSIONS
            assert units.KNOWN_UNITS[dimension.si_unit] == (name, 1.0)
    assert {d for d, _ in units.KNOWN_UNITS.values()} == set(units.DIMENSIONS)


@settings(max_examples=200, deadline=None)
@given(
    unit=st.sampled_from(sorted(units.KNOWN_UNITS)),
    number=st.floats(allow_nan=False, allow_infinity=False, min_value=-1e300, max_value=1e300),
)
def test_a_quantity_in_a_unit_of_the_table_is_what_pint_makes_of_it(unit, number):
    dimension, _ = units.KNOWN_UNITS[unit]
    text = f"{number!r} {unit}"
    try:
        fast = units.parse(text, dimension)
    except QuantityError as exc:
        assert "(too large)" in str(exc)
        assert abs(number * units._pint_si_factor(unit, dimension, "", "")) == float("inf")
        return
    assert fast.si == number * units._pint_si_factor(unit, dimension, "", "")
    assert fast.unit == unit and fast.dimension == dimension


@pytest.mark.parametrize(
    ("text", "dimension", "message"),
    [
        ("30 mm", "angle", 'must be an angle such as "30 deg", got "30 mm" (a length)'),
        ("30 deg", "length", 'must be a length such as "160 mm", got "30 deg" (an angle)'),
        ("1 rpm", "velocity", 'must be a velocity such as "0.05 m/s", got "1 rpm" (a rotational speed)'),
        ("2 kg", "static_moment", 'must be a static moment such as "0.05 kg*m", got "2 kg" (a mass)'),
    ],
)
def test_a_unit_of_the_table_in_another_dimension_is_refused_by_pints_path(text, dimension, message):
    with pytest.raises(QuantityError) as info:
        units.parse_quantity(text, dimension)
    assert str(info.value) == f"quantity {message}"


_CHILD = """
import json, sys
from pulsectl import units
values = [units.parse_quantity(t, d) for t, d in json.loads(sys.argv[1])]
print(json.dumps({"values": values, "pint": "pint" in sys.modules}))
"""


def parsed_in_a_fresh_process(pairs: list[tuple[str, str]]) -> dict:
    done = subprocess.run(
        [sys.executable, "-c", _CHILD, json.dumps(pairs)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    return json.loads(done.stdout)


def test_units_of_the_table_are_read_without_importing_pint_and_others_with_it():
    usual = [("160 mm", "length"), ("30 deg", "angle"), ("751 kg/m^3", "density"), ("1500 rpm", "frequency")]
    got = parsed_in_a_fresh_process(usual)
    assert not got["pint"]
    assert got["values"] == [units.parse_quantity(t, d) for t, d in usual]
    got = parsed_in_a_fresh_process([*usual, ("6.3 in", "length")])
    assert got["pint"]
    assert got["values"][-1] == 6.3 * 0.0254  # the inch is 25.4 mm exactly
