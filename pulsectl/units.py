"""Physical quantities written as text ("160 mm", "30 deg") and read into SI floats.

One pint registry serves the whole package: :func:`registry` creates it on
first use (importing pint and building it takes about 0.3 s) and
``pulsectl.units.ureg`` names the same object. :func:`parse_quantity` is the one
entry point the scenario loader uses. The units scenarios are written in
(:data:`KNOWN_UNITS`: mm, deg, kg/m^3, Pa*s, ...) are read from a table without
pint, each factor the very float pint gives (tests/pulsectl/test_units_fast.py
holds that); pint is imported where another unit, or an error, is met.

The text is a number, then a unit: ``"160 mm"``, ``"1.8e-5 Pa*s"``,
``"751 kg/m^3"``, ``"30 deg"``. Units multiply with ``*`` or a space, divide
with ``/`` and take powers with ``^`` or ``**``; parentheses and arithmetic
are not accepted. Two traps of pint are closed here:

- pint treats the radian as dimensionless, so "30" or "30 percent" would pass
  as an angle and "30 deg" as a pure number. An angle must be written in an
  angle unit (deg, degree, °, rad, radian, arcmin, arcsec, turn, grad, mrad)
  and no other dimension accepts one.
- pint converts "1500 rpm" to 157 Hz (rad/s). A frequency written as a
  rotational speed (rpm, rad/s, deg/s) is read as the frequency of the
  rotation instead: "1500 rpm" is 25 Hz.
"""

from __future__ import annotations

import functools
import math
import re
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pulsectl.errors import QuantityError, describe_value

if TYPE_CHECKING:
    import pint


@dataclass(frozen=True)
class Dimension:
    """A dimension a quantity may have: how to name it, its SI unit and an example."""

    noun: str
    si_unit: str
    example: str

    @property
    def with_article(self) -> str:
        return ("an " if self.noun[0] in "aeiou" else "a ") + self.noun


#: The dimensions :func:`parse_quantity` knows, by name. Add one here to use it in a scenario key.
DIMENSIONS: dict[str, Dimension] = {
    "length": Dimension("length", "m", "160 mm"),
    "angle": Dimension("angle", "rad", "30 deg"),
    "time": Dimension("time", "s", "3 s"),
    "mass": Dimension("mass", "kg", "50 kg"),
    "pressure": Dimension("pressure", "Pa", "814 Pa"),
    "velocity": Dimension("velocity", "m/s", "0.05 m/s"),
    "volume": Dimension("volume", "m^3", "2.5 m^3"),
    "density": Dimension("density", "kg/m^3", "751 kg/m^3"),
    "viscosity": Dimension("viscosity", "Pa*s", "1.8e-5 Pa*s"),
    "frequency": Dimension("frequency", "Hz", "25 Hz"),
    "static_moment": Dimension("static moment", "kg*m", "0.05 kg*m"),
}

_MAX_TEXT = 100
_NUMBER = re.compile(
    r"\s*([+-]?(?:(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?|nan|inf(?:inity)?))\s*(.*?)\s*",
    re.IGNORECASE | re.DOTALL,
)
_ATOM = r"(?:[^\W\d]|°)+(?:\s*(?:\^|\*\*)\s*[+-]?\d{1,2})?"
_UNIT = re.compile(rf"{_ATOM}(?:\s*[*/]\s*{_ATOM}|\s+{_ATOM})*")

#: Unit texts read without pint: each its dimension of :data:`DIMENSIONS` and the SI value of 1 of
#: it, the float pint's path below gives (pint's ratio of root-unit factors: hence 0.0010000000000000002
#: for a litre and 999.9999999999999 for g/cm^3). Only a text written exactly so and asked for in
#: its own dimension takes this path; anything else, and every refusal, goes through pint.
KNOWN_UNITS: dict[str, tuple[str, float]] = {
    "m": ("length", 1.0),
    "mm": ("length", 0.001),
    "cm": ("length", 0.01),
    "um": ("length", 1e-06),
    "µm": ("length", 1e-06),  # MICRO SIGN
    "μm": ("length", 1e-06),  # GREEK SMALL LETTER MU
    "deg": ("angle", 0.017453292519943295),
    "degree": ("angle", 0.017453292519943295),
    "°": ("angle", 0.017453292519943295),
    "rad": ("angle", 1.0),
    "s": ("time", 1.0),
    "ms": ("time", 0.001),
    "min": ("time", 60.0),
    "h": ("time", 3600.0),
    "kg": ("mass", 1.0),
    "g": ("mass", 0.001),
    "t": ("mass", 1000.0),
    "Pa": ("pressure", 1.0),
    "kPa": ("pressure", 1000.0),
    "MPa": ("pressure", 1000000.0),
    "m/s": ("velocity", 1.0),
    "mm/s": ("velocity", 0.001),
    "m^3": ("volume", 1.0),
    "m**3": ("volume", 1.0),
    "l": ("volume", 0.0010000000000000002),
    "L": ("volume", 0.0010000000000000002),
    "kg/m^3": ("density", 1.0),
    "kg/m**3": ("density", 1.0),
    "g/cm^3": ("density", 999.9999999999999),
    "Pa*s": ("viscosity", 1.0),
    "Pa s": ("viscosity", 1.0),
    "mPa*s": ("viscosity", 0.001),
    "Hz": ("frequency", 1.0),
    "rpm": ("frequency", 0.016666666666666666),  # a rotational speed, read as its frequency
    "kg*m": ("static_moment", 1.0),
    "kg m": ("static_moment", 1.0),
    "kg*mm": ("static_moment", 0.001),
}


