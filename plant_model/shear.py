"""Tomas's linear yield loci, and φ_i, φ_st and σ0 fitted to the yield loci of a shear test.

The paper (Section 2, after Eq. 6) describes the flow properties of a cohesive powder by three
material parameters, the angle of internal friction φ_i, the stationary angle of internal
friction φ_st and the isostatic tensile strength σ0 of the unconsolidated powder, and says that
they "can be back calculated from yield loci τ = f(σ) [...] as results of powder shear tests".
This module does that back calculation: :func:`yield_locus_shear_stress` is Tomas's linear
model of a yield locus, :func:`fit_yield_loci` fits it to measured loci by least squares.

A shear test at one level of pre-consolidation (one *yield locus*) gives the pre-shear point
(σ_pre, τ_pre), the normal and shear stress of steady-state flow at pre-shear, and the shear
points (σ, τ) at which the consolidated sample fails under smaller normal stresses. All
stresses are in Pa.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant_model.errors import ShearTestError

#: The fewest yield loci (levels of pre-shear) that tell φ_st from σ0.
MIN_LOCI = 2
#: The fewest shear points of one locus that give its slope.
MIN_POINTS_PER_LOCUS = 2


def stationary_shear_stress(
    pre_shear_normal_stress_pa: ArrayLike,
    *,
    stationary_friction_angle_rad: ArrayLike,
    tensile_strength_pa: ArrayLike,
) -> NDArray[np.float64]:
    """Shear stress of steady-state flow at pre-shear: Tomas's stationary yield locus.

    Parameters
    ----------
    pre_shear_normal_stress_pa : array_like
        σ_pre, normal stress of pre-shear, in Pa.
    stationary_friction_angle_rad : array_like
        φ_st, in rad.
    tensile_strength_pa : array_like
        σ0, in Pa.

    Returns
    -------
    ndarray
        τ_pre = tan φ_st·(σ_pre + σ0), in Pa, broadcast over the inputs.

    Examples
    --------
    >>> import math
    >>> round(float(stationary_shear_stress(1000.0, stationary_friction_angle_rad=math.radians(45),
    ...                                     tensile_strength_pa=500.0)), 9)
    1500.0
    """
    sigma = np.asarray(pre_shear_normal_stress_pa, dtype=float)
    return np.tan(stationary_friction_angle_rad) * (sigma + np.asarray(tensile_strength_pa, dtype=float))


def yield_locus_shear_stress(
    normal_stress_pa: ArrayLike,
    *,
    pre_shear_normal_stress_pa: ArrayLike,
    internal_friction_angle_rad: ArrayLike,
    stationary_friction_angle_rad: ArrayLike,
    tensile_strength_pa: ArrayLike,
) -> NDArray[np.float64]:
    """Shear stress at failure on Tomas's linear (instantaneous) yield locus of one pre-shear.

    Parameters
    ----------
    normal_stress_pa : array_like
        σ, normal stress of the shear point, in Pa.
    pre_shear_normal_stress_pa : array_like
        σ_pre, normal stress of the pre-shear that consolidated the sample, in Pa.
    internal_friction_angle_rad, stationary_friction_angle_rad : array_like
        φ_i and φ_st, in rad.
    tensile_strength_pa : array_like
        σ0, in Pa.

    Returns
    -------
    ndarray
        τ in Pa, broadcast over the inputs.

    Notes
    -----
    The model, after Tomas (2004), in stresses (σ, τ) and in the centre σ_M and radius σ_R
    of Mohr circles:

    - stationary yield locus, the envelope of the Mohr circles of steady-state flow:
      σ_R,st = sin φ_st·(σ_M,st + σ0), a line τ = tan φ_st·(σ + σ0) in the (σ, τ) plane;
    - the pre-shear point (σ_pre, τ_pre) is where the pre-shear Mohr circle touches it
      (our reading, the paper does not say), so that τ_pre = tan φ_st·(σ_pre + σ0) and
      σ_M,st + σ0 = (σ_pre + σ0)/cos² φ_st;
    - the instantaneous yield locus of that pre-shear is the line
      τ = tan φ_i·(σ + σ0 + σ_Z), tangent to the same Mohr circle, so that
      σ_R,st = sin φ_i·(σ_M,st + σ0 + σ_Z) and the pre-consolidation adds the tensile
      strength σ_Z = (sin φ_st − sin φ_i)/sin φ_i·(σ_M,st + σ0).

    The unconfined yield strength of this locus (the Mohr circle through the origin) is then
    Tomas's consolidation function σ_c = 2[(sin φ_st − sin φ_i)·σ_1 + (1 + sin φ_i)·sin φ_st·σ0]
    / [(1 − sin φ_i)(1 + sin φ_st)], with σ_1 = σ_M,st + σ_R,st; Jenike's σ_c = σ_1/ff at the
    outlet turns it into Eq. 6 of the paper.

    Examples
    --------
    With φ_i = φ_st the pre-consolidation adds nothing and the locus is the stationary one:

    >>> import math
    >>> phi = math.radians(45)
    >>> round(float(yield_locus_shear_stress(200.0, pre_shear_normal_stress_pa=1000.0,
    ...       internal_friction_angle_rad=phi, stationary_friction_angle_rad=phi,
    ...       tensile_strength_pa=300.0)), 9)
    500.0
    """
    sigma = np.asarray(normal_stress_pa, dtype=float)
    sigma_pre = np.asarray(pre_shear_normal_stress_pa, dtype=float)
    phi_i = np.asarray(internal_friction_angle_rad, dtype=float)
    phi_st = np.asarray(stationary_friction_angle_rad, dtype=float)
    sigma0 = np.asarray(tensile_strength_pa, dtype=float)
    centre_plus_sigma0 = (sigma_pre + sigma0) / np.cos(phi_st) ** 2  # σ_M,st + σ0
    sigma_z = (np.sin(phi_st) - np.sin(phi_i)) / np.sin(phi_i) * centre_plus_sigma0
    return np.tan(phi_i) * (sigma + sigma0 + sigma_z)


@dataclass(frozen=True)
class YieldLocusFit:
    """φ_i, φ_st and σ0 fitted to yield loci, with standard errors (see :func:`fit_yield_loci`).

    Angles in rad, stresses in Pa. ``covariance`` is in the order (φ_i, φ_st, σ0), in
    rad and Pa; ``rms_residual_pa`` is the root mean square of the shear-stress residuals of
    all points (pre-shear and shear); ``n_points`` their number.
    """

    internal_friction_angle_rad: float
    stationary_friction_angle_rad: float
    tensile_strength_pa: float
    internal_friction_angle_std_error_rad: float
    stationary_friction_angle_std_error_rad: float
    tensile_strength_std_error_pa: float
    covariance: tuple[tuple[float, float, float], ...]
    rms_residual_pa: float
    n_points: int
    n_loci: int
    success: bool
    message: str
    #: σ_pre of each locus, in Pa: the stresses the test covers (not in :meth:`to_dict`).
    pre_shear_normal_stress_pa: tuple[float, ...] = ()

    def to_dict(self) -> dict[str, object]:
        """The fit for JSON: each parameter's value and standard error, angles in degrees."""
        deg = float(np.degrees(1.0))
        return {
            "internal_friction_angle_deg": {
                "value": self.internal_friction_angle_rad * deg,
                "std_error": self.internal_friction_angle_std_error_rad * deg,
            },
            "stationary_friction_angle_deg": {
                "value": self.stationary_friction_angle_rad * deg,
                "std_error": self.stationary_friction_angle_std_error_rad * deg,
            },
            "tensile_strength_pa": {
                "value": self.tensile_strength_pa,
                "std_error": self.tensile_strength_std_error_pa,
            },
            "rms_residual_pa": self.rms_residual_pa,
            "n_points": self.n_points,
            "n_loci": self.n_loci,
        }


