"""Named tolerances for the tests' float comparisons, each argued from an error analysis.

A tolerance must hold on every machine: another CPU (AVX2 or AVX-512 code paths in numpy's
ufuncs), another BLAS, the newest numpy/scipy. None may come from the digits this machine
happened to print. Rules for every test (new ones included):

1. Compare numbers, never their text: parse JSON/TOML/CSV and compare the values;
   where generated prose must be compared, :func:`assert_text_close` compares the words
   exactly and the numbers in it to their printed digits.
2. Take the tolerance from what made the number:

   - :data:`ROUNDOFF`: a closed form or the plant's event arithmetic, computed again by
     equivalent code, or recorded on another machine (the answers in ``tests/golden``).
   - :func:`near_pole`: a formula whose condition number is large (a pole, a cancellation):
     round-off of the inputs times the condition number.
   - :func:`fitted`: a least-squares value and its standard error: a small fraction of it.
   - exact (``==``, ``rtol=0``): only where the value is exact by construction (a value copied
     through, a count, a decoded integer signal, a number a DBC scale makes exact).
   - a paper's printed digits: half a unit of the last digit printed, as ``atol=0.5e-4``.

``tests/`` is on pytest's ``pythonpath``, so a test module imports ``from tolerances import ...``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np
from numpy.testing import assert_allclose

#: Spacing of doubles at 1.0.
EPS = float(np.finfo(float).eps)

#: How many units in the last place one evaluation of a closed form may move between machines:
#: numpy's SIMD exp/log/pow/trig promise at most 4 ULP (and differ between AVX2 and AVX-512);
#: a formula of a few such calls and a few correctly rounded operations stays within 16.
ULPS_PER_EVALUATION = 16


@dataclass(frozen=True)
class Tolerance:
    """rtol and atol as :func:`numpy.testing.assert_allclose` takes them, with the reason for their size."""

    rtol: float
    atol: float
    why: str


#: A closed form or the plant, recomputed or recorded elsewhere: 1e-9 relative. A run chains up to
#: ~1e4 events and root finds (brentq to xtol 1e-12 s); 1e4 operations of a few ULP each, with
#: condition numbers up to ~1e2, stay near 1e-10; 1e-9 leaves a factor ten, and still sees any
#: change of a formula (a different equation moves the answer by far more than 1e-9).
ROUNDOFF = Tolerance(
    rtol=1e-9,
    atol=0.0,
    why="round-off of a closed form or of the plant's event arithmetic (1e-9 relative)",
)

#: A fitted value may move by this fraction of its standard error, and the standard error by this
#: fraction of itself. scipy's least_squares stops at xtol = ftol = 1e-8 and differences its
#: Jacobian to sqrt(eps) ~ 1.5e-8, so values and errors move by ~1e-8 relative between machines
#: (seen: 1e-8 on a standard error); a thousandth of a standard error is nothing statistically and
#: still far above that noise.
FIT_SE_FRACTION = 1e-3


def near_pole(condition_number: float, *, ulps: float = ULPS_PER_EVALUATION) -> Tolerance:
    """Relative tolerance of an expression of condition number κ: ``ulps · eps · κ``.

    κ = |d ln f / d ln x| of the expression at its input: the relative error the inputs'
    round-off (``ulps`` of them) becomes in the result.
    """
    kappa = max(1.0, float(condition_number))
    return Tolerance(
        rtol=ulps * EPS * kappa,
        atol=0.0,
        why=f"{ulps:g} ULP of the inputs times the condition number {kappa:.3g}",
    )


def fitted(std_error: float, *, fraction: float = FIT_SE_FRACTION) -> Tolerance:
    """Absolute tolerance of a fitted value: ``fraction`` of its standard error."""
    return Tolerance(
        rtol=0.0,
        atol=fraction * abs(float(std_error)),
        why=f"{fraction:g} of the fit's standard error {float(std_error):.3g}",
    )


def assert_close(actual, desired, tolerance: Tolerance, err_msg: str = "") -> None:
    """:func:`numpy.testing.assert_allclose` with a named tolerance; a failure says which and why."""
    note = f"tolerance rtol={tolerance.rtol:.3g}, atol={tolerance.atol:.3g}: {tolerance.why}"
    assert_allclose(
        actual, desired, rtol=tolerance.rtol, atol=tolerance.atol, err_msg=f"{err_msg} ({note})".strip()
    )


#: A number as it is printed: sign, digits, a decimal point, an exponent; not a digit inside a name
#: ("rig_a_gap160") nor after a hyphen that follows a letter ("pytest-0", "x-0"); "20-30" is two.
NUMBER = re.compile(r"(?<![\w.])(?<![A-Za-z_]-)[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?(?!\w)")


def printed_resolution(text: str) -> float:
    """One unit in the last digit printed: 0.01 for ``"3.14"``, 1e-7 for ``"2.5e-05"`` ... ``"1e-07"``."""
    mantissa, _, exponent = text.lower().lstrip("+-").partition("e")
    decimals = len(mantissa.split(".")[1]) if "." in mantissa else 0
    return 10.0 ** (int(exponent or 0) - decimals)


def text_differences(actual: str, desired: str, tolerance: Tolerance = ROUNDOFF) -> list[str]:
    """Where two texts differ other than in the last printed digit of a number (or within ``tolerance``).

    The words between numbers must match exactly and the number of numbers too; two printings of
    one value may differ by one unit in their last digit (each rounds a value that moved by round-off).
    """
    words_a, words_d = NUMBER.split(actual), NUMBER.split(desired)
    if words_a != words_d:
        for line_a, line_d in zip(actual.splitlines(), desired.splitlines(), strict=False):
            if NUMBER.split(line_a) != NUMBER.split(line_d):
                return [f"the words differ: {line_a!r} against {line_d!r}"]
        return ["the words differ (another number of lines or of numbers)"]
    out = []
    for a, d in zip(NUMBER.findall(actual), NUMBER.findall(desired), strict=True):
        x, y = float(a), float(d)
        allowed = max(printed_resolution(a), printed_resolution(d)) + tolerance.rtol * abs(y) + tolerance.atol
        if not abs(x - y) <= allowed * (1.0 + 1e-12):  # the resolution itself is a rounded power of ten
            out.append(f"{a} against {d} (allowed {allowed:.3g})")
    return out


def assert_text_close(actual: str, desired: str, tolerance: Tolerance = ROUNDOFF) -> None:
    """Two generated texts: the same words, and numbers to their printed digits (:func:`text_differences`)."""
    found = text_differences(actual, desired, tolerance)
    assert not found, "\n".join(found[:20])


def negative_zeros(value, where: str = "") -> list[str]:
    """Where a parsed JSON value holds -0.0 (a number that would print as "-0.0")."""
    if isinstance(value, dict):
        return [w for k, v in value.items() for w in negative_zeros(v, f"{where}.{k}")]
    if isinstance(value, list):
        return [w for i, v in enumerate(value) for w in negative_zeros(v, f"{where}[{i}]")]
    if isinstance(value, float) and value == 0.0 and math.copysign(1.0, value) < 0:
        return [where]
    return []


def assert_printed(text: str, template: str, *values: float, tolerance: Tolerance = ROUNDOFF) -> None:
    """``template`` (a format string such as ``"t_op {:.1f} s"``) occurs in ``text`` with numbers
    that are ``values`` to their printed digits: one unit of the last digit, plus ``tolerance``.

    For a number the test computes by hand and the code prints: the two may round a value that
    differs in its last bits to neighbouring digits, which an ``f"..." in text`` compare would fail.
    """
    parts = re.split(r"\{[^}]*\}", template)
    assert len(parts) == len(values) + 1, (template, values)
    pattern = "(" + NUMBER.pattern + ")"
    regex = re.compile(pattern.join(re.escape(p) for p in parts))
    expected = template.format(*values)
    found = []
    for match in regex.finditer(text):
        printed = match.groups()
        if all(_as_printed(p, v, tolerance) for p, v in zip(printed, values, strict=True)):
            return
        found.append(match.group(0))
    seen = found or "no such phrase"
    raise AssertionError(f"{expected!r} not in the text (to its printed digits); found {seen}")


def _as_printed(printed: str, value: float, tolerance: Tolerance) -> bool:
    """``printed`` is ``value`` to one unit of its last digit, plus ``tolerance``."""
    allowed = printed_resolution(printed) + tolerance.rtol * abs(value) + tolerance.atol
    return abs(float(printed) - value) <= allowed * (1.0 + 1e-12)  # the resolution is a rounded power of ten