_registry: pint.UnitRegistry | None = None
_registry_lock = threading.Lock()


def registry() -> pint.UnitRegistry:
    """The one shared pint registry of the package, created on first use.

    Under a lock: two threads that parse their first quantity at once (``pulsectl plant`` and
    ``controller`` in one process) would otherwise make two registries, whose units do not
    compare ("Cannot operate with Unit and Unit of different registries").
    """
    global _registry
    with _registry_lock:
        if _registry is None:
            import pint  # here, not at import: the units of KNOWN_UNITS need none

            _registry = pint.UnitRegistry()
        return _registry


def __getattr__(name: str) -> object:
    if name == "ureg":
        return registry()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class Quantity:
    """A parsed quantity: its SI magnitude and the unit as it was written."""

    si: float
    unit: str
    dimension: str

    def format_in_unit(self, si_value: float) -> str:
        """Another SI value of the same dimension, written in this quantity's unit.

        >>> parse("325 mm", "length").format_in_unit(0.3)
        '300 mm'
        """
        return f"{si_value / self._unit_factor():.6g} {self.unit}"

    def _unit_factor(self) -> float:
        """SI value of 1 of :attr:`unit`."""
        return parse(f"1 {self.unit}", self.dimension).si


def parse_quantity(text: str, dimension: str) -> float:
    """The SI magnitude of a quantity written as a number and a unit.

    Parameters
    ----------
    text : str
        Such as ``"160 mm"``, ``"30 deg"``, ``"1.8e-5 Pa*s"``.
    dimension : str
        One of :data:`DIMENSIONS`: length (m), angle (rad), time (s), mass (kg),
        pressure (Pa), velocity (m/s), volume (m^3), density (kg/m^3),
        viscosity (Pa*s), frequency (Hz), static_moment (kg*m).

    Returns
    -------
    float
        The finite magnitude in the SI unit of ``dimension``.

    Raises
    ------
    QuantityError
        (a :class:`ValueError`) where ``text`` is not a string, has no number
        or no unit, an unknown unit, another dimension, or is not finite.

    Examples
    --------
    >>> parse_quantity("160 mm", "length")
    0.16
    >>> round(parse_quantity("30 deg", "angle"), 6)
    0.523599
    >>> parse_quantity("1500 rpm", "frequency")
    25.0
    >>> parse_quantity("30 mm", "angle")
    Traceback (most recent call last):
    ...
    pulsectl.errors.QuantityError: quantity must be an angle such as "30 deg", got "30 mm" (a length)
    """
    return parse(text, dimension).si


def parse(text: object, dimension: str) -> Quantity:
    """As :func:`parse_quantity`, but also returns the unit as written, for messages in the user's unit."""
    try:
        dim = DIMENSIONS[dimension]
    except KeyError:
        raise ValueError(f"dimension must be one of {', '.join(DIMENSIONS)}, got {dimension!r}") from None
    expected = f'must be {dim.with_article} such as "{dim.example}"'
    if not isinstance(text, str):
        raise QuantityError(
            f'must be a string with a unit of {dim.noun} ({dim.si_unit}) such as "{dim.example}", '
            f"got {describe_value(text)}"
        )
    got = describe_value(text)
    if len(text) > _MAX_TEXT:
        raise QuantityError(f"{expected}, got a string of {len(text)} characters")
    match = _NUMBER.fullmatch(text)
    if match is None:
        raise QuantityError(f"{expected} (a number, then a unit), got {got}")
    number_text, unit_text = match.groups()
    if not unit_text:
        raise QuantityError(f"{expected}, got {got} without a unit")
    number = float(number_text)
    if not math.isfinite(number):
        raise QuantityError(f'must be a finite {dim.noun} such as "{dim.example}", got {got}')
    factor = _si_factor(unit_text, dimension, expected, got)
    value = number * factor
    if not math.isfinite(value):
        raise QuantityError(f'must be a finite {dim.noun} such as "{dim.example}", got {got} (too large)')
    return Quantity(value, unit_text, dimension)


