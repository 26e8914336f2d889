"""Comparing an answer with the one recorded in ``tests/golden/``, to round-off.

``tests/`` is on pytest's ``pythonpath`` (pyproject), so test modules import this as
``from golden_compare import differences``. The tolerances are those of :mod:`tolerances`:

- every number: :data:`tolerances.ROUNDOFF` (1e-9 relative), and 1e-9 absolute for quantities
  that are zero in exact arithmetic and round-off in floating point (a Ψ of an empty volume);
- a fitted value, recorded as ``{"value": v, "std_error": se}``: v within
  :data:`~tolerances.FIT_SE_FRACTION` of se, se within that fraction of itself; the fit's
  ``rms_residual_*`` beside them within that fraction of its own standard error, 1/sqrt(2·(n − p))
  relative for n points and p fitted values (the spread of a residual standard deviation);
- ``mass_balance_error_kg``, round-off by definition: within 1e-9 of the run's ``initial_mass_kg``;
- a key a test names in ``tolerances=`` (an optimizer's unrounded iterate: its own stopping tolerance).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

from tolerances import FIT_SE_FRACTION, ROUNDOFF

GOLDEN = Path(__file__).resolve().parent / "golden"
RTOL = ROUNDOFF.rtol
# Absolute 1e-9 for quantities that are zero in exact arithmetic and round-off in floating point
# (a Ψ of an empty volume: Ψ is of order one, 1e-9 is ~1e7 ULP of it).
ATOL = 1e-9

#: (rtol, atol) for a key, or None: not compared (the reason is the caller's to give).
KeyTolerance = tuple[float, float] | None


def _is_fitted(value) -> bool:
    return isinstance(value, dict) and {"value", "std_error"} <= value.keys()


def _fit_tolerances(recorded: dict) -> dict[str, tuple[float, float]]:
    """Tolerances of the keys of a dict that records fitted values (see the module docstring)."""
    fitted = {k: v for k, v in recorded.items() if _is_fitted(v)}
    if not fitted:
        return {}
    out = {}
    for key, fit in fitted.items():
        if isinstance(fit["std_error"], int | float):
            out[f"{key}.value"] = (0.0, FIT_SE_FRACTION * abs(fit["std_error"]))
            out[f"{key}.std_error"] = (FIT_SE_FRACTION, 0.0)
    n_points = recorded.get("n_points")
    if isinstance(n_points, int) and n_points > len(fitted):
        spread = 1.0 / math.sqrt(2.0 * (n_points - len(fitted)))
        out |= {k: (FIT_SE_FRACTION * spread, 0.0) for k in recorded if k.startswith("rms_residual")}
    return out


def differences(
    recorded,
    now,
    where: str = "",
    *,
    rtol: float = RTOL,
    atol: float = ATOL,
    tolerances: Mapping[str, KeyTolerance] | None = None,
) -> list[str]:
    """Where ``now`` departs from ``recorded``: a vanished key, another type or another value.

    ``tolerances`` maps the end of a key's path (``"optimum_unrounded.t_op_s"``) to its own
    (rtol, atol), or to None where the key is not compared.
    """
    tolerances = dict(tolerances or {})
    for suffix, tol in tolerances.items():
        if where.endswith(suffix) and (len(where) == len(suffix) or where[-len(suffix) - 1] in ".]"):
            if tol is None:
                return []
            rtol, atol = tol
    if isinstance(recorded, dict):
        if not isinstance(now, dict):
            return [f"{where}: was an object, is {now!r}"]
        own = _fit_tolerances(recorded)
        initial = recorded.get("initial_mass_kg")
        if "mass_balance_error_kg" in recorded and isinstance(initial, int | float):
            own["mass_balance_error_kg"] = (0.0, ROUNDOFF.rtol * abs(initial))
        inner = tolerances | {f"{where}.{key}": tol for key, tol in own.items()}
        out = []
        for key, value in recorded.items():
            if key not in now:
                out.append(f"{where}.{key}: vanished")
            else:
                out += differences(value, now[key], f"{where}.{key}", rtol=rtol, atol=atol, tolerances=inner)
        return out
    if isinstance(recorded, list):
        if not isinstance(now, list) or len(now) != len(recorded):
            return [f"{where}: was a list of {len(recorded)}, is {now!r:.80}"]
        pairs = enumerate(zip(recorded, now, strict=True))
        return [
            d
            for i, (a, b) in pairs
            for d in differences(a, b, f"{where}[{i}]", rtol=rtol, atol=atol, tolerances=tolerances)
        ]
    if isinstance(recorded, bool) or recorded is None or isinstance(recorded, str):
        return [] if now == recorded else [f"{where}: was {recorded!r}, is {now!r}"]
    if isinstance(recorded, int | float):
        if isinstance(now, bool) or not isinstance(now, int | float):
            return [f"{where}: was {recorded!r}, is {now!r}"]
        if math.isclose(now, recorded, rel_tol=rtol, abs_tol=atol):
            return []
        return [f"{where}: was {recorded!r}, is {now!r}"]
    return [f"{where}: cannot compare {recorded!r}"]