def check_yield_loci(
    pre_shear_normal_stress_pa: Sequence[float],
    pre_shear_shear_stress_pa: Sequence[float],
    normal_stress_pa: Sequence[Sequence[float]],
    shear_stress_pa: Sequence[Sequence[float]],
) -> None:
    """Raise :class:`ShearTestError` for loci that the model cannot be fitted to.

    The error's ``argument`` names the parameter at fault, ``locus`` the 0-based locus (or
    None) and ``rule`` what it must be, so that a caller can word it in its own names.
    """

    def fail(argument: str, rule: str, locus: int | None = None) -> ShearTestError:
        return ShearTestError(argument, rule, locus)

    n = len(pre_shear_normal_stress_pa)
    if n < MIN_LOCI:
        raise fail("pre_shear_normal_stress_pa", f"must have at least {MIN_LOCI} yield loci (pre-shears)")
    for argument, values in (
        ("pre_shear_shear_stress_pa", pre_shear_shear_stress_pa),
        ("normal_stress_pa", normal_stress_pa),
        ("shear_stress_pa", shear_stress_pa),
    ):
        if len(values) != n:
            raise fail(argument, f"must have one entry per yield locus ({n}, as pre_shear_normal_stress_pa)")
    for argument, values in (
        ("pre_shear_normal_stress_pa", pre_shear_normal_stress_pa),
        ("pre_shear_shear_stress_pa", pre_shear_shear_stress_pa),
    ):
        if not all(np.isfinite(x) and x > 0 for x in values):
            raise fail(argument, "must all be finite and > 0")
    if any(b <= a for a, b in itertools.pairwise(pre_shear_normal_stress_pa)):
        raise fail("pre_shear_normal_stress_pa", "must be strictly increasing")
    if any(b <= a for a, b in itertools.pairwise(pre_shear_shear_stress_pa)):
        raise fail("pre_shear_shear_stress_pa", "must increase with pre_shear_normal_stress_pa")
    for j in range(n):
        sigma, tau = normal_stress_pa[j], shear_stress_pa[j]
        if len(sigma) < MIN_POINTS_PER_LOCUS:
            raise fail("normal_stress_pa", f"must have at least {MIN_POINTS_PER_LOCUS} shear points", j)
        if len(tau) != len(sigma):
            raise fail("shear_stress_pa", f"must have as many points as normal_stress_pa ({len(sigma)})", j)
        if not all(np.isfinite(x) and x >= 0 for x in sigma):
            raise fail("normal_stress_pa", "must all be finite and >= 0", j)
        if not all(np.isfinite(x) and x > 0 for x in tau):
            raise fail("shear_stress_pa", "must all be finite and > 0", j)
        if any(b <= a for a, b in itertools.pairwise(sigma)):
            raise fail("normal_stress_pa", "must be strictly increasing", j)
        if not sigma[-1] < pre_shear_normal_stress_pa[j]:
            raise fail("normal_stress_pa", "must be < the locus's pre_shear_normal_stress_pa", j)
        if any(b <= a for a, b in itertools.pairwise(tau)):
            raise fail("shear_stress_pa", "must increase with normal_stress_pa (a yield locus rises)", j)


