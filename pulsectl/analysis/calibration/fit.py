"""The fit: weighted least squares in log parameters, standard errors, identifiability, bounds."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from pulsectl.analysis.calibration.data import DataSet
from pulsectl.analysis.calibration.errors import CalibrationError
from pulsectl.analysis.calibration.keys import FitKey, key_value, with_values, written
from pulsectl.analysis.calibration.result import CalibrationResult, bound_text
from pulsectl.errors import ScenarioError, describe_value
from pulsectl.scenario.settings import Scenario

#: cond(JᵀJ) above which the data cannot tell the fitted parameters apart (cond(J) > 1e5).
MAX_CONDITION = 1e10
#: |correlation| above which two parameters are reported as not separable.
MAX_CORRELATION = 0.95
#: A log-space standard error above this: the value is not determined even to a factor e.
MAX_LOG_STD_ERROR = 1.0
#: A fitted value within this relative distance of a bound is at it (least_squares' trf stops strictly
#: inside; its own ``active_mask`` uses 1e-8 of the log value). Far below any statistical resolution.
BOUND_RTOL = 1e-6
#: The losses of least_squares offered by ``--loss`` (linear is plain least squares).
LOSSES = ("linear", "soft_l1", "huber", "cauchy", "arctan")
#: Scale of the log parameters for least_squares (``x_scale``): its first trust region is this wide,
#: a change of about 35 %. With 1 (a factor e) the first step of a trace fit with a level probe
#: could leap into a hopper that runs full, where Ψ hardly depends on the volume, and stall there.
FIRST_STEP_LOG = 0.3
#: What separates a parameter from the others, for the identifiability warning.
SEPARATED_BY = {
    "hopper.volume_below_gap": (
        "the silo load cells see only ṁ_II: add measured cycle times (t_op_s, t_idle_s), "
        "a weighed vibrating hopper or a level probe (level_psi, with drive_on)"
    ),
    "powder.permeation_size": "add steady flows (gap velocity or outlet mass flow) at several widths",
    "powder.porosity": "add a measured bulk porosity, or flows in both laminar and turbulent permeation",
    "powder.tensile_strength": "add bridging observations at rest and at several drive settings",
    "vibration.k_inf": "add bridging observations (the smallest gap that flows) at several peak velocities",
    "vibration.v_c": "add bridging observations (the smallest gap that flows) at several peak velocities",
    "drive.amplitude": "add an accelerometer on the hopper",
}


@dataclass
class _Group:
    """One measured column of one file: its residuals' σ (per row) and whether it was given."""

    ds: DataSet
    column: str
    sigma: np.ndarray
    given: bool


def _groups(datasets: Sequence[DataSet]) -> list[_Group]:
    groups = []
    for ds in datasets:
        for m in ds.measured:
            sigma, given = ds.spec.sigma(ds, m)
            groups.append(_Group(ds, m, sigma, given))
    return groups


def _group_residuals(g: _Group, model: dict[str, np.ndarray]) -> np.ndarray:
    """Weighted residuals of one group (its kind's :meth:`~.kinds.DataKind.residuals`)."""
    return g.ds.spec.residuals(g.ds, g.column, model, g.sigma)


class _Objective:
    """The weighted residuals at log-scaled parameters; keeps the best point (for Ctrl-C)."""

    def __init__(self, scenario, keys, datasets, groups, on_progress) -> None:
        self.scenario, self.keys, self.datasets, self.groups = scenario, keys, datasets, groups
        self.initial = np.array([key_value(scenario, k.key) for k in keys])
        for k, x0 in zip(keys, self.initial, strict=True):
            if not x0 > 0:
                raise CalibrationError(
                    f"--fit {k.key}: the scenario's value must be > 0 to fit it, got {x0:g}"
                )
        self.on_progress = on_progress
        self.evaluations = 0
        self.best: tuple[float, np.ndarray] | None = None

    def values(self, x: np.ndarray) -> np.ndarray:
        return self.initial * np.exp(x)

    def scenario_at(self, x: np.ndarray) -> Scenario:
        vals = self.values(x)
        shown = ", ".join(f"{k.key} = {written(k, v)}" for k, v in zip(self.keys, vals, strict=True))
        source = f"{self.scenario.source} with {shown}"
        try:
            return with_values(self.scenario, self.keys, vals, source=source)
        except ScenarioError as exc:
            raise CalibrationError(
                f"the fit went where the loader refuses: {exc}; give bounds KEY=LOW:HIGH in --fit"
            ) from None

    def models(self, x: np.ndarray) -> list[dict[str, np.ndarray]]:
        sc = self.scenario_at(x)
        return [model_of(sc, ds) for ds in self.datasets]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        models = dict(zip((id(d) for d in self.datasets), self.models(x), strict=True))
        r = np.concatenate([_group_residuals(g, models[id(g.ds)]) for g in self.groups])
        self.evaluations += 1
        if not np.all(np.isfinite(r)):
            raise CalibrationError(
                "the model gave a non-finite value at " + self._at(x) + "; give tighter bounds"
            )
        cost = float(r @ r)
        if self.best is None or cost < self.best[0]:
            self.best = (cost, x.copy())
        if self.on_progress is not None:
            self.on_progress(self.evaluations, cost)
        return r

    def _at(self, x):
        return ", ".join(f"{k.key} = {written(k, v)}" for k, v in zip(self.keys, self.values(x), strict=True))