@functools.lru_cache(maxsize=512)
def _root(unit_text: str) -> tuple[float, pint.Unit]:
    """pint's root units of a unit text and the factor to them (cached: scenarios repeat units)."""
    ureg = registry()
    factor, root = ureg.get_root_units(ureg.parse_units(unit_text))
    return float(factor), root


def _si_factor(unit_text: str, dimension: str, expected: str, got: str) -> float:
    """SI value of 1 ``unit_text``, checking that it has ``dimension`` (angles and rpm included)."""
    if _UNIT.fullmatch(unit_text) is None:
        raise QuantityError(f"{expected}, got {got} (cannot read the unit {describe_value(unit_text)})")
    known = KNOWN_UNITS.get(unit_text)
    if known is not None and known[0] == dimension:
        return known[1]
    return _pint_si_factor(unit_text, dimension, expected, got)


def _pint_si_factor(unit_text: str, dimension: str, expected: str, got: str) -> float:
    """:func:`_si_factor` by pint, for any unit it knows, and the message of each refusal."""
    import pint

    #: pint's own errors and what its parser raises on text it cannot read.
    pint_errors = (pint.errors.PintError, ValueError, TypeError, AttributeError, KeyError, AssertionError)
    try:
        factor, root = _root(unit_text)
    except pint_errors as exc:
        raise QuantityError(f"{expected}, got {got} (unknown unit {describe_value(unit_text)})") from exc
    si_factor, si_root = _root(DIMENSIONS[dimension].si_unit)
    if root == si_root:
        return factor / si_factor
    if dimension == "frequency" and root == _root("rad/s")[1]:
        return factor / (2.0 * math.pi)  # a rotational speed, read as the frequency of the rotation
    raise QuantityError(f"{expected}, got {got} ({_name_of(root)})")


def _name_of(root: pint.Unit) -> str:
    """What dimension a root unit has, in words."""
    for dim in DIMENSIONS.values():
        if root == _root(dim.si_unit)[1]:
            return dim.with_article
    if root == _root("rad/s")[1]:
        return "a rotational speed"
    if root.dimensionless:
        return "a pure number"
    return f"a quantity of dimension {root.dimensionality}"


# --------------------------------------------------------------------------- values shown to an engineer

#: The units a value is printed in, by symbol, each as the number of it in one SI unit
#: (``pulsectl design``'s units: mm, mm/s, ms, kg/s, t/h, m², m³; µm for a particle's size,
#: % for a ratio). :func:`format_si` is the one place an SI float becomes such text.
PER_SI: dict[str, float] = {
    "µm": 1e6,
    "mm": 1e3,
    "m": 1.0,
    "mm/s": 1e3,
    "m/s": 1.0,
    "m²": 1.0,
    "m³": 1.0,
    "ms": 1e3,
    "s": 1.0,
    "h": 1.0 / 3600.0,
    "kg": 1.0,
    "kg/s": 1.0,
    "t/h": 3.6,
    "Hz": 1.0,
    "Pa": 1.0,
    "°": 180.0 / math.pi,
    "kg/m³": 1.0,
    "Pa·s": 1.0,
    "kg·m": 1.0,
    "%": 100.0,
    "": 1.0,
}

#: The unit a quantity of each dimension of :data:`DIMENSIONS` is printed in.
SHOWN_UNITS: dict[str, str] = {
    "length": "mm",
    "angle": "°",
    "time": "s",
    "mass": "kg",
    "pressure": "Pa",
    "velocity": "m/s",
    "volume": "m³",
    "density": "kg/m³",
    "viscosity": "Pa·s",
    "frequency": "Hz",
    "static_moment": "kg·m",
}
#: Lengths below this (SI, m) are printed in µm: a particle's size, not a hopper's.
FINE_LENGTH_M = 1e-4