def fit_yield_loci(
    pre_shear_normal_stress_pa: Sequence[float],
    pre_shear_shear_stress_pa: Sequence[float],
    normal_stress_pa: Sequence[Sequence[float]],
    shear_stress_pa: Sequence[Sequence[float]],
) -> YieldLocusFit:
    """Fit φ_i, φ_st and σ0 of Tomas's linear yield loci to measured loci, with standard errors.

    Parameters
    ----------
    pre_shear_normal_stress_pa, pre_shear_shear_stress_pa : sequence of float, length n
        σ_pre and τ_pre of each locus, in Pa; increasing, n >= 2.
    normal_stress_pa, shear_stress_pa : sequence of n sequences of float
        The shear points (σ, τ) of each locus, in Pa: at least 2 a locus, σ increasing
        and below the locus's σ_pre, τ increasing.

    Returns
    -------
    YieldLocusFit

    Raises
    ------
    ShearTestError
        For loci :func:`check_yield_loci` rejects, and where the loci cannot determine
        the three parameters (a singular Jacobian).

    Notes
    -----
    Least squares (:func:`scipy.optimize.least_squares`, trust region within
    0 < φ < 90°, σ0 >= 0) of the shear-stress residuals of every point, the pre-shear points
    against the stationary locus τ_pre = tan φ_st·(σ_pre + σ0) and the shear points against
    their locus τ = tan φ_i·(σ + σ0 + σ_Z), see :func:`yield_locus_shear_stress`. The start
    is the straight line through the pre-shear points (φ_st, σ0) and the mean slope of the
    loci (φ_i). Standard errors are the square roots of the diagonal of
    s²·(JᵀJ)⁻¹, J the Jacobian at the optimum and s² = Σr²/(N − 3) the residual variance of
    the N points: equal, independent errors of τ, and the loci's normal stresses exact
    (they are set by the tester).

    Examples
    --------
    Loci made from φ_i = 30°, φ_st = 38°, σ0 = 500 Pa are fitted back:

    >>> import math
    >>> true = dict(internal_friction_angle_rad=math.radians(30),
    ...             stationary_friction_angle_rad=math.radians(38), tensile_strength_pa=500.0)
    >>> pre = [2000.0, 4000.0]
    >>> pts = [[500.0, 1000.0, 1500.0], [1000.0, 2000.0, 3000.0]]
    >>> tau_pre = stationary_shear_stress(pre, stationary_friction_angle_rad=math.radians(38),
    ...                                   tensile_strength_pa=500.0)
    >>> taus = [yield_locus_shear_stress(s, pre_shear_normal_stress_pa=p, **true) for p, s in zip(pre, pts)]
    >>> fit = fit_yield_loci(pre, tau_pre, pts, taus)
    >>> round(math.degrees(fit.internal_friction_angle_rad), 6), round(fit.tensile_strength_pa, 3)
    (30.0, 500.0)
    """
    check_yield_loci(pre_shear_normal_stress_pa, pre_shear_shear_stress_pa, normal_stress_pa, shear_stress_pa)
    sigma_pre = np.asarray(pre_shear_normal_stress_pa, dtype=float)
    tau_pre = np.asarray(pre_shear_shear_stress_pa, dtype=float)
    sigma = np.concatenate([np.asarray(s, dtype=float) for s in normal_stress_pa])
    tau = np.concatenate([np.asarray(t, dtype=float) for t in shear_stress_pa])
    owner = np.concatenate([np.full(len(s), sigma_pre[j]) for j, s in enumerate(normal_stress_pa)])
    scale = float(np.mean(tau_pre))  # stresses in units of order one

    def model(x: NDArray[np.float64]) -> NDArray[np.float64]:
        phi_i, phi_st, sigma0 = x[0], x[1], x[2] * scale
        at_pre = stationary_shear_stress(
            sigma_pre, stationary_friction_angle_rad=phi_st, tensile_strength_pa=sigma0
        )
        on_loci = yield_locus_shear_stress(
            sigma,
            pre_shear_normal_stress_pa=owner,
            internal_friction_angle_rad=phi_i,
            stationary_friction_angle_rad=phi_st,
            tensile_strength_pa=sigma0,
        )
        return np.concatenate([at_pre, on_loci]) / scale

    measured = np.concatenate([tau_pre, tau]) / scale
    x0 = _start(sigma_pre, tau_pre, normal_stress_pa, shear_stress_pa) / np.array([1.0, 1.0, scale])
    tiny = 1e-6
    lower, upper = np.array([tiny, tiny, 0.0]), np.array([np.pi / 2 - tiny, np.pi / 2 - tiny, np.inf])
    from scipy.optimize import least_squares  # here, not at import: a scenario without a test needs none

    result = least_squares(
        lambda x: model(x) - measured, np.clip(x0, lower, upper), bounds=(lower, upper), x_scale="jac"
    )
    jac = result.jac
    n, p = measured.size, 3
    jtj = jac.T @ jac
    if np.linalg.matrix_rank(jtj) < p:
        raise ShearTestError(
            "pre_shear_normal_stress_pa", "must span loci that determine φ_i, φ_st and σ0 (singular Jacobian)"
        )
    s2 = float(np.sum(result.fun**2)) / (n - p)
    units_ = np.array([1.0, 1.0, scale])
    cov = s2 * np.linalg.inv(jtj) * np.outer(units_, units_)
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    x = result.x * units_
    return YieldLocusFit(
        internal_friction_angle_rad=float(x[0]),
        stationary_friction_angle_rad=float(x[1]),
        tensile_strength_pa=float(x[2]),
        internal_friction_angle_std_error_rad=float(se[0]),
        stationary_friction_angle_std_error_rad=float(se[1]),
        tensile_strength_std_error_pa=float(se[2]),
        covariance=tuple(tuple(float(c) for c in row) for row in cov),
        rms_residual_pa=float(np.sqrt(np.mean(result.fun**2)) * scale),
        n_points=int(n),
        n_loci=int(sigma_pre.size),
        success=bool(result.success),
        message=str(result.message),
        pre_shear_normal_stress_pa=tuple(float(x) for x in sigma_pre),
    )


