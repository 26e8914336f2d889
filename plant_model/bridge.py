"""Jenike's minimum outlet width to avoid bridging, Eq. 6, and its change under vibration."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant_model.errors import NoArchFreeOutletError

#: Standard gravity, in m/s².
G = 9.81

#: Shape factor m of Eqs. 6, 7 and 14: a wedge, slot or annular gap (plane flow).
WEDGE = 0
#: Shape factor m of Eqs. 6, 7 and 14: a cone (circular outlet).
CONE = 1


def minimum_outlet_width(
    shape: ArrayLike,
    *,
    half_angle_rad: ArrayLike,
    wall_friction_angle_rad: ArrayLike,
    internal_friction_angle_rad: ArrayLike,
    stationary_friction_angle_rad: ArrayLike,
    tensile_strength_pa: ArrayLike,
    flow_factor: ArrayLike,
    bulk_density_kg_m3: ArrayLike,
) -> NDArray[np.float64]:
    """Minimum outlet width b_min to avoid bridging, Eq. 6 (Jenike).

    Parameters
    ----------
    shape : array_like
        m: 0 for a wedge or annular gap (:data:`WEDGE`), 1 for a cone (:data:`CONE`).
    half_angle_rad : array_like
        Hopper half-angle θ from the vertical, in rad.
    wall_friction_angle_rad, internal_friction_angle_rad, stationary_friction_angle_rad : array_like
        φ_W, φ_i and φ_st, in rad.
    tensile_strength_pa : array_like
        σ0, in Pa.
    flow_factor : array_like
        Jenike's ff, dimensionless.
    bulk_density_kg_m3 : array_like
        ρ_b,crit at the outlet, in kg/m³.

    Returns
    -------
    ndarray
        b_min in m, broadcast over the inputs.

    Raises
    ------
    NoArchFreeOutletError
        Where the bracket of the denominator is <= 0: no outlet is arch-free.

    Notes
    -----
    b_min = 2(m+1)·sin 2(φ_W+θ)·(1+sin φ_i)·sin φ_st·σ0 /
    {ρ_b,crit·g·[1 − sin φ_st·sin φ_i − (sin φ_st − sin φ_i)(2ff − 1)]}.
    The cone's width is exactly twice the wedge's.

    Examples
    --------
    >>> import math
    >>> b = minimum_outlet_width(
    ...     [WEDGE, CONE], half_angle_rad=math.radians(30),
    ...     wall_friction_angle_rad=math.radians(22),
    ...     internal_friction_angle_rad=math.radians(32),
    ...     stationary_friction_angle_rad=math.radians(40),
    ...     tensile_strength_pa=814.0, flow_factor=1.35, bulk_density_kg_m3=751.0)
    >>> [round(float(x), 3) for x in b]
    [0.451, 0.902]
    """
    m = np.asarray(shape, dtype=float)
    sin_i = np.sin(internal_friction_angle_rad)
    sin_st = np.sin(stationary_friction_angle_rad)
    ff = np.asarray(flow_factor, dtype=float)
    bracket = 1.0 - sin_st * sin_i - (sin_st - sin_i) * (2.0 * ff - 1.0)
    if np.any(bracket <= 0.0):
        worst = float(np.min(bracket))
        raise NoArchFreeOutletError(
            "Eq. 6 denominator 1 - sin φ_st·sin φ_i - (sin φ_st - sin φ_i)(2ff - 1) "
            f"must be > 0 for an arch-free outlet to exist, got {worst:.4g}"
        )
    wall = np.sin(2.0 * (np.asarray(wall_friction_angle_rad) + np.asarray(half_angle_rad)))
    if np.any(wall <= 0.0):
        raise NoArchFreeOutletError(
            "Eq. 6 holds for mass-flow hoppers with φ_W + θ < 90° (sin 2(φ_W + θ) > 0), got "
            f"φ_W + θ = {float(np.degrees(np.max(np.asarray(wall_friction_angle_rad) + half_angle_rad))):.4g}°"  # noqa: E501
        )
    numerator = 2.0 * (m + 1.0) * wall * (1.0 + sin_i) * sin_st * np.asarray(tensile_strength_pa, dtype=float)
    return np.asarray(numerator / (np.asarray(bulk_density_kg_m3) * G * bracket), dtype=float)


def powder_minimum_outlet_width(
    shape: ArrayLike, *, half_angle_rad: ArrayLike, powder
) -> NDArray[np.float64]:
    """Eq. 6 for a :class:`~plant_model.materials.Powder`; see :func:`minimum_outlet_width`."""
    return minimum_outlet_width(
        shape,
        half_angle_rad=half_angle_rad,
        wall_friction_angle_rad=powder.wall_friction_angle_rad,
        internal_friction_angle_rad=powder.internal_friction_angle_rad,
        stationary_friction_angle_rad=powder.stationary_friction_angle_rad,
        tensile_strength_pa=powder.tensile_strength_pa,
        flow_factor=powder.flow_factor,
        bulk_density_kg_m3=powder.bulk_density_kg_m3,
    )


def eq6_shape_factor(shape: ArrayLike, *, half_angle_rad: ArrayLike, wall_friction_angle_rad: ArrayLike):
    """The shape factor (m+1)·sin 2(θ + φ_W) of Eq. 6, the paper's counterpart of Jenike's H(θ).

    Eq. 6 is b_min = (m+1)·sin 2(θ + φ_W)·σ_c,crit/(ρ_b·g), Jenike's b_min = H(θ)·σ_c,crit/(ρ_b·g)
    (:func:`jenike_minimum_outlet_width`): the two differ by this factor alone.

    Examples
    --------
    >>> import math
    >>> round(float(eq6_shape_factor(CONE, half_angle_rad=math.radians(30),
    ...                              wall_friction_angle_rad=math.radians(22))), 4)
    1.9406
    """
    m = np.asarray(shape, dtype=float)
    angle = np.asarray(half_angle_rad) + np.asarray(wall_friction_angle_rad)
    return np.asarray((m + 1.0) * np.sin(2.0 * angle), dtype=float)


def jenike_cone_shape_factor(half_angle_rad: ArrayLike) -> NDArray[np.float64]:
    """Jenike's H(θ) of a conical hopper, approximated as 2 + θ/60° (θ in degrees).

    Notes
    -----
    Jenike's arching criterion for a conical mass-flow hopper is
    b_min = H(θ)·σ_c,crit/(ρ_b·g) (A. W. Jenike, *Storage and Flow of Solids*, Bulletin 123,
    University of Utah, 1964), with H(θ) read from a chart; the straight line 2 + θ/60° is the
    approximation of that chart used in the design literature (D. Schulze, *Powders and Bulk
    Solids*, Springer 2008, ch. 10). Only the conical H is implemented: the plane-flow chart is not
    reproduced here.

    Examples
    --------
    >>> import math
    >>> float(jenike_cone_shape_factor(math.radians(30)))
    2.5
    """
    return np.asarray(2.0 + np.degrees(np.asarray(half_angle_rad, dtype=float)) / 60.0, dtype=float)


def critical_major_stress(
    *,
    internal_friction_angle_rad: ArrayLike,
    stationary_friction_angle_rad: ArrayLike,
    tensile_strength_pa: ArrayLike,
    flow_factor: ArrayLike,
) -> NDArray[np.float64]:
    """Major principal stress σ_1 at the critical outlet, where Jenike's σ_c = σ_1/ff meets Tomas's
    consolidation function (docs/model.md §6.8), in Pa.

    σ_1,crit = 2·ff·(1 + sin φ_i)·sin φ_st·σ0 / [1 − sin φ_st·sin φ_i − (sin φ_st − sin φ_i)(2ff − 1)]:
    the stress behind Eq. 6, b_min = (m+1)·sin 2(θ + φ_W)·σ_1,crit/(ff·ρ_b·g). The bracket is Eq. 6's
    and must be > 0 (:func:`minimum_outlet_width` refuses it otherwise).

    Examples
    --------
    >>> import math
    >>> round(float(critical_major_stress(internal_friction_angle_rad=math.radians(32),
    ...     stationary_friction_angle_rad=math.radians(40), tensile_strength_pa=814.0, flow_factor=1.35)))
    4623
    """
    sin_i = np.sin(internal_friction_angle_rad)
    sin_st = np.sin(stationary_friction_angle_rad)
    ff = np.asarray(flow_factor, dtype=float)
    bracket = 1.0 - sin_st * sin_i - (sin_st - sin_i) * (2.0 * ff - 1.0)
    if np.any(bracket <= 0.0):
        raise NoArchFreeOutletError(
            "Eq. 6's bracket must be > 0 for a critical outlet stress to exist, "
            f"got {float(np.min(bracket)):.4g}"
        )
    sigma0 = np.asarray(tensile_strength_pa, dtype=float)
    return np.asarray(2.0 * ff * (1.0 + sin_i) * sin_st * sigma0 / bracket, dtype=float)


def jenike_minimum_outlet_width(*, half_angle_rad: ArrayLike, powder) -> NDArray[np.float64]:
    """Jenike's b_min of a conical outlet, H(θ)·σ_c,crit/(ρ_b·g), for the powder of Eq. 6, in m.

    The same σ_c,crit = σ_1,crit/ff as Eq. 6 (:func:`critical_major_stress`) with Jenike's H(θ)
    (:func:`jenike_cone_shape_factor`) in place of Eq. 6's 2·sin 2(θ + φ_W): at θ = 30°,
    φ_W = 22° Jenike's 2.5 against Eq. 6's 1.94, so Jenike's width is 29 % larger.

    Examples
    --------
    >>> import math
    >>> from plant_model.materials import REFERENCE_LIMESTONE
    >>> round(float(jenike_minimum_outlet_width(half_angle_rad=math.radians(30),
    ...                                         powder=REFERENCE_LIMESTONE)), 3)
    1.162
    """
    sigma_1 = critical_major_stress(
        internal_friction_angle_rad=powder.internal_friction_angle_rad,
        stationary_friction_angle_rad=powder.stationary_friction_angle_rad,
        tensile_strength_pa=powder.tensile_strength_pa,
        flow_factor=powder.flow_factor,
    )
    weight = powder.flow_factor * powder.bulk_density_kg_m3 * G
    return np.asarray(jenike_cone_shape_factor(half_angle_rad) * sigma_1 / weight, dtype=float)
