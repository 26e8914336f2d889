"""Discharge of the moving bridge: steady velocity (Eq. 14), incipient flow and times (Eqs. 7, 16-26)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant_model.bridge import G
from plant_model.errors import ModelError
from plant_model.permeation import pressure_gradient, separation_ratio

_MAX_NEWTON_ITERATIONS = 60


@dataclass(frozen=True)
class _Coefficients:
    """Eq. 14 written as L = a1·v + a15·v^1.5 + a2·v² + a19·v^1.9 (all a >= 0)."""

    drive: NDArray[np.float64]  # L = g(1 − b_min/b), in m/s²
    a1: NDArray[np.float64]
    a15: NDArray[np.float64]
    a2: NDArray[np.float64]
    a19: NDArray[np.float64]

    def resistance(self, v: NDArray[np.float64]) -> NDArray[np.float64]:
        sv = np.sqrt(v)
        return v * (self.a1 + sv * self.a15 + v * self.a2 + self.a19 * v**0.9)

    def slope(self, v: NDArray[np.float64]) -> NDArray[np.float64]:
        sv = np.sqrt(v)
        return self.a1 + 1.5 * self.a15 * sv + 2.0 * self.a2 * v + 1.9 * self.a19 * v**0.9


def _coefficients(
    width_m,
    b_min_m,
    shape,
    half_angle_rad,
    bulk_density_kg_m3,
    porosity,
    permeation_size_m,
    fluid_density_kg_m3,
    viscosity_pa_s,
) -> _Coefficients:
    """The coefficients, each on its own inputs' shape (broadcast only where combined)."""
    b, bmin, m, theta, rho_b, eps, d, rho_f, eta = (
        np.asarray(a, dtype=float)
        for a in (
            width_m,
            b_min_m,
            shape,
            half_angle_rad,
            bulk_density_kg_m3,
            porosity,
            permeation_size_m,
            fluid_density_kg_m3,
            viscosity_pa_s,
        )
    )
    if np.any(b <= 0.0):
        raise ModelError(f"width must be > 0, got {float(np.min(b))!r}")
    x = separation_ratio(eps)
    # dp/dh_B / ρ_b = k·Eu_B(Re)·v² with Re = c·v (Eqs. 9, 10, 13).
    k = 0.75 * rho_f / d * (1.0 - eps) / eps**2 / rho_b
    c = d * rho_f / (eps * eta)
    return _Coefficients(
        drive=G * (1.0 - bmin / b),
        a1=k * 24.0 * (1.0 + 0.692 * (x + 0.5 * x * x)) / c,
        a15=k * 4.0 * (1.0 + 0.12 * x**1.5) / np.sqrt(c),
        a2=2.0 * (m + 1.0) * np.tan(theta) / b + 0.4 * k,
        a19=k * 0.891 * x * c**-0.1,
    )


