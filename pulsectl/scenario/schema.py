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

import difflib
import math
import numbers
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from pulsectl import units
from pulsectl.errors import QuantityError, ScenarioError, describe_value, show_value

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

    def expected(self, *, plural: bool = False) -> str:
        """What the key's value must be, in words: 'a length such as "160 mm"'."""
        return _expected(self, plural=plural)

    def check(self, values: SectionValues, label: str, si: Any, shown: str) -> None:
        """The key's rule on one SI item (the one place it is applied): text and SI values alike."""
        if self.rule is not None and not self.rule.test(si):
            raise values.error(label, f"{self.rule.text}, got {shown}")

    def parse(self, values: SectionValues, key: str, written: object) -> tuple[Any, Any]:
        """A value as written in a file (a TOML value): its SI value and its quantities (for units)."""
        if not self.many:
            return self._parse_item(values, key, written)
        if not isinstance(written, list):
            raise values.error(
                key, f"must be a list of {self.expected(plural=True)}, got {describe_value(written)}"
            )
        if not self.rows:
            items = [self._parse_item(values, f"{key} item {i + 1}", w) for i, w in enumerate(written)]
            return tuple(si for si, _ in items), tuple(q for _, q in items)
        si_rows, quantity_rows = [], []
        for r, row in enumerate(written):
            label = f"{key} {self.rows} {r + 1}"
            if not isinstance(row, list):
                raise values.error(
                    label, f"must be a list of {self.expected(plural=True)}, got {describe_value(row)}"
                )
            items = [self._parse_item(values, f"{label} item {i + 1}", w) for i, w in enumerate(row)]
            si_rows.append(tuple(si for si, _ in items))
            quantity_rows.append(tuple(q for _, q in items))
        return tuple(si_rows), tuple(quantity_rows)

    def from_si(self, values: SectionValues, key: str, si: object) -> tuple[Any, object, Any]:
        """A value given in SI (a float in m, a string of a choice, a list of them), checked by the
        same kind test and rule as a written one: its SI value, how it is written, its quantities."""
        if not self.many:
            return self._si_item(values, key, si)
        if not isinstance(si, list | tuple):
            raise values.error(key, f"must be a list of {self._si_expected(plural=True)}, got {si!r}")
        rows = [si] if not self.rows else si
        out_si, out_written, out_q = [], [], []
        for r, row in enumerate(rows):
            label = f"{key} {self.rows} {r + 1}" if self.rows else key
            if not isinstance(row, list | tuple):
                raise values.error(label, f"must be a list of {self._si_expected(plural=True)}, got {row!r}")
            items = [self._si_item(values, f"{label} item {i + 1}", x) for i, x in enumerate(row)]
            out_si.append(tuple(x for x, _, _ in items))
            out_written.append([w for _, w, _ in items])
            out_q.append(tuple(q for _, _, q in items))
        if not self.rows:
            return out_si[0], out_written[0], out_q[0]
        return tuple(out_si), out_written, tuple(out_q)

    def _parse_item(self, values: SectionValues, label: str, written: object) -> tuple[Any, Any]:
        """The SI value of one written item, and its parsed quantity (for its unit) where it has one."""
        quantity = None
        if self.kind in units.DIMENSIONS:
            try:
                quantity = units.parse(written, self.kind)
            except QuantityError as exc:
                raise values.error(label, exc.reason) from exc
            si: Any = quantity.si
        elif self.kind == NUMBER:
            si = _number(written)
            if si is None:
                raise values.error(label, f"must be {self.expected()}, got {_describe_for_number(written)}")
            if not math.isfinite(si):
                raise values.error(label, f"must be a finite number, got {show_value(written)}")
        elif self.kind == INTEGER:
            if isinstance(written, bool) or not isinstance(written, int):
                raise values.error(label, f"must be {self.expected()}, got {_describe_for_number(written)}")
            si = written
        elif self.kind == BOOLEAN:
            if not isinstance(written, bool):
                raise values.error(label, f"must be {self.expected()}, got {describe_value(written)}")
            si = written
        elif self.kind in (TEXT, CHOICE):
            if not isinstance(written, str):
                raise values.error(label, f"must be {self.expected()}, got {describe_value(written)}")
            si = written
            self._check_choice(values, label, written)
        else:  # a schema bug, not a user's error
            raise TypeError(f"unknown kind {self.kind!r} of key {label}")
        self.check(values, label, si, _shown(written, is_quantity=quantity is not None))
        return si, quantity

    def _si_item(self, values: SectionValues, label: str, si: object) -> tuple[Any, object, Any]:
        """One SI item: the kind's test, then the rule; a quantity is written in its SI unit, exactly."""
        quantity = None
        if self.kind in units.DIMENSIONS or self.kind == NUMBER:
            if isinstance(si, bool) or not isinstance(si, numbers.Real):
                raise values.error(label, f"must be {self._si_expected()}, got {si!r}")
            value: Any = float(si)
            if not math.isfinite(value):
                raise values.error(label, f"must be {self._si_expected(finite=True)}, got {value!r}")
            if self.kind == NUMBER:
                written: object = value
            else:
                unit = units.DIMENSIONS[self.kind].si_unit
                written = f"{value!r} {unit}"
                quantity = units.Quantity(value, unit, self.kind)
        elif self.kind == INTEGER:
            if isinstance(si, bool) or not isinstance(si, numbers.Integral):
                raise values.error(label, f"must be {self.expected()}, got {si!r}")
            value = written = int(si)
        elif self.kind == BOOLEAN:
            if not isinstance(si, bool):
                raise values.error(label, f"must be {self.expected()}, got {si!r}")
            value = written = si
        elif self.kind in (TEXT, CHOICE):
            if not isinstance(si, str):
                raise values.error(label, f"must be {self.expected()}, got {si!r}")
            value = written = si
            self._check_choice(values, label, si)
        else:  # a schema bug, not a user's error
            raise TypeError(f"unknown kind {self.kind!r} of key {label}")
        self.check(values, label, value, _shown(written, is_quantity=quantity is not None))
        return value, written, quantity

    def _si_expected(self, *, plural: bool = False, finite: bool = False) -> str:
        """What an SI value of the key must be, in words: 'a finite number of m'."""
        if self.kind not in units.DIMENSIONS and self.kind != NUMBER:
            return self.expected(plural=plural)
        noun = "finite numbers" if plural else "a finite number" if finite else "a number"
        return f"{noun} of {units.DIMENSIONS[self.kind].si_unit}" if self.kind != NUMBER else noun

    def _check_choice(self, values: SectionValues, label: str, written: str) -> None:
        if self.kind == CHOICE and written not in self.choices:
            close = difflib.get_close_matches(written, self.choices, n=1, cutoff=0.6)
            hint = f' (did you mean "{close[0]}"?)' if close else ""
            raise values.error(label, f"must be {self.expected()}, got {describe_value(written)}{hint}")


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

    def copy(self, source: str | None = None, label: str | None = None) -> SectionValues:
        """A copy to change (its values and sub-tables are shared until set), renamed where given."""
        new = SectionValues(
            self.source if source is None else source, self.section, self.label if label is None else label
        )
        new._items = dict(self._items)
        return new

    def set(self, key: str, si: Any, *, written: object, given: bool = True, quantity: object = None) -> None:
        """Set ``key`` to a parsed value: SI, as written (for messages and files), its quantities."""
        self._items[key] = _Item(si, written, given, quantity)

    def remove(self, key: str) -> None:
        """Forget ``key`` (a caller then sets its default, where it has one)."""
        self._items.pop(key, None)

    def attach(self, name: str, values: SectionValues) -> None:
        """Make ``values`` the sub-table ``[section.name]`` (parsed with its parent)."""
        self._subsections[name] = values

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

    def quantity(self, key: str) -> object:
        """The parsed quantity of ``key`` (its unit as written), a tuple of them for a list; None else."""
        item = self._items.get(key)
        return None if item is None else item.quantity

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
