"""The shared tolerances of tests/tolerances.py can fail, and fail where they should."""

from __future__ import annotations

import math

import pytest
from tolerances import (
    EPS,
    NUMBER,
    ROUNDOFF,
    assert_close,
    assert_printed,
    assert_text_close,
    fitted,
    near_pole,
    negative_zeros,
    printed_resolution,
    text_differences,
)


def test_near_pole_scales_with_the_condition_number_and_names_it():
    tol = near_pole(2.6e6)
    assert tol.rtol == pytest.approx(16 * EPS * 2.6e6)
    assert "2.6e+06" in tol.why
    assert near_pole(0.1).rtol == 16 * EPS  # a well-conditioned expression: its own round-off only
    with pytest.raises(AssertionError, match="condition number"):
        assert_close(1.0 + 1e-8, 1.0, tol)  # 1e-8 is beyond 16 ULP · 2.6e6 = 9e-9
    assert_close(1.0 + 5e-9, 1.0, tol)


def test_fitted_is_a_fraction_of_the_standard_error():
    assert_close(30.0 + 0.9e-4, 30.0, fitted(0.1))
    with pytest.raises(AssertionError, match="standard error"):
        assert_close(30.0 + 1.1e-4, 30.0, fitted(0.1))


def test_roundoff_sees_a_change_of_formula_but_not_of_last_digits():
    assert_close(math.fsum([0.1] * 10), 1.0, ROUNDOFF)
    with pytest.raises(AssertionError, match="round-off"):
        assert_close(1.0 + 1e-8, 1.0, ROUNDOFF)


@pytest.mark.parametrize(
    ("text", "resolution"),
    [("3.14", 0.01), ("2", 1.0), ("2.5e-05", 1e-6), ("8.88403003425e-05", 1e-16), ("-0.0", 0.1), (".5", 0.1)],
)
def test_printed_resolution_is_one_unit_of_the_last_digit(text, resolution):
    assert printed_resolution(text) == pytest.approx(resolution, rel=1e-12)


def test_text_compare_allows_a_last_digit_and_nothing_else():
    assert text_differences("x = 8.88403003426e-05 m", "x = 8.88403003425e-05 m") == []
    assert text_differences("t_op 19.6 s, Eq. 12", "t_op 19.7 s, Eq. 12") == []
    assert text_differences("t_op 19.8 s", "t_op 19.6 s") == ["19.8 against 19.6 (allowed 0.1)"]
    assert text_differences("t_op 19.6 s", "t_idle 19.6 s")[0].startswith("the words differ")
    assert text_differences("a 1 b", "a 1 b 2") != []
    with pytest.raises(AssertionError, match="against"):
        assert_text_close("0.5 kg", "0.7 kg")


def test_numbers_are_not_taken_from_names_or_paths():
    found = NUMBER.findall("rig_a_gap160 at base/pytest-0/x-0 dir: -0.0 kg, 1e-05 m, Eq. 12, 20-30 s")
    assert found == ["-0.0", "1e-05", "12", "20", "30"]


def test_negative_zeros_finds_them_in_nested_json():
    assert negative_zeros({"a": [0.0, {"b": -0.0}], "c": -1.0, "d": 0}) == [".a[1].b"]


def test_assert_printed_takes_a_neighbouring_last_digit_and_nothing_more():
    text = "| t_op | 19.6 s | frustum (0.0444 m³) and 1.35 |"
    assert_printed(text, "frustum ({:.4f} m³)", 0.04445)  # printed 0.0444 or 0.0445: both fine
    assert_printed(text, "| t_op | {:.1f} s |", 19.649)
    with pytest.raises(AssertionError, match="found"):
        assert_printed(text, "| t_op | {:.1f} s |", 19.8)
    with pytest.raises(AssertionError, match="no such phrase"):
        assert_printed(text, "| t_idle | {:.1f} s |", 19.6)