def _start(
    sigma_pre: NDArray[np.float64],
    tau_pre: NDArray[np.float64],
    normal_stress_pa: Sequence[Sequence[float]],
    shear_stress_pa: Sequence[Sequence[float]],
) -> NDArray[np.float64]:
    """(φ_i, φ_st, σ0) to start from: the line through the pre-shear points, the loci's mean slope."""
    slope_st, intercept = np.polyfit(sigma_pre, tau_pre, 1)
    slope_st = max(float(slope_st), 1e-3)
    slopes = [
        np.polyfit(np.asarray(s, float), np.asarray(t, float), 1)[0]
        for s, t in zip(normal_stress_pa, shear_stress_pa, strict=True)
    ]
    slope_i = max(float(np.mean(slopes)), 1e-3)
    return np.array([np.arctan(slope_i), np.arctan(slope_st), max(float(intercept) / slope_st, 0.0)])


def effective_friction_angle(
    major_stress_pa: ArrayLike, *, stationary_friction_angle_rad: ArrayLike, tensile_strength_pa: ArrayLike
) -> NDArray[np.float64]:
    """Jenike's effective angle of internal friction φ_e at a major stress, from Tomas's stationary locus.

    Parameters
    ----------
    major_stress_pa : array_like
        σ_1 of the steady-state Mohr circle, in Pa; > sin φ_st·σ0.
    stationary_friction_angle_rad : array_like
        φ_st, in rad.
    tensile_strength_pa : array_like
        σ0, in Pa; >= 0.

    Returns
    -------
    ndarray
        φ_e in rad, broadcast over the inputs: φ_st where σ0 = 0, rising with σ0/σ_1.

    Raises
    ------
    ShearTestError
        Where σ_1 <= sin φ_st·σ0 or the locus puts φ_e at or beyond 90° (no effective yield locus).

    Notes
    -----
    The steady-state Mohr circle of centre σ_M,st touches the stationary yield locus,
    σ_R,st = sin φ_st·(σ_M,st + σ0), and its major stress is σ_1 = σ_M,st + σ_R,st, so
    σ_M,st = (σ_1 − sin φ_st·σ0)/(1 + sin φ_st). Jenike's effective yield locus is the line
    through the origin tangent to the same circle: sin φ_e = σ_R,st/σ_M,st
    = sin φ_st·(σ_M,st + σ0)/σ_M,st.

    Examples
    --------
    The reference limestone at its critical outlet stress (σ_1 = 4623 Pa,
    :func:`plant_model.bridge.critical_major_stress`):

    >>> import math
    >>> phi_e = effective_friction_angle(4623.0, stationary_friction_angle_rad=math.radians(40),
    ...                                  tensile_strength_pa=814.0)
    >>> round(math.degrees(float(phi_e)), 1)
    58.5
    """
    sigma_1 = np.asarray(major_stress_pa, dtype=float)
    sin_st = np.sin(np.asarray(stationary_friction_angle_rad, dtype=float))
    sigma0 = np.asarray(tensile_strength_pa, dtype=float)
    centre = (sigma_1 - sin_st * sigma0) / (1.0 + sin_st)
    if np.any(~(centre > 0.0)):
        raise ShearTestError(
            "major_stress_pa", "must be > sin φ_st·σ0 for a steady-state Mohr circle on the stationary locus"
        )
    sine = sin_st * (centre + sigma0) / centre
    # At Eq. 6's critical stress with ff = 1 the effective locus is exactly vertical (sin φ_e = 1):
    # round-off may put it a few ulp above; beyond that no effective yield locus exists.
    if np.any(~(sine <= 1.0 + 1e-12)):
        raise ShearTestError(
            "major_stress_pa", "must leave the stationary locus an effective friction angle of at most 90°"
        )
    return np.asarray(np.arcsin(np.minimum(sine, 1.0)), dtype=float)


