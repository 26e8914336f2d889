"""The fitted keys: ``--fit KEY[=LOW:HIGH]``, the value a scenario uses, a scenario with new values."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from pulsectl import units
from pulsectl.analysis.calibration.errors import CalibrationError
from pulsectl.analysis.sweep import SweepError, parse_vary
from pulsectl.errors import ScenarioError, describe_value
from pulsectl.scenario.load import apply_overrides
from pulsectl.scenario.schema import NUMBER
from pulsectl.scenario.sections import SECTIONS
from pulsectl.scenario.settings import Scenario


@dataclass(frozen=True)
class FitKey:
    """One fitted key: its SI unit, and bounds in SI (None: unbounded)."""

    key: str
    unit: str
    low: float | None = None
    high: float | None = None


def parse_fit(texts: Sequence[str]) -> tuple[FitKey, ...]:
    """``--fit KEY[,KEY...]`` (repeatable), each optionally ``KEY=LOW:HIGH`` in the key's unit.

    Bounds are parsed as ``pulsectl sweep --vary KEY=LOW,HIGH`` parses values.

    >>> k = parse_fit(["powder.permeation_size=10um:100um,hopper.volume_below_gap"])
    >>> [(x.key, x.unit) for x in k], round(k[0].low * 1e6, 9), round(k[0].high * 1e6, 9), k[1].low
    ([('powder.permeation_size', 'm'), ('hopper.volume_below_gap', 'm^3')], 10.0, 100.0, None)
    """
    keys: list[FitKey] = []
    for text in texts:
        for item in (s.strip() for s in text.split(",")):
            if not item:
                raise CalibrationError(f"--fit has an empty key in {describe_value(text)}")
            key, sep, bounds = (s.strip() for s in item.partition("="))
            low = high = None
            try:
                if sep:
                    lo, colon, hi = (s.strip() for s in bounds.partition(":"))
                    if not colon or not lo or not hi:
                        raise CalibrationError(
                            f"--fit {key}: bounds must be LOW:HIGH in the key's unit, "
                            f"got {describe_value(bounds)}"
                        )
                    v = parse_vary(f"{key}={lo},{hi}")
                else:
                    v = None
                    _check_key(key)
            except SweepError as exc:
                raise CalibrationError(str(exc).replace("--vary", "--fit", 1)) from None
            except ScenarioError as exc:
                raise CalibrationError(str(exc).replace("--vary:", "--fit:", 1)) from None
            spec = SECTIONS[key.rpartition(".")[0]].keys[key.rpartition(".")[2]]
            if spec.kind not in units.DIMENSIONS and spec.kind != NUMBER:
                raise CalibrationError(
                    f"--fit {key}: only quantities and numbers can be fitted, it is a {spec.kind}"
                )
            unit = units.DIMENSIONS[spec.kind].si_unit if spec.kind in units.DIMENSIONS else ""
            if sep and v is not None:
                low, high = v.si
                if not (low is not None and high is not None and 0.0 < low < high):
                    raise CalibrationError(
                        f"--fit {key}: bounds must be 0 < LOW < HIGH, got {describe_value(bounds)}"
                    )
            keys.append(FitKey(key, unit, low, high))
    names = [k.key for k in keys]
    if not keys:
        raise CalibrationError("--fit needs at least one key, such as powder.permeation_size")
    if len(set(names)) != len(names):
        raise CalibrationError(f"--fit names a key twice: {', '.join(names)}")
    return tuple(keys)


def _check_key(key: str) -> None:
    """A key the schema knows, with its section (else the loader's one-line message)."""
    if not key.rpartition(".")[0]:
        raise CalibrationError(f"--fit {key}: give the section too, such as powder.permeation_size")
    apply_overrides({}, {key: None}, source="--fit")


def key_value(scenario: Scenario, key: str) -> float:
    """The SI value a scenario uses for ``key`` (its default or derived value where not written)."""
    derived: dict[str, Callable[[Scenario], float]] = {
        "hopper.volume_below_gap": lambda s: s.hopper.hopper_volume_m3,
        "hopper.gap_width": lambda s: s.hopper.gap_width_m,
        "hopper.outlet_width": lambda s: s.hopper.outlet_width_m,
        "hopper.diameter": lambda s: s.hopper.diameter_m,
        "hopper.half_angle": lambda s: s.hopper.half_angle_rad,
        "drive.amplitude": lambda s: s.drive.amplitude_m,
        "drive.frequency": lambda s: s.drive.frequency_hz,
        "silo.fill_volume": lambda s: s.fill_volume_m3,
        "control.psi_max": lambda s: s.control.psi_max,
    }
    if key in derived:
        return float(derived[key](scenario))
    section, _, name = key.rpartition(".")
    if section not in scenario.parsed:
        raise CalibrationError(f"--fit {key}: {scenario.source} was not built by the scenario loader")
    value = scenario.parsed[section][name]
    if value is None:
        raise CalibrationError(
            f"--fit {key}: {scenario.source} does not give it and it has no default value; "
            "write one to start from"
        )
    return float(value)


def written(fit: FitKey, si: float) -> Any:
    """An SI value as messages show it: ``"3.3e-05 m"``, or a bare number (12 digits)."""
    return f"{si:.12g} {fit.unit}" if fit.unit else float(f"{si:.12g}")


#: Keys that must move with a fitted key for a rule between them to keep holding, as
#: ``{fitted key: f(scenario, {key: SI value}) -> {other key: SI value, as Scenario.with_values takes}}``.
#: The hook for ``[powder] particle_density`` (ρ_b = ρ_p·(1 − ε)): fitting ρ_b or ε should move it
#: with them. Empty: which of the three follows is a modelling choice not made here.
COUPLED: dict[str, Callable[[Scenario, dict[str, float]], dict[str, Any]]] = {}


def with_values(
    scenario: Scenario, keys: Sequence[FitKey], values: Sequence[float], *, source: str
) -> Scenario:
    """The scenario with the keys set to ``values`` (SI), the loader's rules applied to them.

    The one place the fit changes a scenario: :meth:`Scenario.with_values` on the SI values,
    nothing written as text and parsed again.

    >>> from pulsectl.scenario.load import load_scenario
    >>> s = load_scenario("scenarios/rig_a_gap160.toml")
    >>> t = with_values(s, parse_fit(["powder.permeation_size"]), [4.1e-05], source="trial")
    >>> t.powder.permeation_size_m, key_value(t, "powder.permeation_size"), t.raw["powder"]["permeation_size"]
    (4.1e-05, 4.1e-05, '4.1e-05 m')
    """
    si = {k.key: float(v) for k, v in zip(keys, values, strict=True)}
    changes: dict[str, Any] = dict(si)
    for key in si:
        if key in COUPLED:
            changes.update(COUPLED[key](scenario, si))
    return scenario.with_values(changes, source=source)


__all__ = ["FitKey", "key_value", "parse_fit", "with_values", "written"]