#: The SI suffix of a column or key name (``gap_width_m``) and the unit its values are printed in,
#: longest suffix first; a name with none of them is a pure number.
_SUFFIX_UNITS = (
    ("_kg_m3", "kg/m³"),
    ("_kg_s", "kg/s"),
    ("_m_s", "mm/s"),
    ("_m2", "m²"),
    ("_m3", "m³"),
    ("_hz", "Hz"),
    ("_pa", "Pa"),
    ("_kg", "kg"),
    ("_s", "s"),
    ("_m", "mm"),
)


def shown_unit(dimension: str, typical_si: float | None = None) -> str:
    """The unit a quantity of ``dimension`` is printed in; ``""`` for a pure number.

    ``typical_si`` picks µm for a length below :data:`FINE_LENGTH_M` (a table chooses one unit
    for a column from its nominal value, so that every row of it reads in the same unit).

    >>> shown_unit("length", 33e-6), shown_unit("length", 0.16), shown_unit("volume"), shown_unit("number")
    ('µm', 'mm', 'm³', '')
    """
    unit = SHOWN_UNITS.get(dimension, "")
    if unit == "mm" and typical_si is not None and abs(typical_si) < FINE_LENGTH_M:
        return "µm"
    return unit


def dimension_of(si_unit: str) -> str:
    """The dimension of :data:`DIMENSIONS` whose SI unit is ``si_unit``; ``"number"`` for any other.

    >>> dimension_of("m^3"), dimension_of("rad"), dimension_of("")
    ('volume', 'angle', 'number')
    """
    return next((name for name, d in DIMENSIONS.items() if d.si_unit == si_unit), "number")


def column_unit(name: str) -> str:
    """The unit the values of an SI-suffixed column are printed in: ``gap_velocity_m_s`` -> mm/s.

    >>> column_unit("outlet_mass_flow_kg_s"), column_unit("gap_width_m"), column_unit("level_psi")
    ('kg/s', 'mm', '')
    """
    return split_column(name)[1]


def split_column(name: str) -> tuple[str, str]:
    """An SI-suffixed column's name without its suffix, and the unit its values are printed in.

    >>> split_column("gap_velocity_m_s"), split_column("bridged")
    (('gap_velocity', 'mm/s'), ('bridged', ''))
    """
    for suffix, unit in _SUFFIX_UNITS:
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)], unit
    return name, ""


def in_unit(si_value: float, unit: str) -> float:
    """An SI value in ``unit``, a key of :data:`PER_SI`: ``in_unit(4.5e-05, "µm")`` is 45."""
    return si_value * PER_SI[unit]


def format_si(si_value: float, unit: str, spec: str = ".4g") -> str:
    """An SI value written in ``unit`` (a key of :data:`PER_SI`), its number formatted by ``spec``.

    >>> format_si(4.48936e-05, "µm", ".2f"), format_si(0.16, "mm", ".1f"), format_si(0.975, "%", ".1f")
    ('44.89 µm', '160.0 mm', '97.5 %')
    >>> format_si(0.0615, "")
    '0.0615'
    """
    number = format(in_unit(si_value, unit), spec)
    return f"{number} {unit}" if unit else number


def column_spec(typical: float, significant: int = 4) -> str:
    """A fixed-point format giving ``typical`` (in the printed unit) ``significant`` digits, so
    that every row of a table's column has the same decimals.

    >>> column_spec(33.0), column_spec(1.0), column_spec(0.0444), column_spec(0.0)
    ('.2f', '.3f', '.5f', '.4f')
    """
    if not math.isfinite(typical) or typical == 0.0:
        return f".{significant}f"
    return f".{max(0, significant - 1 - math.floor(math.log10(abs(typical))))}f"


def si_suffix(dimension: str) -> str:
    """The suffix naming the SI unit of ``dimension`` in a CSV column: ``_m``, ``_m3``, ``_kg_m3``, ``_m_s``;
    ``""`` for a pure number. Sweep's ``hopper.gap_width_m`` and truths' ``permeation_size_m`` use it.

    >>> si_suffix("length"), si_suffix("volume"), si_suffix("velocity"), si_suffix("number")
    ('_m', '_m3', '_m_s', '')
    """
    return unit_suffix(DIMENSIONS[dimension].si_unit) if dimension in DIMENSIONS else ""


def unit_suffix(si_unit: str) -> str:
    """The suffix of a column of values in ``si_unit`` (a :class:`Dimension`'s ``si_unit``): ``kg/m^3`` ->
    ``_kg_m3``; ``""`` for no unit."""
    return "_" + si_unit.replace("^", "").replace("/", "_").replace("*", "") if si_unit else ""
