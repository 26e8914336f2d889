"""Physical quantities written as text ("160 mm", "30 deg") and read into SI floats.

One pint registry serves the whole package: :func:`registry` creates it on
first use (it takes about 0.3 s) and ``pulsectl.units.ureg`` names the same
object. :func:`parse_quantity` is the one entry point the scenario loader uses.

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

import pint

from pulsectl.errors import QuantityError, describe_value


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
#: pint's own errors and what its parser raises on text it cannot read.
_PINT_ERRORS = (pint.errors.PintError, ValueError, TypeError, AttributeError, KeyError, AssertionError)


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
    try:
        factor, root = _root(unit_text)
    except _PINT_ERRORS as exc:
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
