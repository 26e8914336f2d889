"""The scenario loader: one TOML file in, one Scenario in SI units out, or one line of error.

:func:`load_scenario` reads the file and hands its table to :func:`parse_scenario`, which
parses each section's keys (:meth:`Key.parse`) and then checks and builds every section
(:func:`_build`). :func:`with_values` changes a loaded scenario's SI values (sweeps, batches
of truths) and runs the same :func:`_build` on them: no text written and parsed again.
Parsing, unknown-key and missing-key errors, units and rules all come from the schema table
(:mod:`pulsectl.scenario.sections`); the checks that need several sections at once (an
arch-free outlet, a computable model, a run a machine can hold) are here.
"""

from __future__ import annotations

import copy
import difflib
import math
import os
import re
import sys
import tomllib
from collections.abc import Callable, Mapping
from typing import Any, cast

from plant_model.bridge import CONE, WEDGE, powder_minimum_outlet_width
from plant_model.errors import ModelError, NoArchFreeOutletError
from plant_model.hopper import HopperGeometry
from plant_model.materials import Powder
from plant_model.vibration import Drive
from pulsectl.errors import ScenarioError, describe_value, show_value
from pulsectl.scenario import budget
from pulsectl.scenario.schema import Key, Section, SectionValues
from pulsectl.scenario.sections import ROOT_KEYS, SECTIONS, TRUTH_ALTERNATIVES, TRUTH_SECTIONS
from pulsectl.scenario.settings import Scenario

