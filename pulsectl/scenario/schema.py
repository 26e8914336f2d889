"""The schema's machinery: the kinds of a key, its rule, a key, a section, and a section's parsed values.

A scenario file is described by a table of :class:`Section` (one per TOML table), each a
dict of :class:`Key` (kind, required, default, rule) and a ``build`` function turning the
parsed SI values into fields of the :class:`~pulsectl.scenario.settings.Scenario`. The table
itself is :data:`pulsectl.scenario.sections.SECTIONS`; :mod:`pulsectl.scenario.load` reads
files against it.

A quantity's kind is its dimension (a name of :data:`pulsectl.units.DIMENSIONS`); the other
kinds are :data:`NUMBER` (a bare TOML number), :data:`INTEGER`, :data:`BOOLEAN` (a bare
TOML ``true``/``false``), :data:`TEXT` and :data:`CHOICE`; ``many=True`` makes a list of
them. A default is written as in a file ("0 s") and parsed like the user's value.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from pulsectl import units
from pulsectl.errors import ScenarioError, describe_value, show_value

# --------------------------------------------------------------------------- the schema

#: Kinds of a :class:`Key` besides the dimensions of :data:`pulsectl.units.DIMENSIONS`.
NUMBER = "number"
INTEGER = "integer"
BOOLEAN = "boolean"
TEXT = "string"
CHOICE = "choice"


@dataclass(frozen=True)
class Rule:
    """A condition on a parsed value (SI), and how a message states it: ``text`` follows the key's name."""

    test: Callable[[Any], bool]
    text: str


POSITIVE = Rule(lambda x: x > 0, "must be > 0")
NON_NEGATIVE = Rule(lambda x: x >= 0, "must be >= 0")
ACUTE_ANGLE = Rule(lambda x: 0 < x < math.pi / 2, "must be in (0 deg, 90 deg)")
UNIT_INTERVAL = Rule(lambda x: 0 <= x <= 1, "must be in [0, 1]")
OPEN_FRACTION = Rule(lambda x: 0 < x < 1, "must be in (0, 1)")
FRACTION = Rule(lambda x: 0 < x <= 1, "must be in (0, 1]")
NON_EMPTY = Rule(lambda s: bool(s.strip()), "must not be empty")


@dataclass(frozen=True)
class Key:
    """One key of a section: its kind, whether it is required, its default, its rule.

    Parameters
    ----------
    kind : str
        A dimension of :data:`pulsectl.units.DIMENSIONS` (the value is a string
        with a unit), or :data:`NUMBER`, :data:`INTEGER`, :data:`BOOLEAN`, :data:`TEXT`, :data:`CHOICE`.
    required : bool
        A missing required key is an error.
    default : object
        The value of a missing key, written as in a file ("0 s"); None: the key
        is None when missing.
    rule : Rule, optional
        Checked on the SI value (on each item where ``many``).
    many : bool
        The value is a list of such items.
    choices : tuple of str
        The allowed strings of a :data:`CHOICE`.
    example : str
        An example written as in a file, for messages; quantities take their dimension's.
    rows : str
        With ``many``: the value is a list of lists, each inner list one row named so in
        messages (``"locus"``: ``normal_stress locus 2 item 3``); the SI value a tuple of tuples.
    """

    kind: str
    required: bool = False
    default: object = None
    rule: Rule | None = None
    many: bool = False
    choices: tuple[str, ...] = ()
    example: str = ""
    rows: str = ""


