"""The flows of both bottlenecks as functions of the drive frequency, and their integrals over a ramp.

The discrete-event plant needs, at any drive frequency f, the gap flow ṁ_I(f)
(Eq. 27 at b_min,wedge(v_peak(f))) and the outlet flow ṁ_II(f) (Eq. 28), the
frequencies at which the gap and the outlet open, and the exact mass that
passes while the frequency ramps linearly.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant_model.bottleneck import bottleneck_flow
from plant_model.bridge import CONE, WEDGE, powder_minimum_outlet_width
from plant_model.hopper import HopperGeometry
from plant_model.materials import AIR, Fluid, Powder
from plant_model.vibration import VibrationCurve

#: Gauss-Legendre nodes and weights on [-1, 1] for the ramp integrals. The
#: integrands are analytic between the opening frequencies, where the
#: integration is split, so 20 nodes give them to round-off.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(20)


def brentq(f: Callable[[float], float], a: float, b: float, **options: float) -> float:
    """scipy's :func:`~scipy.optimize.brentq`, imported on its first call, so that importing the
    plant (``pulsectl design`` does, through the scenario's adapters) imports no scipy."""
    from scipy.optimize import brentq as scipy_brentq

    return scipy_brentq(f, a, b, **options)


class FlowModel:
    """ṁ_I(f) and ṁ_II(f) of one hopper, powder and drive amplitude.

    Parameters
    ----------
    hopper, powder, air, vibration
        As in :func:`plant_model.design.design_hopper`.
    amplitude_m : float
        Vibration amplitude A; v_peak = 2π·f·A.
    nominal_frequency_hz : float
        The drive's running frequency; with ``outlet_follows_vibration=False``
        the outlet discharges ṁ_II at this frequency whatever the present
        vibration (what Eq. 34 assumes).
    outlet_follows_vibration : bool
        True: ṁ_II follows the present v_peak and is 0 while b_outlet <=
        b_min,cone (the ``bridges_below_b_min`` behaviour).
    """

    def __init__(
        self,
        hopper: HopperGeometry,
        powder: Powder,
        *,
        amplitude_m: float,
        nominal_frequency_hz: float,
        air: Fluid = AIR,
        vibration: VibrationCurve | None = None,
        outlet_follows_vibration: bool = False,
    ) -> None:
        self.hopper = hopper
        self.powder = powder
        self.air = air
        self.vibration = vibration or VibrationCurve()
        self.amplitude_m = float(amplitude_m)
        self.nominal_frequency_hz = float(nominal_frequency_hz)
        self.outlet_follows_vibration = bool(outlet_follows_vibration)
        self.b_min_rest_wedge_m = float(
            powder_minimum_outlet_width(WEDGE, half_angle_rad=hopper.half_angle_rad, powder=powder)
        )
        self.capacity_kg = powder.bulk_density_kg_m3 * hopper.hopper_volume_m3
        self._gap_area = hopper.gap_area_m2
        self._outlet_area = hopper.outlet_area_m2
        self._nominal_outlet = float(self._outlet_flow_vibrated(self.nominal_frequency_hz))
        self._cache: dict[float, tuple[float, float]] = {}
        self._tables: dict[str, Any] = {}
        self.gap_open_hz = self._opening_frequency(hopper.gap_width_m, WEDGE)
        #: The gap passes powder with the drive off (b_gap > b_min,wedge at v_peak = 0): it never bridges.
        self.gap_flows_at_rest = hopper.gap_width_m > float(
            self.vibration.b_min(0.0, shape=WEDGE, b_min_rest_wedge_m=self.b_min_rest_wedge_m)
        )
        self.outlet_open_hz = (
            self._opening_frequency(hopper.outlet_width_m, CONE)
            if self.outlet_follows_vibration
            else -math.inf
        )
        self._balance: dict[float, float] = {}
        # The running frequency and rest, exact and memoised: constant phases use them.
        for f in (0.0, self.nominal_frequency_hz):
            self._cache[f] = (float(self.gap_flow(f)), float(self.outlet_flow(f)))

    # -- flows at a frequency -------------------------------------------------

    def _mass_flow(
        self, width: float, shape: int, area: float, frequency_hz: ArrayLike
    ) -> NDArray[np.float64]:
        """ṁ of one bottleneck at the drive frequency (:func:`plant_model.bottleneck.bottleneck_flow`)."""
        f = np.asarray(frequency_hz, dtype=float)
        b_min = self.vibration.b_min(
            2.0 * np.pi * np.maximum(f, 0.0) * self.amplitude_m,
            shape=shape,
            b_min_rest_wedge_m=self.b_min_rest_wedge_m,
        )
        flow = bottleneck_flow(
            width,
            b_min,
            shape=shape,
            area_m2=area,
            half_angle_rad=self.hopper.half_angle_rad,
            powder=self.powder,
            air=self.air,
        )
        return flow.mass_flow_kg_s

    def gap_flow(self, frequency_hz: ArrayLike) -> NDArray[np.float64]:
        """ṁ_I, Eq. 27, at the drive frequency, in kg/s (0 where the gap bridges)."""
        return self._mass_flow(self.hopper.gap_width_m, WEDGE, self._gap_area, frequency_hz)

    def _outlet_flow_vibrated(self, frequency_hz: ArrayLike) -> NDArray[np.float64]:
        return self._mass_flow(self.hopper.outlet_width_m, CONE, self._outlet_area, frequency_hz)

    def outlet_flow(self, frequency_hz: ArrayLike) -> NDArray[np.float64]:
        """ṁ_II, Eq. 28, in kg/s: at the present frequency, or at the nominal one (see class)."""
        if self.outlet_follows_vibration:
            return self._outlet_flow_vibrated(frequency_hz)
        return np.full(np.shape(frequency_hz), self._nominal_outlet)

    def flows_at(self, frequency_hz: float) -> tuple[float, float]:
        """(ṁ_I, ṁ_II) at one frequency, memoised: constant-frequency phases reuse them."""
        key = float(frequency_hz)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        # A frequency on a ramp: from the tables (within 1e-12 of ṁ at the top). Memoised too: a
        # repeated schedule meets the same ramp frequencies in every cycle.
        hit = (self._from_table("gap", key), self._from_table("outlet", key))
        if len(self._cache) < 65536:
            self._cache[key] = hit
        return hit

    def _from_table(self, which: str, f: float) -> float:
        if which == "outlet" and not self.outlet_follows_vibration:
            return self._nominal_outlet
        table = self._flow_table(which)
        if table is not None and table[1] < f <= table[2]:
            series, lo, top = table
            # The series may dip below 0 by round-off just above the opening; a flow is >= 0.
            return max(float(series(math.sqrt((f - lo) / (top - lo)))), 0.0)
        flow = self.gap_flow if which == "gap" else self._outlet_flow_vibrated
        return float(flow(f))

    def _flow_table(self, which: str):
        """ṁ(f) on (f_open, 1.2·nominal] as a Chebyshev series in u, f = f_open + span·u² (or None)."""
        key = f"flow_{which}"
        if key in self._tables:
            return self._tables[key]
        flow = self.gap_flow if which == "gap" else self._outlet_flow_vibrated
        f_open = self.gap_open_hz if which == "gap" else self.outlet_open_hz
        top = 1.2 * self.nominal_frequency_hz
        table = None
        if math.isfinite(f_open) and f_open < top:
            lo = max(f_open, 0.0)
            series = np.polynomial.Chebyshev.interpolate(
                lambda u: flow(lo + (top - lo) * u * u), 64, domain=[0.0, 1.0]
            )
            probes = lo + (top - lo) * np.array([0.013, 0.1, 0.37, 0.61, 0.83, 0.97]) ** 2
            exact = flow(probes)
            approx = series(np.sqrt((probes - lo) / (top - lo)))
            if np.max(np.abs(approx - exact)) <= 1e-12 * float(flow(top)):
                table = (series, lo, top)
        self._tables[key] = table
        return table

    # -- opening frequencies ----------------------------------------------------

    def _opening_frequency(self, width: float, shape: int) -> float:
        """Lowest frequency above which b_min(v_peak) < width: 0 if open at rest, +inf if never."""

        def b_min_at(f: float) -> float:
            return float(
                self.vibration.b_min(
                    2.0 * np.pi * f * self.amplitude_m,
                    shape=shape,
                    b_min_rest_wedge_m=self.b_min_rest_wedge_m,
                )
            )

        if width > b_min_at(0.0):
            return 0.0
        curve = self.vibration
        if not curve.is_table:
            ratio = width / ((shape + 1) * self.b_min_rest_wedge_m)
            if ratio <= curve.k_inf:
                return math.inf
            v_peak = -curve.v_c * math.log((ratio - curve.k_inf) / (1.0 - curve.k_inf))
            return v_peak / (2.0 * math.pi * self.amplitude_m)
        v_last = float(curve.table_peak_velocity_m_s[-1])
        f_last = v_last / (2.0 * math.pi * self.amplitude_m)
        if width <= b_min_at(f_last):
            return math.inf
        return float(brentq(lambda f: b_min_at(f) - width, 0.0, f_last, xtol=1e-14, rtol=1e-15))

    def balance_frequency(self, outlet_factor: float = 1.0) -> float:
        """Frequency where ṁ_I(f) = outlet_factor·ṁ_II with ṁ_II constant (``keeps_flowing``).

        +inf where the gap never passes that much (up to 10× the nominal frequency),
        the gap's opening frequency where ṁ_II is 0, −inf where the gap passes more
        already at its opening (it does not bridge at rest and outflows the outlet even
        with the drive off: ṁ_I − ṁ_II never changes sign). Memoised.
        """
        key = float(outlet_factor)
        hit = self._balance.get(key)
        if hit is not None:
            return hit
        target = outlet_factor * self._nominal_outlet
        lo = max(self.gap_open_hz, 0.0)
        hi = 10.0 * self.nominal_frequency_hz
        if not math.isfinite(lo) or float(self.gap_flow(hi)) <= target:
            result = math.inf
        elif target <= 0.0:
            result = lo
        elif float(self.gap_flow(lo)) >= target:
            result = -math.inf
        else:
            result = float(brentq(lambda f: float(self.gap_flow(f)) - target, lo, hi, xtol=1e-13, rtol=1e-15))
        self._balance[key] = result
        return result

    # -- mass over a linear ramp -------------------------------------------------

    def ramp_integral(self, which: str, f_start: float, f_end: float, duration_s: float) -> float:
        """Mass through the gap (``which="gap"``) or outlet while f ramps linearly, in kg.

        ∫ ṁ(f(t)) dt over ``duration_s`` with f going linearly from ``f_start`` to
        ``f_end``; split at the opening frequency and integrated by Gauss-Legendre.
        """
        if duration_s <= 0.0:
            return 0.0
        if f_start == f_end:
            return self.flows_at(f_start)[0 if which == "gap" else 1] * duration_s
        if which == "outlet" and not self.outlet_follows_vibration:
            return self._nominal_outlet * duration_s
        flow = self.gap_flow if which == "gap" else self.outlet_flow
        f_open = self.gap_open_hz if which == "gap" else self.outlet_open_hz
        lo, hi = min(f_start, f_end), max(f_start, f_end)
        lo = max(lo, f_open)
        if lo >= hi:
            return 0.0
        table = self._antiderivative(which)
        if table is not None and hi <= table[1]:
            antiderivative = table[0]
            # The tabulated antiderivative may step back by round-off near the opening: a mass is >= 0.
            return max(antiderivative(hi) - antiderivative(lo), 0.0) * duration_s / abs(f_end - f_start)
        return self._quadrature(flow, f_open, lo, hi) * duration_s / abs(f_end - f_start)

    def _antiderivative(self, which: str):
        """G(f) = ∫ ṁ(φ) dφ from the opening up to f ≤ 1.2·nominal, tabulated once (or None).

        A Chebyshev series in u, f = f_open + (f_top − f_open)·u², of the integrand
        dG/du, integrated term by term. Checked against the quadrature when built;
        None (use the quadrature) where it does not meet 1e-12 of the full integral.
        """
        if which in self._tables:
            return self._tables[which]
        flow = self.gap_flow if which == "gap" else self.outlet_flow
        f_open = self.gap_open_hz if which == "gap" else self.outlet_open_hz
        f_top = 1.2 * self.nominal_frequency_hz
        table = None
        if math.isfinite(f_open) and f_open < f_top:
            lo = max(f_open, 0.0)
            span = f_top - lo

            def integrand(u):
                return flow(lo + span * u * u) * 2.0 * span * u

            series = np.polynomial.Chebyshev.interpolate(integrand, 64, domain=[0.0, 1.0]).integ(lbnd=0.0)

            def antiderivative(f: float) -> float:
                return float(series(math.sqrt(max(f - lo, 0.0) / span)))

            probes = [lo + span * x for x in (0.1, 0.37, 0.61, 0.83, 1.0)]
            ok = all(
                abs(antiderivative(f) - self._quadrature(flow, f_open, lo, f))
                <= 1e-12 * abs(antiderivative(f_top))
                for f in probes
            )
            table = (antiderivative, f_top) if ok else None
        self._tables[which] = table
        return table

    @staticmethod
    def _quadrature(flow, f_open: float, lo: float, hi: float) -> float:
        """∫ flow(f) df over [lo, hi] (lo at or above the opening), Gauss-Legendre."""
        if lo >= hi:
            return 0.0
        if lo == f_open:
            # Near the opening the velocity goes as L + c·L^1.5 + ... in the driving term
            # L ∝ f − f_open; f = f_open + (hi − lo)·u² makes the integrand smooth in u.
            u = 0.5 * (_GL_X + 1.0)
            nodes = lo + (hi - lo) * u * u
            integral_f = (hi - lo) * float(np.dot(_GL_W, flow(nodes) * u))
        else:
            half, mid = 0.5 * (hi - lo), 0.5 * (hi + lo)
            integral_f = half * float(np.dot(_GL_W, flow(mid + half * _GL_X)))
        return integral_f


def flow_model_of(config) -> FlowModel:
    """The :class:`FlowModel` of anything with ``hopper``, ``powder``, ``air``, ``vibration``,
    ``drive`` and ``outlet_when_idle`` (a :class:`plant_model.plant.PlantConfig`, say)."""
    return FlowModel(
        config.hopper,
        config.powder,
        amplitude_m=config.drive.amplitude_m,
        nominal_frequency_hz=config.drive.frequency_hz,
        air=config.air,
        vibration=config.vibration,
        outlet_follows_vibration=config.outlet_when_idle == "bridges_below_b_min",
    )
