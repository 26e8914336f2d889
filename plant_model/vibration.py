"""Vibration: the unbalanced-motor drive, v_peak, and how b_min falls with it (docs/model.md §6.4)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant_model.errors import ModelError

if TYPE_CHECKING:  # a measured table is interpolated by scipy, imported where one is met
    from scipy.interpolate import PchipInterpolator

__all__ = [
    "CALIBRATION_PEAK_VELOCITY_M_S",
    "CALIBRATION_TOLERANCE",
    "Drive",
    "Extrapolation",
    "VibrationCurve",
    "peak_velocity",
    "unbalance_amplitude",
]


#: Where the default curve was set: rig A's bridging threshold at 25 Hz × 1 mm, v_peak = 2π·f·A, m/s.
CALIBRATION_PEAK_VELOCITY_M_S = 2.0 * math.pi * 25.0 * 1e-3
#: v_peak within this share of the calibration point is at it (a drive setting read to ~3 digits).
CALIBRATION_TOLERANCE = 0.005


@dataclass(frozen=True)
class Extrapolation:
    """How far a b_min under vibration rests on the curve's shape (:meth:`VibrationCurve.extrapolation`).

    ``b_min_wedge_m`` maps each curve shape through the same two points (v_peak 0 and the
    calibration point) to its wedge b_min at ``peak_velocity_m_s``, in m; empty for a table.
    """

    peak_velocity_m_s: float
    calibrated_at_m_s: tuple[float, float]  # the v_peak range the curve was set on (a point: twice)
    extrapolated: bool
    b_min_wedge_m: dict[str, float]

    @property
    def spread_m(self) -> tuple[float, float] | None:
        """The lowest and highest wedge b_min over the shapes, m; None for a table."""
        if not self.b_min_wedge_m:
            return None
        values = self.b_min_wedge_m.values()
        return (min(values), max(values))

    def to_dict(self) -> dict[str, object]:
        spread = self.spread_m
        lo, hi = self.calibrated_at_m_s
        return {
            "extrapolated": self.extrapolated,
            "peak_velocity_m_s": self.peak_velocity_m_s,
            "calibrated_from_peak_velocity_m_s": lo,
            "calibrated_to_peak_velocity_m_s": hi,
            "gap_b_min_by_shape_m": dict(self.b_min_wedge_m),
            "gap_b_min_spread_m": None if spread is None else list(spread),
            "outlet_b_min_spread_m": None if spread is None else [2.0 * spread[0], 2.0 * spread[1]],
            "acts_through": "peak_velocity_m_s",
        }


@dataclass(frozen=True)
class VibrationCurve:
    """How b_min falls with the peak vibration velocity v_peak (docs/model.md §6.4, Fig. 4).

    Either the default exponential curve, which scales σ0 and so both wedge and
    cone alike::

        b_min(v_peak) = b_min,rest · [k_inf + (1 − k_inf)·exp(−v_peak / v_c)]

    or, where ``table_peak_velocity_m_s`` and ``table_wedge_b_min_m`` are given, a
    measured table of (v_peak, wedge b_min) interpolated monotonically (PCHIP),
    held at its end values outside the table; the cone takes twice the wedge.

    Parameters
    ----------
    k_inf : float
        Share of b_min left at very strong vibration, in [0, 1].
    v_c : float
        Characteristic peak velocity of the decay, in m/s; > 0.
    table_peak_velocity_m_s, table_wedge_b_min_m : tuple of float, optional
        The measured table: v_peak strictly increasing (>= 0) and wedge b_min
        (> 0, non-increasing, in m).
    calibrated_at_peak_velocity_m_s : float
        The v_peak at which k_inf and v_c were set, in m/s; > 0. The default curve was set on
        rig A's bridging threshold at 25 Hz × 1 mm (2π·25·0.001 m/s); away from it b_min is an
        extrapolation (:meth:`extrapolation`). A table ignores it (its points are its own).

    Notes
    -----
    The drive's frequency f and amplitude A act on b_min only through v_peak = 2π·f·A: two
    settings at one v_peak (25 Hz × 1 mm, 2.5 g, and 50 Hz × 0.5 mm, 5 g) give one b_min.
    """

    k_inf: float = 0.06
    v_c: float = 0.05
    table_peak_velocity_m_s: tuple[float, ...] | None = None
    table_wedge_b_min_m: tuple[float, ...] | None = None
    calibrated_at_peak_velocity_m_s: float = CALIBRATION_PEAK_VELOCITY_M_S
    _interp: PchipInterpolator | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not 0.0 <= self.k_inf <= 1.0:
            raise ModelError(f"k_inf must be in [0, 1], got {self.k_inf!r}")
        if not self.v_c > 0.0:
            raise ModelError(f"v_c must be > 0, got {self.v_c!r}")
        if not (
            math.isfinite(self.calibrated_at_peak_velocity_m_s) and self.calibrated_at_peak_velocity_m_s > 0
        ):
            raise ModelError(
                f"calibrated_at_peak_velocity_m_s must be > 0, got {self.calibrated_at_peak_velocity_m_s!r}"
            )
        xs, ys = self.table_peak_velocity_m_s, self.table_wedge_b_min_m
        if (xs is None) != (ys is None):
            raise ModelError("a b_min table needs both its peak velocities and its widths")
        if xs is None:
            return
        x = np.asarray(xs, dtype=float)
        y = np.asarray(ys, dtype=float)
        if x.ndim != 1 or x.shape != y.shape or x.size < 2:
            raise ModelError(
                f"a b_min table needs two equally long lists of >= 2 points, got {x.size} and {y.size}"
            )
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise ModelError(f"a b_min table must hold finite numbers, got {list(xs)} and {list(ys)}")
        if np.any(x < 0.0) or np.any(np.diff(x) <= 0.0):
            raise ModelError(f"table peak velocities must be >= 0 and strictly increasing, got {list(xs)}")
        if np.any(y <= 0.0) or np.any(np.diff(y) > 0.0):
            raise ModelError(f"table b_min values must be > 0 and non-increasing, got {list(ys)}")
        from scipy.interpolate import PchipInterpolator

        object.__setattr__(self, "_interp", PchipInterpolator(x, y, extrapolate=False))

    @property
    def is_table(self) -> bool:
        """True where the curve is a measured table."""
        return self._interp is not None

    def b_min(
        self, peak_velocity_m_s: ArrayLike, *, shape: ArrayLike, b_min_rest_wedge_m: ArrayLike
    ) -> NDArray[np.float64]:
        """b_min of a wedge (m = 0) or cone (m = 1) at the peak vibration velocity, in m.

        ``b_min_rest_wedge_m`` is Eq. 6's wedge width at rest; a table ignores it.

        Examples
        --------
        >>> curve = VibrationCurve()
        >>> round(float(curve.b_min(0.15, shape=0, b_min_rest_wedge_m=0.452)), 4)
        0.0483
        """
        v = np.asarray(peak_velocity_m_s, dtype=float)
        if np.any(v < 0.0):
            raise ModelError(f"peak velocity must be >= 0, got {float(np.min(v))!r}")
        m = np.asarray(shape, dtype=float)
        if self._interp is None:
            factor = self.k_inf + (1.0 - self.k_inf) * np.exp(-v / self.v_c)
            wedge = np.asarray(b_min_rest_wedge_m, dtype=float) * factor
        else:
            x = self._interp.x
            wedge = self._interp(np.clip(v, x[0], x[-1]))
        return np.asarray((m + 1.0) * wedge, dtype=float)

    def extrapolation(self, peak_velocity_m_s: float, *, b_min_rest_wedge_m: float) -> Extrapolation:
        """Whether b_min at ``peak_velocity_m_s`` is away from where the curve was set, and its spread.

        The exponential curve is set by two parameters on one point; other shapes through the same
        two points (b_min,rest at v_peak 0 and the curve's own value at the calibration point) give
        other widths elsewhere. Three: the scenario's own, an exponential that decays to 0,
        exp(−v/v_1), and a hyperbola, 1/(1 + v/v_2), each scaled to pass through both points.
        "Away" is more than :data:`CALIBRATION_TOLERANCE` off the calibration point; a table is
        extrapolated outside its v_peak range only (PCHIP within, held end values outside) and has
        no spread.

        Examples
        --------
        At 0.10 m/s the default curve (set at 0.157 m/s) gives the gap 84.5 mm, the others 67-105 mm:

        >>> x = VibrationCurve().extrapolation(0.10, b_min_rest_wedge_m=0.4514)
        >>> x.extrapolated, [round(b * 1e3) for b in x.spread_m]
        (True, [67, 105])
        """
        v = float(peak_velocity_m_s)
        if self._interp is not None:
            lo, hi = float(self._interp.x[0]), float(self._interp.x[-1])
            outside = v < lo * (1.0 - CALIBRATION_TOLERANCE) or v > hi * (1.0 + CALIBRATION_TOLERANCE)
            return Extrapolation(v, (lo, hi), outside, {})
        v_cal = self.calibrated_at_peak_velocity_m_s
        away = abs(v / v_cal - 1.0) > CALIBRATION_TOLERANCE
        f_cal = self.k_inf + (1.0 - self.k_inf) * math.exp(-v_cal / self.v_c)
        own = self.k_inf + (1.0 - self.k_inf) * math.exp(-v / self.v_c)
        shapes = {"scenario_curve": own}
        if 0.0 < f_cal < 1.0:
            shapes["exponential_to_zero"] = math.exp(-v / v_cal * math.log(1.0 / f_cal))
            shapes["hyperbolic"] = 1.0 / (1.0 + v / v_cal * (1.0 / f_cal - 1.0))
        return Extrapolation(
            v, (v_cal, v_cal), away, {name: b_min_rest_wedge_m * f for name, f in shapes.items()}
        )


def peak_velocity(frequency_hz: ArrayLike, amplitude_m: ArrayLike) -> NDArray[np.float64]:
    """Peak vibration velocity v_peak = 2π·f·A of a harmonic oscillation (docs/model.md §6.4).

    Examples
    --------
    >>> round(float(peak_velocity(25.0, 1e-3)), 4)
    0.1571
    """
    return np.asarray(
        2.0 * np.pi * np.asarray(frequency_hz, dtype=float) * np.asarray(amplitude_m), dtype=float
    )


def unbalance_amplitude(static_moment_kg_m: ArrayLike, vibrating_mass_kg: ArrayLike) -> NDArray[np.float64]:
    """Single amplitude A = M_stat / m_vib of an unbalanced motor above resonance (docs/model.md §6.4)."""
    return np.asarray(
        np.asarray(static_moment_kg_m, dtype=float) / np.asarray(vibrating_mass_kg), dtype=float
    )


@dataclass(frozen=True)
class Drive:
    """The unbalanced motor on its frequency drive (VFD).

    Parameters
    ----------
    frequency_hz : float
        Commanded running frequency f, in Hz; > 0.
    amplitude_m : float
        Single vibration amplitude A, in m; > 0 (see :func:`unbalance_amplitude`).
    ramp_up_s, ramp_down_s : float
        Time of the VFD to ramp from 0 to ``frequency_hz`` and back, in s; >= 0
        (0 switches at once). The ramp rate is frequency_hz / ramp time.
    """

    frequency_hz: float
    amplitude_m: float
    ramp_up_s: float = 0.0
    ramp_down_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("frequency_hz", "amplitude_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ModelError(f"{name} must be a finite number > 0, got {value!r}")
        for name in ("ramp_up_s", "ramp_down_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ModelError(f"{name} must be a finite number >= 0, got {value!r}")

    @property
    def peak_velocity_m_s(self) -> float:
        """v_peak at the commanded frequency, 2π·f·A."""
        return float(peak_velocity(self.frequency_hz, self.amplitude_m))