def steady_discharge_velocity(
    width_m: ArrayLike,
    b_min_m: ArrayLike,
    *,
    shape: ArrayLike,
    half_angle_rad: ArrayLike,
    bulk_density_kg_m3: ArrayLike,
    porosity: ArrayLike,
    permeation_size_m: ArrayLike,
    fluid_density_kg_m3: ArrayLike = 1.2,
    viscosity_pa_s: ArrayLike = 1.8e-5,
) -> NDArray[np.float64]:
    """Steady-state discharge velocity of the bridge, Eq. 14 (implicit in Re).

    Solves g(1 − b_min/b) = (2(m+1)tanθ/b)·v² + (dp/dh_B)(v)/ρ_b with u_r = v.

    Parameters
    ----------
    width_m : array_like
        Outlet or gap width b, in m. Must be > 0.
    b_min_m : array_like
        Minimum width to avoid bridging at the present vibration, in m.
    shape : array_like
        m: 0 wedge or annular gap, 1 cone.
    half_angle_rad : array_like
        θ, in rad.
    bulk_density_kg_m3, porosity, permeation_size_m : array_like
        ρ_b in kg/m³, ε, and d_eff (d_ST of Eqs. 9-13) in m.
    fluid_density_kg_m3, viscosity_pa_s : array_like
        ρ_f in kg/m³ and η in Pa·s of the air.

    Returns
    -------
    ndarray
        v_st in m/s, broadcast over the inputs; 0 where width <= b_min.

    Notes
    -----
    Written out, the right side is a1·v + a15·v^1.5 + a2·v² + a19·v^1.9 with
    all coefficients >= 0: strictly increasing and convex in v, so the root is
    unique. Newton's method starts from the smallest single-term root, which
    lies above the root, and so descends monotonically; it stops once the step
    is below 1e-15 relative (the residual is then below 1e-12 relative).

    Examples
    --------
    >>> import math
    >>> v = steady_discharge_velocity(0.273, 0.0908, shape=1, half_angle_rad=math.radians(30),
    ...     bulk_density_kg_m3=751.0, porosity=0.722, permeation_size_m=33e-6)
    >>> round(float(v) * 1e3, 2)  # mm/s
    10.14
    """
    coef = _coefficients(
        width_m,
        b_min_m,
        shape,
        half_angle_rad,
        bulk_density_kg_m3,
        porosity,
        permeation_size_m,
        fluid_density_kg_m3,
        viscosity_pa_s,
    )
    out_shape = np.broadcast_shapes(
        *(np.shape(a) for a in (coef.drive, coef.a1, coef.a15, coef.a2, coef.a19))
    )
    drive_all = np.broadcast_to(coef.drive, out_shape).reshape(-1)
    # Newton only where the bridge flows; a scalar coefficient stays a scalar.
    idx = np.flatnonzero(drive_all > 0.0)
    out = np.zeros(drive_all.size)
    if idx.size:

        def pick(a):
            return a if a.ndim == 0 else np.broadcast_to(a, out_shape).reshape(-1)[idx]

        drive = drive_all[idx]
        a1, a15, a2, a19 = pick(coef.a1), pick(coef.a15), pick(coef.a2), pick(coef.a19)
        # Each single term alone gives an upper bound of the root; take the least.
        with np.errstate(divide="ignore"):
            v = np.minimum(
                np.minimum(drive / a1, (drive / a15) ** (1.0 / 1.5)),
                np.minimum(np.sqrt(drive / a2), (drive / a19) ** (1.0 / 1.9)),
            )
        for _ in range(_MAX_NEWTON_ITERATIONS):
            t15 = a15 * np.sqrt(v)
            t2 = a2 * v
            t19 = a19 * v**0.9
            step = (v * (a1 + t15 + t2 + t19) - drive) / (a1 + 1.5 * t15 + 2.0 * t2 + 1.9 * t19)
            v = v - step
            if np.all(np.abs(step) <= 1e-15 * v):
                break
        else:  # pragma: no cover - the convex descent always converges
            raise ModelError("Eq. 14 did not converge")
        out[idx] = v
    return out.reshape(out_shape)


def eq14_residual(
    velocity_m_s: ArrayLike, width_m: ArrayLike, b_min_m: ArrayLike, **params
) -> NDArray[np.float64]:
    """Relative residual of Eq. 14, [g(1−b_min/b) − resistance(v)] / [g(1−b_min/b)].

    Computed from Eqs. 9-13 directly (not from the solver's coefficients), so
    it checks the solver independently. ``params`` are those of
    :func:`steady_discharge_velocity`.
    """
    v = np.asarray(velocity_m_s, dtype=float)
    b = np.asarray(width_m, dtype=float)
    m = np.asarray(params["shape"], dtype=float)
    drive = G * (1.0 - np.asarray(b_min_m) / b)
    grad = pressure_gradient(
        v,
        porosity=params["porosity"],
        permeation_size_m=params["permeation_size_m"],
        fluid_density_kg_m3=params.get("fluid_density_kg_m3", 1.2),
        viscosity_pa_s=params.get("viscosity_pa_s", 1.8e-5),
    )
    resistance = 2.0 * (m + 1.0) * np.tan(params["half_angle_rad"]) / b * v * v + grad / np.asarray(
        params["bulk_density_kg_m3"]
    )
    return np.asarray((drive - resistance) / drive, dtype=float)