class _Jacobian:
    """Forward differences of the weighted residuals in the log parameters (backward at an upper bound).

    Our own rather than least_squares' ``2-point``: with a bounded parameter beside an unbounded
    one (method trf) that returned a zero column for the bounded one, so the fit never moved it.
    """

    #: Step in log(value): a relative change of 1e-5, far above the model's rounding, below its curvature.
    STEP = 1e-5

    def __init__(self, objective: _Objective, lb: np.ndarray, ub: np.ndarray) -> None:
        self.objective, self.lb, self.ub = objective, lb, ub

    def __call__(self, x: np.ndarray) -> np.ndarray:
        f0 = self.objective(x)
        cols = []
        for j in range(len(x)):
            h = self.STEP if x[j] + self.STEP <= self.ub[j] else -self.STEP
            xj = x.copy()
            xj[j] += h
            cols.append((self.objective(xj) - f0) / h)
        return np.column_stack(cols)


def calibrate(
    scenario: Scenario,
    datasets: Sequence[DataSet],
    keys: Sequence[FitKey],
    *,
    loss: str = "linear",
    on_progress: Callable[[int, float], None] | None = None,
) -> CalibrationResult:
    """Fit ``keys`` of ``scenario`` to ``datasets`` (see the module); Ctrl-C keeps the best point so far."""
    if loss not in LOSSES:
        raise CalibrationError(f"--loss must be one of {', '.join(LOSSES)}, got {describe_value(loss)}")
    if not datasets:
        raise CalibrationError("calibrate needs at least one --data FILE or --can-log FILE")
    keys = tuple(keys)
    groups = _groups(datasets)
    obj = _Objective(scenario, keys, datasets, groups, on_progress)
    p = len(keys)
    n_rows = sum(len(g.sigma) for g in groups)
    if n_rows < p:
        raise CalibrationError(f"{n_rows} measured values cannot determine {p} parameters")
    lb = np.array(
        [-np.inf if k.low is None else math.log(k.low / x0) for k, x0 in zip(keys, obj.initial, strict=True)]
    )
    ub = np.array(
        [np.inf if k.high is None else math.log(k.high / x0) for k, x0 in zip(keys, obj.initial, strict=True)]
    )
    x0 = np.clip(np.zeros(p), lb + 1e-9 * (np.isfinite(lb)), ub - 1e-9 * (np.isfinite(ub)))
    warnings: list[str] = []
    status = "ok"
    jac = _Jacobian(obj, lb, ub)
    try:
        fit = least_squares(
            obj, x0, jac=jac, bounds=(lb, ub), method="trf", loss="linear", x_scale=FIRST_STEP_LOG
        )
        estimated = [g for g in groups if not g.given]
        if estimated:
            # A key held at its bound takes no degree of freedom from the residual variance.
            pinned = np.count_nonzero(_bound_sides(fit.x, lb, ub, fit.active_mask))
            _reweight(groups, estimated, fit.fun, p - pinned)
        # One file of unknown σ under plain least squares: its weights scale uniformly, the optimum
        # stays where it is (only the Jacobian below sees the new σ).
        uniform = len(estimated) == len(groups) == 1 and loss == "linear"
        if (estimated and not uniform) or loss != "linear":
            fit = least_squares(
                obj, fit.x, jac=jac, bounds=(lb, ub), method="trf", loss=loss, x_scale=FIRST_STEP_LOG
            )
        x = fit.x
        if not fit.success:
            warnings.append(f"the fit did not converge: {fit.message}")
        # Standard errors from the Jacobian of the weighted residuals at the optimum (with a robust
        # loss too: the covariance of the weighted least-squares estimate at that point).
        j = jac(x)
        flat = _hardly_depend(j)
        left = "its initial value"
        if flat.any() and abs(x[flat]).max() > 0:
            # Where the data do not depend on a key, the optimizer's last step is noise: keep its
            # initial value (the others barely move, their Jacobian columns do not see it).
            x = np.where(flat, np.clip(0.0, lb, ub), x)
            if np.any(np.clip(0.0, lb, ub)[flat] != 0.0):
                left = "its initial value, or the bound nearest it"
            j = jac(x)
            flat = _hardly_depend(j)
        # A key the data hardly depend on is reported as that, whatever bound the optimizer left it at.
        sides = np.where(flat, 0, _bound_sides(x, lb, ub, fit.active_mask))
        if sides.any():
            # On the bound itself, not 1e-9 inside it where trf stopped: the value written is the bound.
            snapped = _on_bounds(x, sides, lb, ub)
            if np.any(snapped != x):
                x = snapped
                j = jac(x)
        se_log, corr, ident, why = _uncertainty(j, keys, fixed=sides != 0)
        why = [w + f" (left at {left})" if "hardly depend on" in w else w for w in why]
        warnings += [_bound_warning(k, side) for k, side in zip(keys, sides, strict=True) if side] + why
    except KeyboardInterrupt:
        status = "interrupted"
        warnings.append("interrupted (Ctrl-C): the values are the best point so far, without standard errors")
        x = obj.best[1] if obj.best is not None else x0
        se_log, corr, ident = None, None, False
        sides = _bound_sides(x, lb, ub)
        x = _on_bounds(x, sides, lb, ub)
        warnings += [
            _bound_warning(k, side, with_errors=False) for k, side in zip(keys, sides, strict=True) if side
        ]
    values = obj.values(x)
    fitted = obj.scenario_at(x)
    models = [model_of(fitted, ds) for ds in datasets]
    residuals, series = _residual_summary(datasets, models, groups)
    std = None if se_log is None else values * se_log
    return CalibrationResult(
        keys=keys,
        initial=obj.initial,
        values=values,
        std_errors=std,
        correlation=corr,
        residuals=residuals,
        identifiable=ident,
        warnings=warnings,
        status=status,
        scenario=fitted,
        evaluations=obj.evaluations,
        series=series,
        at_bound=sides,
    )