def pre_shear_major_stress(
    pre_shear_normal_stress_pa: ArrayLike,
    *,
    stationary_friction_angle_rad: ArrayLike,
    tensile_strength_pa: ArrayLike,
) -> NDArray[np.float64]:
    """σ_1 of the steady-state Mohr circle of each pre-shear (the range a shear test covers), in Pa.

    With the pre-shear point where the circle touches the stationary locus (docs/model.md §6.8):
    σ_M,st + σ0 = (σ_pre + σ0)/cos² φ_st and σ_1 = σ_M,st + sin φ_st·(σ_M,st + σ0).

    Examples
    --------
    >>> import math
    >>> round(float(pre_shear_major_stress(1000.0, stationary_friction_angle_rad=math.radians(40),
    ...                                    tensile_strength_pa=814.0)))
    4264
    """
    sin_st = np.sin(np.asarray(stationary_friction_angle_rad, dtype=float))
    sigma0 = np.asarray(tensile_strength_pa, dtype=float)
    shifted = (np.asarray(pre_shear_normal_stress_pa, dtype=float) + sigma0) / (1.0 - sin_st**2)
    return np.asarray(shifted - sigma0 + sin_st * shifted, dtype=float)


__all__ = [
    "MIN_LOCI",
    "MIN_POINTS_PER_LOCUS",
    "YieldLocusFit",
    "check_yield_loci",
    "effective_friction_angle",
    "fit_yield_loci",
    "pre_shear_major_stress",
    "stationary_shear_stress",
    "yield_locus_shear_stress",
]
