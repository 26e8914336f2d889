"""What the error bars account for beyond (JᵀJ)⁻¹: the data's noise, misfit, correlated residuals.

- :func:`scatter_sigma`: a trace's noise from its own scatter (second differences), so that the
  residuals can be judged against it (goodness of fit) instead of defining it;
- :func:`reduced_chi2`: per measured column, mean squared weighted residual per degree of freedom;
  above 1 the covariance is inflated by it, as ``scipy.optimize.curve_fit`` does without
  ``absolute_sigma``;
- :func:`autocorrelation_time`: τ of a trace's residuals (Geyer's initial positive sequence); the
  effective sample size is n/τ and the variance grows by τ.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import norm

#: The share of the largest |second differences| left out of the scatter (kinks at drive edges).
SCATTER_TRIM = 0.1


def scatter_sigma(values: np.ndarray) -> float:
    """The noise σ of a smoothly varying series from its own scatter, in its unit (0: none seen).

    The second difference y[i+1] − 2y[i] + y[i−1] removes any signal that is linear over three
    samples (a load cell between drive edges) and leaves noise of variance 6σ². Its rms without
    the largest :data:`SCATTER_TRIM` of them (the kinks at drive edges), scaled by the truncated
    normal's own σ, is robust to those kinks and, unlike a median, to a logger's quantisation
    (a median of multiples of 0.1 kg moves in steps of 0.06 kg).

    >>> rng = np.random.default_rng(1)
    >>> y = 1800 - 1.1 * np.arange(5000.0) + rng.normal(0, 0.5, 5000)
    >>> round(scatter_sigma(y), 2)
    0.5
    """
    y = np.asarray(values, dtype=float)
    if y.size < 5:
        return 0.0
    d2 = np.abs(y[2:] - 2.0 * y[1:-1] + y[:-2])
    keep = np.sort(d2)[: max(1, round(d2.size * (1.0 - SCATTER_TRIM)))]
    rms = math.sqrt(float(keep @ keep) / keep.size)
    return rms / _TRIMMED_SD / math.sqrt(6.0)


def _trimmed_sd(share: float) -> float:
    """σ of a standard normal kept within its central ``1 − share``: √(1 − 2zφ(z)/(1 − share))."""
    z = float(norm.ppf(1.0 - share / 2.0))
    return math.sqrt(1.0 - 2.0 * z * float(norm.pdf(z)) / (1.0 - share))


_TRIMMED_SD = _trimmed_sd(SCATTER_TRIM)


def reduced_chi2(weighted: np.ndarray, dof: float) -> float:
    """Σ r² / dof of weighted residuals (1 where the σ are right and the model fits)."""
    return float(weighted @ weighted) / dof if dof > 0 else 1.0


def autocorrelation_time(residuals: np.ndarray) -> float:
    """Integrated autocorrelation time τ = 1 + 2 Σ ρ_k of a series, >= 1 (1: independent).

    ρ_k from the FFT; the sum stops where Geyer's pairs ρ_{2m} + ρ_{2m+1} first turn negative
    (the initial positive sequence), which keeps the noise of the far lags out.

    >>> rng = np.random.default_rng(2)
    >>> e = rng.normal(size=20000)
    >>> ar = np.empty_like(e); ar[0] = e[0]
    >>> for i in range(1, e.size): ar[i] = 0.8 * ar[i - 1] + e[i]
    >>> round(autocorrelation_time(ar))  # (1 + 0.8) / (1 − 0.8) = 9
    9
    >>> round(autocorrelation_time(e), 1)
    1.0
    """
    r = np.asarray(residuals, dtype=float)
    n = r.size
    if n < 20:
        return 1.0
    r = r - r.mean()
    size = 1 << (2 * n - 1).bit_length()
    f = np.fft.rfft(r, size)
    acf = np.fft.irfft(f * np.conj(f), size)[:n]
    if acf[0] <= 0:
        return 1.0
    rho = acf / acf[0]
    tau = -1.0  # ρ_0 + ρ_1 counted below: 1 + 2(ρ_1 + ...) = −1 + 2 Σ_{m} (ρ_2m + ρ_2m+1)
    for m in range(n // 2):
        pair = rho[2 * m] + rho[2 * m + 1]
        if pair <= 0:
            break
        tau += 2.0 * pair
    return max(tau, 1.0)


__all__ = ["autocorrelation_time", "reduced_chi2", "scatter_sigma"]