def driving_acceleration(width_m: ArrayLike, b_min_m: ArrayLike) -> NDArray[np.float64]:
    """Net driving acceleration g(1 − b_min/b) of Eqs. 7 and 17, in m/s² (0 where b <= b_min)."""
    b = np.asarray(width_m, dtype=float)
    return np.asarray(np.maximum(G * (1.0 - np.asarray(b_min_m) / b), 0.0), dtype=float)


def incipient_time(
    steady_velocity_m_s: ArrayLike, width_m: ArrayLike, b_min_m: ArrayLike
) -> NDArray[np.float64]:
    """Characteristic time of incipient flow t76 = v_st / [g(1 − b_min/b)], Eq. 17, in s.

    v(t76) = tanh(1)·v_st ≈ 0.76·v_st. NaN where the bridge holds (b <= b_min).
    """
    a = driving_acceleration(width_m, b_min_m)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(np.where(a > 0.0, np.asarray(steady_velocity_m_s) / a, np.nan), dtype=float)


def velocity_at_time(t_s: ArrayLike, steady_velocity_m_s: ArrayLike, t76_s: ArrayLike) -> NDArray[np.float64]:
    """Velocity of incipient flow v(t) = v_st·tanh(t/t76), Eq. 16, in m/s."""
    return np.asarray(
        np.asarray(steady_velocity_m_s) * np.tanh(np.asarray(t_s) / np.asarray(t76_s)), dtype=float
    )


def height_at_time(t_s: ArrayLike, steady_velocity_m_s: ArrayLike, t76_s: ArrayLike) -> NDArray[np.float64]:
    """Discharged height h(t) = v_st·t76·ln cosh(t/t76), Eq. 20, in m."""
    z = np.asarray(t_s, dtype=float) / np.asarray(t76_s)
    # ln cosh z = log1p(2 sinh²(z/2)), exact for small z; |z| + log1p(exp(−2|z|)) − ln 2 for large z.
    az = np.abs(z)
    small = np.minimum(az, 20.0)
    lncosh = np.where(
        az < 20.0, np.log1p(2.0 * np.sinh(0.5 * small) ** 2), az + np.log1p(np.exp(-2.0 * az)) - np.log(2.0)
    )
    return np.asarray(np.asarray(steady_velocity_m_s) * np.asarray(t76_s) * lncosh, dtype=float)


def time_to_height(
    height_m: ArrayLike, steady_velocity_m_s: ArrayLike, t76_s: ArrayLike
) -> NDArray[np.float64]:
    """Time to discharge a height h, Eq. 21 (exact inverse of Eq. 20), in s.

    t = h/v_st + t76·ln[1 + sqrt(1 − exp(−2h/(v_st·t76)))].
    """
    h = np.asarray(height_m, dtype=float)
    vt = np.asarray(steady_velocity_m_s) * np.asarray(t76_s)
    return np.asarray(
        h / np.asarray(steady_velocity_m_s) + np.asarray(t76_s) * np.log1p(np.sqrt(-np.expm1(-2.0 * h / vt))),
        dtype=float,
    )


def velocity_at_height(
    height_m: ArrayLike, steady_velocity_m_s: ArrayLike, t76_s: ArrayLike
) -> NDArray[np.float64]:
    """Velocity after a discharged height h, v(h) = v_st·sqrt(1 − exp(−2h/(v_st·t76))), Eq. 22."""
    vt = np.asarray(steady_velocity_m_s) * np.asarray(t76_s)
    return np.asarray(
        np.asarray(steady_velocity_m_s) * np.sqrt(-np.expm1(-2.0 * np.asarray(height_m) / vt)), dtype=float
    )


def discharge_time(
    volume_m3: ArrayLike,
    area_m2: ArrayLike,
    steady_velocity_m_s: ArrayLike,
    t76_s: ArrayLike,
    *,
    approximate: bool = False,
) -> NDArray[np.float64]:
    """Time to discharge a volume V through an outlet of area A_d, Eq. 23 (exact) or Eq. 24.

    Eq. 23: t_d = V/(A_d·v_st) + t76·ln[1 + sqrt(1 − exp(−2V/(A_d·v_st·t76)))].
    Eq. 24 (``approximate=True``): t_d ≈ V/(A_d·v_st) + t76·ln 2, for V/(A_d·v_st·t76) > 2.
    """
    mean = residence_time(volume_m3, area_m2, steady_velocity_m_s)
    t76 = np.asarray(t76_s, dtype=float)
    if approximate:
        return np.asarray(mean + t76 * np.log(2.0), dtype=float)
    return np.asarray(mean + t76 * np.log1p(np.sqrt(-np.expm1(-2.0 * mean / t76))), dtype=float)