def _bound_sides(
    x: np.ndarray, lb: np.ndarray, ub: np.ndarray, active_mask: np.ndarray | None = None
) -> np.ndarray:
    """Per log parameter: -1 at its lower bound, +1 at its upper, 0 inside.

    At a bound: least_squares says so (``active_mask``), or the value is within :data:`BOUND_RTOL`
    of it (x is log(value/initial), so a relative distance in the value is a distance in x).
    """
    sides = np.zeros(len(x), dtype=int) if active_mask is None else np.asarray(active_mask, dtype=int)
    with np.errstate(invalid="ignore"):
        sides = np.where(np.isfinite(lb) & (x - lb <= BOUND_RTOL), -1, sides)
        sides = np.where(np.isfinite(ub) & (ub - x <= BOUND_RTOL), 1, sides)
    return sides


def _on_bounds(x: np.ndarray, sides: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """``x`` with each key at a bound (``sides`` of :func:`_bound_sides`) put on it exactly."""
    return np.where(sides < 0, lb, np.where(sides > 0, ub, x))


def _bound_warning(k: FitKey, side: int, *, with_errors: bool = True) -> str:
    """One line: the key, the bound and its value, what it means (and what its standard error is)."""
    text = (
        f"at bound: {k.key} ended at its {bound_text(k, side)}: the data want a value "
        f"{'above' if side > 0 else 'below'} it; widen the bound (--fit {k.key}=LOW:HIGH), or the model "
        "or the data are off"
    )
    if with_errors:
        text += (
            "; it is not identified by the data, so it has no standard error, and the other keys' "
            "standard errors are those with it held at this bound"
        )
    return text


def _reweight(groups: list[_Group], estimated: list[_Group], r: np.ndarray, p: int) -> None:
    """Each file's σ from its own residuals at the first optimum: s_k² = RSS_k / (n_k − p·n_k/N)."""
    offsets = np.cumsum([0] + [len(g.sigma) for g in groups])
    total = sum(len(g.sigma) for g in estimated)
    for i, g in enumerate(groups):
        if g.given:
            continue
        res = r[offsets[i] : offsets[i + 1]] * g.sigma  # back to the measured unit
        n = len(res)
        dof = n - p * n / total
        s = math.sqrt(float(res @ res) / dof) if dof > 0 else 0.0
        if not s > 0:
            s = float(g.sigma[0]) * 1e-6 or 1e-12  # an exact fit: any small σ
        g.sigma = np.full(n, s)


def _hardly_depend(jac: np.ndarray) -> np.ndarray:
    """Per key: the data hardly depend on it, even alone (the others held) it is not known to a factor e."""
    with np.errstate(divide="ignore"):
        alone = 1.0 / np.sqrt(np.einsum("ij,ij->j", jac, jac))
    return ~(alone <= MAX_LOG_STD_ERROR)


def _uncertainty(
    jac: np.ndarray, keys: Sequence[FitKey], *, fixed: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, bool, list[str]]:
    """:func:`_free_uncertainty` of the keys not ``fixed`` (at a bound); NaN (null) for the fixed ones.

    A fixed key is held where it is, as in the reduced problem of a bound-constrained fit: the
    others' covariance is (J_freeᵀJ_free)⁻¹, their correlations with it NaN (its diagonal 1), and
    ``identifiable`` is false (a key at its bound is not identified by the data).
    """
    p = len(keys)
    fixed = np.zeros(p, dtype=bool) if fixed is None else np.asarray(fixed, dtype=bool)
    free = np.flatnonzero(~fixed)
    se = np.full(p, np.nan)
    corr = np.full((p, p), np.nan)
    np.fill_diagonal(corr, 1.0)
    if free.size == 0:
        return se, corr, False, []
    se_free, corr_free, ident, why = _free_uncertainty(jac[:, free], [keys[i] for i in free])
    se[free] = se_free
    corr[np.ix_(free, free)] = corr_free
    return se, corr, ident and not fixed.any(), why


def _free_uncertainty(
    jac: np.ndarray, keys: Sequence[FitKey]
) -> tuple[np.ndarray, np.ndarray, bool, list[str]]:
    """Log-space standard errors and the correlation from (JᵀJ)⁻¹; whether the data tell the keys apart."""
    names = [k.key for k in keys]
    jtj = jac.T @ jac
    eig = np.linalg.eigvalsh(jtj)
    cond = math.inf if eig[0] <= 0 else float(eig[-1] / eig[0])
    cov = np.linalg.pinv(jtj)
    with np.errstate(invalid="ignore", divide="ignore"):
        diag = np.diag(cov).copy()
        diag[np.diag(jtj) <= 0] = np.inf
        se = np.sqrt(np.where(diag >= 0, diag, np.inf))
        corr = cov / np.outer(se, se)
    corr[~np.isfinite(corr)] = np.nan
    corr[~np.isfinite(se), :] = corr[:, ~np.isfinite(se)] = np.nan
    np.fill_diagonal(corr, 1.0)
    warnings: list[str] = []
    flat = [n for n, f in zip(names, _hardly_depend(jac), strict=True) if f]
    se[[n in flat for n in names]] = np.inf
    corr[~np.isfinite(se), :] = corr[:, ~np.isfinite(se)] = np.nan
    np.fill_diagonal(corr, 1.0)
    for n in flat:
        warnings.append(
            f"not identifiable: the data hardly depend on {n} (its value is not known even to a factor e); "
            f"{SEPARATED_BY.get(n, 'add a measurement that depends on it')}"
        )
    pairs = [
        (names[i], names[j], corr[i, j])
        for i in range(len(names))
        for j in range(i + 1, len(names))
        if math.isfinite(corr[i, j])
        and abs(corr[i, j]) > MAX_CORRELATION
        and names[i] not in flat
        and names[j] not in flat
    ]
    for a, b, c in pairs:
        hint = SEPARATED_BY.get(b, SEPARATED_BY.get(a, "add a measurement that depends on one only"))
        warnings.append(
            f"not identifiable: the data cannot tell {a} and {b} apart (correlation {c:+.3f}); "
            f"to separate them, {hint}"
        )
    if cond > MAX_CONDITION and not flat and not pairs:
        warnings.append(
            f"not identifiable: JᵀJ is singular (condition number {cond:.3g} > {MAX_CONDITION:.0e}) for "
            f"{', '.join(names)}; add measurements that depend on each of them differently"
        )
    return se, corr, not warnings, warnings


def _residual_summary(datasets, models, groups) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Per file and measured column: kind, n, rms of fitted − measured in the column's unit.

    A file that measures two quantities (a gap velocity and an outlet mass flow, say) has one
    entry for each, named by ``column``: their units differ, so one rms of both would mean
    nothing. Bridging observations: the rms of the margins on the wrong side of b_min, in m.
    """
    out, series = [], []
    for ds, model in zip(datasets, models, strict=True):
        kind = ds.spec
        x = ds.columns[kind.x_column]
        for m in ds.measured:
            r = kind.misfit(ds, m, model)
            fitted = kind.fitted(ds, m, model)
            series.append(
                {
                    "file": ds.path,
                    "kind": ds.kind,
                    "column": m,
                    "x": x,
                    "measured": ds.columns[m],
                    "fitted": fitted,
                }
            )
            rms = math.sqrt(float(r @ r) / len(r))
            out.append({"file": ds.path, "kind": ds.kind, "n": ds.n, "rms": rms, "column": m})
    return out, series


def model_of(scenario: Scenario, ds: DataSet) -> dict[str, np.ndarray]:
    """The model's values of every measured column of ``ds`` (bridging: the margin b − b_min, m)."""
    return ds.spec.model(scenario, ds)


__all__ = ["BOUND_RTOL", "LOSSES", "MAX_CONDITION", "MAX_CORRELATION", "calibrate", "model_of"]