class SectionValues:
    """The parsed keys of one section, and how to word an error about one of them.

    ``label`` is the section's name in messages where it is not ``section`` itself: the
    plant's truth (``[truth.powder]``) is parsed against the schema of ``[powder]``.
    """

    def __init__(self, source: str, section: str, label: str | None = None) -> None:
        self.source = source
        self.section = section
        self.label = section if label is None else label
        self._items: dict[str, _Item] = {}
        self._subsections: dict[str, SectionValues] = {}

    def subsection(self, name: str) -> SectionValues:
        """The parsed values of the sub-table ``[section.name]`` (empty where the file has none)."""
        return self._subsections.get(name) or SectionValues(
            self.source, f"{self.section}.{name}", f"{self.label}.{name}"
        )

    def any_given(self) -> bool:
        """True where the file gives at least one key of this section."""
        return any(item.given for item in self._items.values())

    def __getitem__(self, key: str) -> Any:
        """The SI value of ``key`` (its default where not given), None where absent."""
        item = self._items.get(key)
        return None if item is None else item.si

    def given(self, key: str) -> bool:
        """True where the file gives ``key`` (not a default)."""
        item = self._items.get(key)
        return item is not None and item.given

    def raw(self, key: str) -> object:
        """The value of ``key`` as written in the file (a TOML value), None where absent."""
        item = self._items.get(key)
        return None if item is None else item.written

    def shown(self, key: str) -> str:
        """The value of ``key`` as the user wrote it: ``325 mm``, ``1.35``."""
        item = self._items[key]
        return _shown(item.written, is_quantity=isinstance(item.quantity, units.Quantity))

    def in_unit_of(self, key: str, si_value: float) -> str:
        """An SI value of the dimension of ``key``, written in the unit the user gave ``key``."""
        quantity = self._items[key].quantity
        if isinstance(quantity, units.Quantity):
            return quantity.format_in_unit(si_value)
        return f"{si_value:.6g}"

    def where(self, key: str = "") -> str:
        """``file: [section] key``, the start of every message."""
        place = f"[{self.label}]" if self.label else ""
        return f"{self.source}: " + " ".join(p for p in (place, key) if p)

    def error(self, key: str, text: str) -> ScenarioError:
        """``file: [section] key text``, to raise."""
        return ScenarioError(f"{self.where(key)} {text}")


@dataclass(frozen=True)
class _Item:
    si: Any
    written: object
    given: bool
    quantity: object = None  # the units.Quantity of a quantity (a tuple of them for a list), else None


@dataclass(frozen=True)
class Section:
    """One TOML table of a scenario file.

    A dotted name such as ``"powder.shear_test"`` is a sub-table of its parent section
    (``[powder.shear_test]`` in the file); it is parsed with its parent, just before the
    parent's ``build``, which reads it as ``values.subsection("shear_test")``.

    ``build`` turns the section's values into fields of :class:`Scenario`;
    ``checks`` are the rules between its keys, each raising ``values.error(...)``.
    """

    keys: Mapping[str, Key]
    build: Callable[[SectionValues], dict[str, object]]
    required: bool = True
    checks: tuple[Callable[[SectionValues], None], ...] = ()


def _shown(written: object, *, is_quantity: bool) -> str:
    """A value as the user wrote it, for "got ...": ``325 mm`` for a quantity, else as in TOML."""
    return (
        show_value(written.strip()).strip('"')
        if is_quantity and isinstance(written, str)
        else show_value(written)
    )


def _number(value: object) -> float | None:
    """A TOML number as a float (inf where too large), None for anything else."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    try:
        return float(value)
    except OverflowError:
        return math.inf


def _describe_for_number(value: object) -> str:
    if isinstance(value, str):
        return f"the string {describe_value(value)}" if value.strip() else "the empty string"
    return describe_value(value)


def _expected(spec: Key, *, plural: bool = False) -> str:
    """What a key's value must be, in words: 'a length such as "160 mm"'."""
    if spec.kind in units.DIMENSIONS:
        dim = units.DIMENSIONS[spec.kind]
        thing = (
            (dim.noun[:-1] + "ies" if dim.noun.endswith("y") else dim.noun + "s")
            if plural
            else dim.with_article
        )
        return f'{thing} such as "{dim.example}"'
    if spec.kind == CHOICE:
        options = ", ".join(f'"{c}"' for c in spec.choices)
        return f"one of {options}" if not plural else f"strings out of {options}"
    if spec.kind == BOOLEAN:
        return "true or false (bare TOML booleans)" if plural else "true or false (a bare TOML boolean)"
    noun = {NUMBER: "bare number", INTEGER: "integer", TEXT: "string"}[spec.kind]
    thing = f"{noun}s" if plural else ("an " if noun[0] in "aeiou" else "a ") + noun
    return f"{thing} such as {spec.example}" if spec.example and not plural else thing