def residence_time(
    volume_m3: ArrayLike, area_m2: ArrayLike, steady_velocity_m_s: ArrayLike
) -> NDArray[np.float64]:
    """Mean residence time t̄_V = V/(A_d·v_st), Eq. 25, in s (Eq. 26: t_V ≈ t̄_V + t76·ln 2)."""
    return np.asarray(
        np.asarray(volume_m3, dtype=float) / (np.asarray(area_m2) * np.asarray(steady_velocity_m_s)),
        dtype=float,
    )


@dataclass(frozen=True)
class IncipientFlow:
    """Result of :func:`integrate_incipient_flow`: named arrays and the solver's status."""

    t_s: NDArray[np.float64]
    velocity_m_s: NDArray[np.float64]
    success: bool
    message: str


def integrate_incipient_flow(
    t_eval_s: ArrayLike,
    width_m: float,
    b_min_m: float,
    *,
    shape: float,
    half_angle_rad: float,
    bulk_density_kg_m3: float,
    porosity: float,
    permeation_size_m: float,
    fluid_density_kg_m3: float = 1.2,
    viscosity_pa_s: float = 1.8e-5,
    frozen_drag: bool = False,
    rtol: float = 1e-10,
    atol: float = 1e-14,
) -> IncipientFlow:
    """Integrate Eq. 7 from rest, v(0) = 0, with scipy's ``solve_ivp`` (Radau; it is stiff).

    dv/dt = g(1 − b_min/b) − (2(m+1)tanθ/b)·v² − (dp/dh_B)(v)/ρ_b, with the full
    Re dependence of Eqs. 9-13. With ``frozen_drag=True`` the bracket of Eq. 7 is
    held at its steady-state value, the assumption behind Eqs. 16-26: the
    result is then the tanh law of Eq. 16.
    """
    params = dict(
        shape=shape,
        half_angle_rad=half_angle_rad,
        bulk_density_kg_m3=bulk_density_kg_m3,
        porosity=porosity,
        permeation_size_m=permeation_size_m,
        fluid_density_kg_m3=fluid_density_kg_m3,
        viscosity_pa_s=viscosity_pa_s,
    )
    t_eval = np.asarray(t_eval_s, dtype=float)
    drive = float(driving_acceleration(width_m, b_min_m))
    if drive == 0.0:
        return IncipientFlow(t_eval, np.zeros_like(t_eval), True, "the bridge holds: b <= b_min")
    coef = _coefficients(
        width_m,
        b_min_m,
        shape,
        half_angle_rad,
        bulk_density_kg_m3,
        porosity,
        permeation_size_m,
        fluid_density_kg_m3,
        viscosity_pa_s,
    )
    if frozen_drag:
        v_st = float(steady_discharge_velocity(width_m, b_min_m, **params))
        b_frozen = drive / v_st**2

        def rhs(_t, y):
            return [drive - b_frozen * y[0] * y[0]]

        def jac(_t, y):
            return [[-2.0 * b_frozen * y[0]]]
    else:

        def rhs(_t, y):
            v = np.maximum(y[0], 0.0)
            return [drive - float(coef.resistance(np.asarray(v)))]

        def jac(_t, y):
            v = np.maximum(y[0], 1e-300)
            return [[-float(coef.slope(np.asarray(v)))]]

    from scipy.integrate import solve_ivp  # here, not at import: the closed form needs no scipy

    sol = solve_ivp(
        rhs,
        (0.0, float(t_eval[-1])),
        [0.0],
        method="Radau",
        t_eval=t_eval,
        jac=jac,
        rtol=rtol,
        atol=atol,
    )
    return IncipientFlow(sol.t, sol.y[0], bool(sol.success), str(sol.message))