# --------------------------------------------------------------------------- loading


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Read a scenario TOML file into a :class:`Scenario` in SI units.

    Parameters
    ----------
    path : str or path-like
        The file; it names the scenario in every message, as given.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        One line, ``{path}: [{section}] {key} must be ..., got {value}``, for a
        file that cannot be read, is not UTF-8 or not TOML, and for any key that
        is unknown, missing, of the wrong type or unit, or breaks a rule.

    Examples
    --------
    >>> s = load_scenario("scenarios/rig_a_gap160.toml")
    >>> s.hopper.gap_width_m, round(s.initial_mass_kg)
    (0.16, 1878)
    """
    source = os.fspath(path)
    try:
        with open(path, "rb") as f:
            content = f.read()
    except OSError as exc:
        raise ScenarioError(f"{source}: cannot read the scenario file ({exc.strerror or exc})") from exc
    try:
        text = content.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            f"{source}: the scenario file must be UTF-8 text, got byte 0x{content[exc.start]:02x} "
            f"at offset {exc.start}"
        ) from exc
    try:
        data = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, ValueError, RecursionError) as exc:
        # tomllib raises plain ValueError on integers beyond Python's digit limit.
        raise ScenarioError(f"{source}: invalid TOML: {_toml_error(text, exc)}") from exc
    return parse_scenario(data, source)


#: Where tomllib's message says it stopped (its error has no line attribute before Python 3.14).
_TOML_AT = re.compile(r"\(at line (\d+), column \d+\)$")
#: A ``key = value`` line and a ``[table]`` or ``[[array]]`` header, as far as a key's name goes.
_TOML_KEY = re.compile(r"\s*([\w\-.\"' ]+?)\s*=")
_TOML_TABLE = re.compile(r"\s*\[\[?\s*([^\]]+?)\s*\]")


def _toml_error(text: str, exc: Exception) -> str:
    """tomllib's message with the text of the line it names; for a key given twice, the key first.

    >>> at = tomllib.TOMLDecodeError("Cannot overwrite a value (at line 3, column 6)")
    >>> _toml_error("[a]\\nx = 1\\nx = 2\\n", at)
    '[a] x is given twice, a key once per table: Cannot overwrite a value (at line 3, column 6): x = 2'
    """
    message = str(exc)
    where = _TOML_AT.search(message)
    lines = text.splitlines()
    if where is None or not 1 <= int(where.group(1)) <= len(lines):
        return message
    number = int(where.group(1))
    line = lines[number - 1].strip()
    shown = line if len(line) <= 80 else line[:77] + "..."
    key = _TOML_KEY.match(line)
    if not message.startswith("Cannot overwrite a value") or key is None:
        return f"{message}: {shown}"
    tables = (_TOML_TABLE.match(above) for above in reversed(lines[: number - 1]))
    table = next((found.group(1) for found in tables if found), None)
    path = [*(table.split(".") if table else ()), *key.group(1).split(".")]
    if not _toml_has(lines[: number - 1], [part.strip().strip("\"'") for part in path]):
        return f"{message}: {shown}"  # not a plain repeat (a key under one that holds a value, say)
    name = f"[{table}] {key.group(1)}" if table else key.group(1)
    return f"{name} is given twice, a key once per table: {message}: {shown}"


def _toml_has(lines: list[str], path: list[str]) -> bool:
    """True where the TOML ``lines`` parse and set the key ``path`` (in the last of an array of tables)."""
    try:
        node: Any = tomllib.loads("\n".join(lines))
    except (tomllib.TOMLDecodeError, ValueError, RecursionError):
        return False
    for part in path:
        node = node[-1] if isinstance(node, list) and node and isinstance(node[-1], dict) else node
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
    return True


def parse_scenario(data: dict, source: str = "<string>") -> Scenario:
    """Check a scenario table (as :func:`tomllib.load` returns it) and build its :class:`Scenario`.

    Parameters
    ----------
    data : dict
        The TOML table; it is not modified, and a deep copy is kept as
        :attr:`Scenario.raw`.
    source : str
        Names the scenario in messages: the file name, or ``"<string>"``.

    Raises
    ------
    ScenarioError
        As :func:`load_scenario`.
    """
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: a scenario must be a table of sections, got {describe_value(data)}")
    _check_table_names(data, source)
    parsed: dict[str, SectionValues] = {"": SectionValues(source, "")}
    for key, spec in ROOT_KEYS.items():
        _parse_key(parsed[""], key, spec, data)

    def parse(name: str, label: str) -> SectionValues:
        parent, _, child = name.rpartition(".")
        table = data.get(name) if not parent else data.get(parent)
        if parent:
            table = table.get(child) if isinstance(table, dict) else None
            if table is not None and not isinstance(table, dict):
                raise ScenarioError(
                    f"{source}: [{label}] must be a table of keys, got {describe_value(table)}"
                )
        values = parsed[name] = _parse_section(source, name, SECTIONS[name], table, label)
        return values

    fields = _build(parse)
    return _scenario(parsed, fields, raw=copy.deepcopy(data))


def with_values(scenario: Scenario, changes: Mapping[str, object], *, source: str | None = None) -> Scenario:
    """The scenario with keys set to SI values, checked by the rules a file's values are checked by.

    Parameters
    ----------
    scenario : Scenario
        As :func:`load_scenario` or :func:`parse_scenario` built it (it keeps its parsed values).
    changes : mapping
        Dotted keys as in :func:`apply_overrides` (``"hopper.gap_width"``,
        ``"truth.powder.porosity"``, ``"powder.shear_test.normal_stress"``, ``"name"``) to values
        in SI units: a float in the SI unit of the key's dimension (m, rad, kg/m^3, ...) or for a
        bare number, an int, a bool, the string of a choice, a list for a list key. None removes
        the key (its default, where it has one). Nothing is written as text and parsed again.
    source : str, optional
        Names the new scenario in messages (default: the scenario's own).

    Raises
    ------
    ScenarioError
        One line naming the source, section, key, rule and value: an unknown key, a value of the
        wrong type, a key's rule, a rule between keys or sections.

    Examples
    --------
    >>> s = load_scenario("scenarios/rig_a_gap160.toml")
    >>> t = with_values(s, {"hopper.gap_width": 0.12})
    >>> t.hopper.gap_width_m, t.raw["hopper"]["gap_width"], s.hopper.gap_width_m
    (0.12, '0.12 m', 0.16)
    >>> with_values(s, {"control.psi_max": 1.5})
    Traceback (most recent call last):
    ...
    pulsectl.errors.ScenarioError: scenarios/rig_a_gap160.toml: [control] psi_max must be in (0, 1], got 1.5
    """
    source = scenario.source if source is None else source
    if not scenario.parsed:
        raise ScenarioError(f"{source}: with_values needs a scenario built by the loader")
    parsed = {name: values.copy(source=source) for name, values in scenario.parsed.items()}
    written: dict[str, object] = {}
    for dotted, value in changes.items():
        section, key, spec = _schema_key(str(dotted), value, source)
        values = parsed[section]
        if value is None:
            values.remove(key)
            _parse_key(values, key, spec, {}, required=False)  # the default, where there is one
            written[dotted] = None
        else:
            si, written[dotted], quantity = spec.from_si(values, key, value)
            values.set(key, si, written=written[dotted], quantity=quantity)
    fields = _build(lambda name, label: parsed[name])
    return _scenario(parsed, fields, raw=apply_overrides(scenario.raw, written, source=source))


def _schema_key(dotted: str, value: object, source: str) -> tuple[str, str, Key]:
    """The section, key and :class:`Key` of a dotted name, or the loader's error for an unknown one."""
    section, _, key = dotted.rpartition(".")
    if not section:
        if key not in ROOT_KEYS:
            raise _unknown(SectionValues(source, ""), key, value)
        return "", key, ROOT_KEYS[key]
    if section not in SECTIONS:
        raise _unknown(SectionValues(source, ""), section, {})
    if key not in SECTIONS[section].keys:
        raise _unknown(SectionValues(source, section), key, value)
    return section, key, SECTIONS[section].keys[key]


def _scenario(parsed: dict[str, SectionValues], fields: dict[str, object], *, raw: dict) -> Scenario:
    """The Scenario of parsed and built sections, with the plant's truth where ``[truth]`` gives keys."""
    root = parsed[""]
    truth_parsed = _truth_values(parsed, cast(Powder, fields["powder"]))
    truth = None
    if truth_parsed is not None:
        truth_fields = _build(lambda name, label: truth_parsed[name])
        truth_raw = _truth_table(raw, cast(Powder, fields["powder"]))
        truth = Scenario(
            name=root["name"], source=root.source, raw=truth_raw, parsed=truth_parsed, **truth_fields
        )
    return Scenario(name=root["name"], source=root.source, raw=raw, truth=truth, parsed=parsed, **fields)


def _check_table_names(data: dict, source: str) -> None:
    """Every name at the root of ``data`` is a root key or a section (a table)."""
    root = SectionValues(source, "")
    for name, value in data.items():
        if name in ROOT_KEYS:
            continue
        if name in SECTIONS and "." not in name:  # a dotted name is a sub-table, not a root table
            if not isinstance(value, dict):
                raise ScenarioError(
                    f"{source}: [{name}] must be a table of keys, got {describe_value(value)}"
                )
            continue
        raise _unknown(root, name, value)


#: How the sections of the truth's pass are named in messages: ``[truth.powder]``, ...
_TRUTH_LABELS = {name: f"truth.{name}" for name in TRUTH_SECTIONS}


def _truth_values(
    parsed: Mapping[str, SectionValues], nominal_powder: Powder
) -> dict[str, SectionValues] | None:
    """The plant's parsed values under ``[truth]``: the nominal ones with the truth's keys put in (its
    sections named ``[truth.NAME]`` in messages); None without truth keys. The caller checks and
    builds them with every rule.

    A truth key that stands for others (:data:`TRUTH_ALTERNATIVES`: ``amplitude`` for
    ``static_moment`` and ``vibrating_mass``, a friction angle for ``[powder.shear_test]``)
    replaces the nominal file's alternatives; where it replaces a shear test, the angles and
    σ0 the truth does not give keep the nominal fit's values.
    """
    given = {name: parsed[f"truth.{name}"] for name in TRUTH_SECTIONS if parsed[f"truth.{name}"].any_given()}
    if not given:
        return None
    merged: dict[str, SectionValues] = {}
    for name, values in parsed.items():
        if name == "truth" or name.startswith("truth."):
            merged[name] = SectionValues(values.source, name, values.label)  # the truth has no truth
            continue
        top = name.partition(".")[0]
        label = _TRUTH_LABELS[top] + name[len(top) :] if top in _TRUTH_LABELS else None
        merged[name] = values.copy(label=label)
    for name, truth in given.items():
        section = merged[name]
        keys = SECTIONS[name].keys
        pair = TRUTH_ALTERNATIVES.get(name)
        for group, others in () if pair is None else (pair, pair[::-1]):
            if not any(truth.given(key) for key in group):
                continue
            if others == ("shear_test",) and merged[f"{name}.shear_test"].any_given():
                for key in group:
                    if not truth.given(key):
                        si = _nominal_friction(nominal_powder)[key]
                        section.set(key, si, written=si)  # the fit's value, exactly
            for key in others:
                if key == "shear_test":
                    sub = f"{name}.shear_test"
                    merged[sub] = SectionValues(section.source, sub, merged[sub].label)
                else:
                    section.remove(key)
                    _parse_key(section, key, keys[key], {}, required=False)
        for key in keys:
            if truth.given(key):
                section.set(key, truth[key], written=truth.raw(key), quantity=truth.quantity(key))
    return merged


def _truth_table(data: dict, nominal_powder: Powder) -> dict:
    """The table of the plant's truth, for :attr:`Scenario.raw`: the nominal one with ``[truth]`` put in
    (as :func:`_truth_values` puts in the values)."""
    truth = data.get("truth") or {}
    merged = copy.deepcopy({k: v for k, v in data.items() if k != "truth"})
    for name in TRUTH_SECTIONS:
        table = truth.get(name)
        if not table:
            continue
        section = merged.setdefault(name, {})
        pair = TRUTH_ALTERNATIVES.get(name)
        for group, others in () if pair is None else (pair, pair[::-1]):
            if not any(key in table for key in group):
                continue
            if others == ("shear_test",) and "shear_test" in section:
                angles = _nominal_friction(nominal_powder)
                section.update(
                    {key: _written_friction(key, angles[key]) for key in group if key not in table}
                )
            for key in others:
                section.pop(key, None)
        section.update(copy.deepcopy(table))
    return merged


def _nominal_friction(p: Powder) -> dict[str, float]:
    """The nominal powder's φ_i, φ_st and σ0 (fitted to its shear test), in SI, by key."""
    return {
        "internal_friction_angle": p.internal_friction_angle_rad,
        "stationary_friction_angle": p.stationary_friction_angle_rad,
        "tensile_strength": p.tensile_strength_pa,
    }


def _written_friction(key: str, si: float) -> str:
    return f"{si!r} Pa" if key == "tensile_strength" else f"{si!r} rad"


def _build(values_of: Callable[[str, str], SectionValues]) -> dict[str, object]:
    """Every section checked and built, in the schema's order: the Scenario's fields.

    ``values_of(name, label)`` gives a section's values (the loader parses them there, from the
    file; :func:`with_values` has them already), ``label`` its name in messages. A section's rules
    between keys run before its sub-tables are taken, as in a file read top down.
    """
    fields: dict[str, object] = {}
    parsed: dict[str, SectionValues] = {}
    for name, section in SECTIONS.items():
        if "." in name:
            continue  # a sub-table, built with its parent
        values = parsed[name] = values_of(name, name)
        for check in section.checks:
            check(values)
        for child, sub in _subsections(name).items():
            sub_values = values_of(f"{name}.{child}", f"{values.label}.{child}")
            for check in sub.checks:
                check(sub_values)
            values.attach(child, sub_values)
        try:
            fields.update(section.build(values))
        except ScenarioError as exc:
            if str(exc).startswith(f"{values.source}: "):
                raise  # located already, by values.error(...)
            raise ScenarioError(f"{values.where()} {exc}") from exc
        except ModelError as exc:
            raise ScenarioError(f"{values.where()} {exc}") from exc
    _check_arch_free(parsed["powder"], fields)
    _check_computable(parsed, fields)
    _check_level_mode(parsed["control"], parsed["sensors"])
    _check_faults(parsed["sensors"].source, fields)
    return fields


def _check_faults(source: str, fields: dict[str, object]) -> None:
    """A fault of ``[faults] plant`` on a sensor the plant does not have would never apply."""
    faults, sensors = fields.get("faults"), fields.get("sensors")
    if faults is None or sensors is None:
        return
    n = len(sensors.level_switches)
    for i, f in enumerate(faults.plant):
        index = f.switch_index()
        if f.target.startswith("level_switch") and (n == 0 or (index is not None and index >= n)):
            rule = f"[sensors] level_switches has {n} switch(es), so the fault would never apply"
        elif f.target == "hopper_load_cells" and not sensors.hopper_load_cells:
            rule = "[sensors] hopper_load_cells is false, so the fault would never apply"
        else:
            continue
        raise ScenarioError(f"{source}: [faults] plant[{i}]: {rule}, got {f.target!r}")


def apply_overrides(data: dict, overrides: Mapping[str, object], *, source: str = "<overrides>") -> dict:
    """A copy of a scenario table with keys replaced: ``{"hopper.gap_width": "120 mm"}``.

    Parameters
    ----------
    data : dict
        A scenario table, such as :attr:`Scenario.raw`; not modified.
    overrides : mapping
        Dotted keys, ``section.key`` (or a root key such as ``name``), to values
        written as in a file. None removes the key (to swap ``amplitude`` for
        ``static_moment``, say). A missing section is created.
    source : str
        Names the overrides in messages.

    Raises
    ------
    ScenarioError
        For a section or key that the schema does not know, or a section of
        ``data`` that is not a table. Values are checked by :func:`parse_scenario`.

    Examples
    --------
    >>> new = apply_overrides({"hopper": {"gap_width": "160 mm"}}, {"hopper.gap_width": "120 mm"})
    >>> new["hopper"]["gap_width"]
    '120 mm'
    """
    new = copy.deepcopy(data)
    for dotted, value in overrides.items():
        section, _, key = str(dotted).rpartition(".")
        if not section:
            if key not in ROOT_KEYS:
                raise _unknown(SectionValues(source, ""), key, value)
            table = new
        else:
            if section not in SECTIONS:
                raise _unknown(SectionValues(source, ""), section, {})
            if key not in SECTIONS[section].keys:
                raise _unknown(SectionValues(source, section), key, value)
            table = new
            for depth, part in enumerate(section.split(".")):  # [powder.shear_test]: a sub-table
                table = table.setdefault(part, {})
                if not isinstance(table, dict):
                    place = ".".join(section.split(".")[: depth + 1])
                    raise ScenarioError(
                        f"{source}: [{place}] must be a table of keys, got {describe_value(table)}"
                    )
        if value is None:
            table.pop(key, None)
        else:
            table[key] = value
    return new


def _unknown(where: SectionValues, name: object, value: object) -> ScenarioError:
    """The error for a key or section the schema does not know, with the closest known name."""
    name = str(name)
    if where.section:
        children = list(_subsections(where.section))
        known = [*SECTIONS[where.section].keys, *children]
        table = isinstance(value, dict) and children
        what = f"a {'sub-table' if table else 'key'} of [{where.label}]"
    elif isinstance(value, dict):
        known, what = list(SECTIONS), "a section"
    else:
        known, what = [*ROOT_KEYS, *SECTIONS], "a key"
    is_section = isinstance(value, dict) and not where.section
    close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
    if not where.section and "." in name and name in SECTIONS:  # ["powder.shear_test"], quoted
        parent = name.rpartition(".")[0]
        hint = f"it is a sub-table of [{parent}]: write [{name}] without quotes"
    elif close:
        hint = (
            f"did you mean [{close[0]}]?"
            if is_section and close[0] in SECTIONS
            else f"did you mean {close[0]}?"
        )
    else:
        hint = f"known: {', '.join(known)}"
    shown = show_value(name)[1:-1]
    label = f"[{shown}]" if is_section else shown
    return ScenarioError(f"{where.where(label)} is not {what}; {hint}")


def _subsections(name: str) -> dict[str, Section]:
    """The sub-tables of section ``name``: ``{"shear_test": SECTIONS["powder.shear_test"]}``."""
    prefix = f"{name}."
    return {
        sub[len(prefix) :]: spec
        for sub, spec in SECTIONS.items()
        if sub.startswith(prefix) and "." not in sub[len(prefix) :]
    }


def _parse_section(
    source: str, name: str, section: Section, table: object, label: str | None = None
) -> SectionValues:
    values = SectionValues(source, name, label)
    if table is None:
        if section.required:
            needed = ", ".join(k for k, spec in section.keys.items() if spec.required)
            raise ScenarioError(f"{values.where()} section is missing; it needs {needed}")
        table = {}
    table = cast(dict, table)  # parse_scenario checked that it is a table
    children = _subsections(name)
    for key, value in table.items():
        if key not in section.keys and key not in children:
            raise _unknown(values, key, value)
    for key, spec in section.keys.items():
        _parse_key(values, key, spec, table)
    return values


def _parse_key(values: SectionValues, key: str, spec: Key, table: dict, *, required: bool = True) -> None:
    """Parse ``table[key]`` into ``values``: its default where absent; missing where required."""
    if key in table:
        written, given = table[key], True
    elif spec.required and required:
        raise values.error(key, f"is missing: it must be {spec.expected()}")
    elif spec.default is None:
        return
    else:
        written, given = spec.default, False
    si, quantity = spec.parse(values, key, written)
    values.set(key, si, written=written, given=given, quantity=quantity)


def _check_arch_free(powder_values: SectionValues, fields: dict[str, object]) -> None:
    """Eq. 6 must have a positive denominator, else no outlet of any width is arch-free."""
    powder = cast(Powder, fields["powder"])
    hopper = cast(HopperGeometry, fields["hopper"])
    if powder.wall_friction_angle_rad + hopper.half_angle_rad >= 0.5 * math.pi:
        bound = 90.0 - math.degrees(hopper.half_angle_rad)
        raise powder_values.error(
            "wall_friction_angle",
            f"must be < 90° − [hopper] half_angle = {bound:.4g} deg for Eq. 6 (a mass-flow hopper), "
            f"got {powder_values.shown('wall_friction_angle')}",
        )
    try:
        powder_minimum_outlet_width([WEDGE, CONE], half_angle_rad=hopper.half_angle_rad, powder=powder)
    except NoArchFreeOutletError as exc:
        sin_i = math.sin(powder.internal_friction_angle_rad)
        sin_st = math.sin(powder.stationary_friction_angle_rad)
        angles = (
            f"internal_friction_angle = {_angle_shown(powder_values, 'internal_friction_angle', powder)} and "
            f"stationary_friction_angle = {_angle_shown(powder_values, 'stationary_friction_angle', powder)}"
        )
        if sin_st > sin_i:
            bound = 0.5 * ((1.0 - sin_st * sin_i) / (sin_st - sin_i) + 1.0)
            rule = f"must be < {bound:.6g} for Eq. 6 to have an arch-free outlet with {angles}"
        else:
            rule = f"must leave Eq. 6 a positive denominator with {angles} ({exc})"
        raise powder_values.error("flow_factor", f"{rule}, got {powder_values.shown('flow_factor')}") from exc


def _angle_shown(v: SectionValues, key: str, powder: Powder) -> str:
    """A friction angle as the user wrote it, or as [powder.shear_test] derived it."""
    if v.given(key):
        return v.shown(key)
    return f"{math.degrees(getattr(powder, f'{key}_rad')):.4g} deg (from [powder.shear_test])"


#: Relative spacing of doubles: a quantisation step finer than this share of the values it
#: rounds cannot change a reading, and value/step overflows long before the step reaches 0.
_EPS = sys.float_info.epsilon


def _check_computable(parsed: Mapping[str, SectionValues], fields: dict[str, object]) -> None:
    """Bounds across sections that keep every number of a run finite and the run's size bounded.

    Each bound comes from physics (the particles are denser than the air) or from what a
    float or a run can hold (:mod:`pulsectl.scenario.budget`); the message names the key to change.
    """
    silo, hopper_v, air_v, drive_v = parsed["silo"], parsed["hopper"], parsed["air"], parsed["drive"]
    powder = cast(Powder, fields["powder"])
    hopper = cast(HopperGeometry, fields["hopper"])
    drive = cast(Drive, fields["drive"])
    initial_mass = silo["fill_volume"] * powder.bulk_density_kg_m3
    if not math.isfinite(initial_mass):
        limit = sys.float_info.max / powder.bulk_density_kg_m3
        raise silo.error(
            "fill_volume",
            f"must be < {silo.in_unit_of('fill_volume', limit)} for its mass fill_volume·bulk_density "
            f"to be a finite number of kg, got {silo.shown('fill_volume')}",
        )
    particle_density = powder.bulk_density_kg_m3 / (1.0 - powder.porosity)
    if not air_v["density"] < particle_density:
        raise air_v.error(
            "density",
            f"must be < the particle density bulk_density/(1 − porosity) = "
            f"{air_v.in_unit_of('density', particle_density)} (Eq. 14 has the powder sink through the "
            f"air; a denser fluid floats it), got {air_v.shown('density')}",
        )
    omega = 2.0 * math.pi * drive.frequency_hz
    if not math.isfinite(omega * omega * drive.amplitude_m):
        raise drive_v.error(
            "frequency",
            f"must keep the peak acceleration (2π·f)²·A finite with A = {drive.amplitude_m:.6g} m, "
            f"got {drive_v.shown('frequency')}",
        )
    if hopper.volume_below_gap_m3 is None:
        _check_frustum(hopper_v, hopper)
    _check_resolutions(parsed["sensors"], initial_mass)
    _check_run_size(parsed["control"], parsed["simulation"])


def _check_frustum(v: SectionValues, hopper: HopperGeometry) -> None:
    """The default volume below the gap, the frustum at θ, must be a finite volume (tan θ not 0)."""
    big, small = 0.5 * hopper.diameter_m, 0.5 * hopper.outlet_width_m
    # V = π·(R − r)/(3·tan θ)·(R² + R·r + r²) is finite where tan θ > π·(R − r)·(...)/(3·max).
    cross_section = big * big + big * small + small * small
    tan_min = max(math.pi * (big - small) * cross_section / 3.0 / sys.float_info.max, sys.float_info.min)
    if not math.tan(hopper.half_angle_rad) > tan_min:
        raise v.error(
            "half_angle",
            f"must be > {v.in_unit_of('half_angle', math.atan(tan_min))} for the default volume below "
            f"the gap (the frustum between diameter and outlet_width, height (D − b_outlet)/(2·tan θ)) "
            f"to be finite; or give volume_below_gap. Got {v.shown('half_angle')}",
        )


def _check_resolutions(v: SectionValues, initial_mass_kg: float) -> None:
    """A quantisation step is 0 (none) or at least the float spacing of the readings it rounds."""
    level_floor = _EPS * max(1.0, v["level_noise"])
    if 0.0 < v["level_resolution"] < level_floor:
        raise v.error(
            "level_resolution",
            f"must be 0 (none) or >= {level_floor:.3g} (2.2e-16 of the larger of Ψ's full scale 1 and "
            f"level_noise: a finer step cannot change a reading), got {v.shown('level_resolution')}",
        )
    hopper_floor = _EPS * max(initial_mass_kg, v["hopper_mass_noise"] or 0.0)
    hopper_step = v["hopper_mass_resolution"] or 0.0
    if 0.0 < hopper_step < hopper_floor:
        raise v.error(
            "hopper_mass_resolution",
            f"must be 0 (none) or >= {v.in_unit_of('hopper_mass_resolution', hopper_floor)} (2.2e-16 of the "
            "larger of the fill's mass and hopper_mass_noise: a finer step cannot change a reading), "
            f"got {v.shown('hopper_mass_resolution')}",
        )
    mass_floor = _EPS * max(initial_mass_kg, v["mass_noise"])
    if 0.0 < v["mass_resolution"] < mass_floor:
        raise v.error(
            "mass_resolution",
            f"must be 0 (none) or >= {v.in_unit_of('mass_resolution', mass_floor)} (2.2e-16 of the larger "
            f"of the fill's mass and mass_noise: a finer step cannot change a reading), "
            f"got {v.shown('mass_resolution')}",
        )


def _check_level_mode(control: SectionValues, sensors: SectionValues) -> None:
    """Level mode needs a level measurement: the probe, or without it the point level switches.

    Without the probe it runs on the switches alone (stop when the highest is covered, start
    when the lowest is free), so the probe's thresholds psi_high and psi_low have no use there.
    """
    if control["mode"] != "level" or sensors["level_probe"]:
        return
    if not sensors["level_switches"]:
        raise control.error(
            "mode",
            '= "level" needs a level measurement: [sensors] level_probe = true, or level_switches to run '
            "on, got level_probe = false and no level_switches",
        )
    for key in ("psi_high", "psi_low"):
        if control.given(key):
            raise control.error(
                key,
                "must not be given with [sensors] level_probe = false: level mode then runs on the level "
                "switches (stops when the highest is covered, starts when the lowest is free), "
                f"got {key} = {control.shown(key)}",
            )


def _check_run_size(control: SectionValues, simulation: SectionValues) -> None:
    """Samples and pulse cycles over the shortest horizon a run of this file can have fit the budget."""
    until = simulation["until"]
    horizon = until if until is not None else budget.MIN_HORIZON_S
    over = (
        f"[simulation] until = {simulation.shown('until')}"
        if until is not None
        else f"{budget.MIN_HORIZON_S:.0f} s (the shortest default horizon)"
    )
    rows = budget.rows_needed(horizon, sample_interval_s=simulation["sample_interval"])
    if rows > budget.MAX_TRACE_ROWS:
        shortest = horizon / budget.MAX_TRACE_ROWS
        raise simulation.error(
            "sample_interval",
            f"must be >= {simulation.in_unit_of('sample_interval', shortest)} so that {over} takes at most "
            f"{budget.longest_rows_text()}, got {simulation.shown('sample_interval')}",
        )
    if control["mode"] == "schedule" and control["t_op"] is not None:
        period = control["t_op"] + control["t_idle"]
        shortest = budget.shortest_period_s(horizon)
        if period < shortest:
            raise control.error(
                "t_op",
                f"+ t_idle must be >= {control.in_unit_of('t_op', shortest)} so that {over} of pulses "
                f"({budget.ROWS_PER_CYCLE} trace rows a cycle) takes at most {budget.longest_rows_text()}, "
                f"got t_op = {control.shown('t_op')}, t_idle = {control.shown('t_idle')}",
            )
