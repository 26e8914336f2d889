"""The fit: weighted least squares in log parameters, standard errors, identifiability, bounds."""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import brentq, least_squares

from pulsectl.analysis.calibration.data import DataSet
from pulsectl.analysis.calibration.errors import CalibrationError
from pulsectl.analysis.calibration.identify import ADVICE, Degeneracy, advice, degenerate_pair
from pulsectl.analysis.calibration.keys import FitKey, key_value, with_values, written
from pulsectl.analysis.calibration.kinds import COLUMNS
from pulsectl.analysis.calibration.result import CalibrationResult, bound_text
from pulsectl.analysis.calibration.uncertainty import autocorrelation_time, reduced_chi2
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
#: Above this ratio of the residuals' rms to the noise (stated or the data's own scatter), the model
#: does not fit the data: a warning with both numbers. With n >= 50 residuals a right model gives
#: rms/σ within 1 ± 0.2 (χ² of n degrees of freedom; the scatter estimate's own 5-10 %).
MISFIT_RATIO = 1.25
#: |correlation| of two keys at the start above which a known degeneracy (:mod:`.identify`) holds one.
DEGENERATE_CORRELATION = 0.995
#: Offsets in log(value) a coarse scan tries for a key with no gradient at the start (x0.5 ... x2).
SCAN_LOG_OFFSETS = (-0.7, -0.4, -0.2, 0.2, 0.4, 0.7)
#: A scanned point is a second start only where it lowers the cost by more than this (Δχ² = 1 with
#: stated or scattered σ): a plateau's noise is no reason for a second fit.
SCAN_GAIN = 1.0
#: least_squares' options for the refit of the other keys at a scanned point (a profile): it gives a
#: start, not the answer, so it stops early; its cost still resolves Δχ² far below :data:`SCAN_GAIN`.
SCAN_REFIT: dict[str, Any] = {"ftol": 1e-6, "xtol": 1e-6, "max_nfev": 30}
#: Δ cost from ±2 SE that the quadratic model predicts; a profile whose Δ differs by more than this
#: share on either side is called non-linear and gets a profile-likelihood interval.
PROFILE_TOLERANCE = 0.25
#: A key whose cost, alone at ±2 SD, rises on one side by less than this share of the other is bounded
#: from one side only.
ONE_SIDED_SHARE = 0.1
#: ... or that, a factor e^FAR_LOG away on one side, the cost rises by less than FAR_CHI2 (3σ).
FAR_LOG = 0.5
#: The far side's Δχ² is a profile's (the other keys fitted again) wherever the data do not depend
#: on the key there (a plateau: a volume the plant neither empties nor overfills at that size). The
#: error analysis: a plateau that holds the truth has a profile minimum no higher than the cost at
#: the truth, whose Δχ² from the optimum is about χ² of the p fitted keys; P(χ²₂ > 9) = 1.1 %, so
#: a truth on the plateau is read as a one-sided bound in about 99 % of fits. That holds where the
#: model at the truth is the truth: drive edges known only to a logger's grid are profiled too
#: (:data:`EDGE_PHASES`), else the plateau carries their misfit. Held at their fitted
#: values instead (the conditional Δχ²), the others keep the optimum's compensation: a fit at the
#: edge of the plateau (the hopper running empty for a second at the end of one idle, d_eff moved
#: to match) then saw the plateau 10-135 above it and gave V a standard error 25-640 SE off.
FAR_CHI2 = 9.0
#: The phases (shares of a logger's interval, rising and falling edges apart) a plateau's profile
#: tries for drive edges known only to the logger's grid (replayed mid-way, so within ±1/2). A
#: timer on whole seconds puts every true edge on a sample, half an interval after the midpoint:
#: replayed there, a hopper that ran empty for 0.1 s before the drive came on does not, and only a
#: smaller V (overfilled, so emptier at the end of the idle) gave the trace's 0.14 kg step back,
#: 16 above the plateau at 480 s. Steps of 1/2 (nine fits of the others): the profile's edges
#: within 1/4 of the truth's.
EDGE_PHASES = (-0.5, 0.0, 0.5)


@dataclass
class _Group:
    """One measured column of one file: its residuals' σ (per row) and whether it was given."""

    ds: DataSet
    column: str
    sigma: np.ndarray
    #: Where σ comes from (:data:`.kinds.NOISE_SOURCES`); ``residuals``: estimated at a first optimum.
    source: str

    @property
    def given(self) -> bool:
        return self.source != "residuals"


def _groups(datasets: Sequence[DataSet]) -> list[_Group]:
    groups = []
    for ds in datasets:
        for m in ds.measured:
            sigma, source = ds.spec.sigma(ds, m)
            groups.append(_Group(ds, m, sigma, source))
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
        #: False while the error bars perturb the data (shifted edges): not a point of the fit.
        self.track = True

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
        if self.track and (self.best is None or cost < self.best[0]):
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

    def __call__(
        self, x: np.ndarray, columns: Sequence[int] | None = None, f0: np.ndarray | None = None
    ) -> np.ndarray:
        """The Jacobian at ``x``; only ``columns`` differentiated (the others 0), default all.

        ``f0``: the residuals at ``x`` where the caller has them (evaluated under the same weights).
        """
        if f0 is None:
            f0 = self.objective(x)
        out = np.zeros((f0.size, len(x)))
        for j in range(len(x)) if columns is None else columns:
            h = self.STEP if x[j] + self.STEP <= self.ub[j] else -self.STEP
            xj = x.copy()
            xj[j] += h
            out[:, j] = (self.objective(xj) - f0) / h
        return out


def calibrate(
    scenario: Scenario,
    datasets: Sequence[DataSet],
    keys: Sequence[FitKey],
    *,
    loss: str = "linear",
    on_progress: Callable[[int, float], None] | None = None,
) -> CalibrationResult:
    """Fit ``keys`` of ``scenario`` to ``datasets`` (see the package); Ctrl-C keeps the best point so far.

    The steps: the start (a coarse scan where a key has no gradient there, :func:`_starts`); known
    degenerate pairs held (:mod:`.identify`); weighted least squares from each start, the best
    kept; σ from the residuals where neither stated nor seen in the data's scatter; keys the data
    hardly depend on left at their initial value; keys at a bound held there; and the error bars
    (:func:`_error_bars`: misfit, correlated residuals, drive edges, profile intervals).
    """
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
    features = set().union(*(ds.spec.features(ds) for ds in datasets))
    warnings: list[str] = []
    notes: list[str] = []
    status = "ok"
    jac = _Jacobian(obj, lb, ub)
    held = np.zeros(p, dtype=bool)
    degenerate = None
    bars: _Bars | None = None
    try:
        j0 = jac(x0)
        degenerate = _degenerate(j0, keys, features)
        if degenerate is not None:
            held[[k.key for k in keys].index(degenerate.held)] = True
        starts, note, scanned = _starts(obj, jac, x0, j0, lb, ub, held, keys)
        if note:
            notes.append(note)
        fit, x = _best_fit(obj, jac, starts, lb, ub, held, "linear")
        # A key with gradient at the start may have none where the fit went (the plant no longer
        # fills the volume there): scan it there. One scanned at the start was scanned with the
        # others refitted, which is what a second scan where they went would do again.
        more, again, _ = _starts(obj, jac, x, jac(x, np.flatnonzero(~held)), lb, ub, held | scanned, keys)
        if len(more) > 1:
            second, x2 = _solve(obj, jac, more[1], lb, ub, held, "linear")
            if second.cost < fit.cost:
                fit, x = second, x2
            notes.append(again.replace("at the start", "at the first optimum", 1))
        estimated = [g for g in groups if not g.given]
        if estimated:
            # A key held at its bound (or for a degeneracy) takes no degree of freedom.
            pinned = np.count_nonzero(_bound_sides(x, lb, ub, fit.active_mask)) + int(held.sum())
            _reweight(groups, estimated, obj(x), p - pinned)
        # One file of unknown σ under plain least squares: its weights scale uniformly, the optimum
        # stays where it is (only the Jacobian below sees the new σ).
        uniform = len(estimated) == len(groups) == 1 and loss == "linear"
        if (estimated and not uniform) or loss != "linear":
            fit, x = _best_fit(obj, jac, [x], lb, ub, held, loss)
        if not fit.success:
            warnings.append(f"the fit did not converge: {fit.message}")
        free_cols = np.flatnonzero(~held)
        j = jac(x, free_cols)
        flat = _hardly_depend(j) & ~held
        left = "its initial value"
        if flat.any() and abs(x[flat]).max() > 0:
            # Where the data do not depend on a key, the optimizer's last step is noise: keep its
            # initial value (the others barely move, their Jacobian columns do not see it).
            x = np.where(flat, np.clip(0.0, lb, ub), x)
            if np.any(np.clip(0.0, lb, ub)[flat] != 0.0):
                left = "its initial value, or the bound nearest it"
            j = jac(x, free_cols)
            flat = _hardly_depend(j) & ~held
        # A key the data hardly depend on is reported as that, whatever bound the optimizer left it at.
        sides = np.where(flat | held, 0, _bound_sides(x, lb, ub, fit.active_mask))
        if sides.any():
            # On the bound itself, not 1e-9 inside it where trf stopped: the value written is the bound.
            snapped = _on_bounds(x, sides, lb, ub)
            if np.any(snapped != x):
                x = snapped
                j = jac(x, free_cols)
        bars = _error_bars(obj, jac, x, j, groups, fixed=(sides != 0) | held)
        se_log, corr, ident, why = _uncertainty(
            bars.jac, keys, fixed=(sides != 0) | held, extra=bars.extra, features=features
        )
        why = [w + f" (left at {left})" if "hardly depend on" in w else w for w in why]
        warnings += [_bound_warning(k, side) for k, side in zip(keys, sides, strict=True) if side]
        if degenerate is not None:
            warnings.append(_degenerate_warning(degenerate, obj, x, keys, se_log))
            ident = False
        warnings += why + bars.warnings
        notes += bars.notes
        intervals, one_sided = _intervals(
            obj, jac, x, bars, se_log, keys, fixed=(sides != 0) | held, features=features, bounds=(lb, ub)
        )
        for i, text in one_sided.items():
            se_log[i] = np.inf
            corr[i, :] = corr[:, i] = np.nan
            corr[i, i] = 1.0
            warnings.append(text)
            ident = False
    except KeyboardInterrupt:
        status = "interrupted"
        warnings.append("interrupted (Ctrl-C): the values are the best point so far, without standard errors")
        x = obj.best[1] if obj.best is not None else x0
        se_log, corr, ident, intervals = None, None, False, None
        sides = _bound_sides(x, lb, ub)
        x = _on_bounds(x, sides, lb, ub)
        warnings += [
            _bound_warning(k, side, with_errors=False) for k, side in zip(keys, sides, strict=True) if side
        ]
    values = obj.values(x)
    fitted = obj.scenario_at(x)
    models = [model_of(fitted, ds) for ds in datasets]
    residuals, series = _residual_summary(datasets, models, groups, bars)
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
        notes=notes,
        intervals=intervals,
        error_bars=None if bars is None else bars.method,
    )


def _solve(obj, jac, x: np.ndarray, lb, ub, held: np.ndarray, loss: str, **options: Any):
    """least_squares on the keys not ``held`` from ``x`` (``options`` its own); the result and full vector."""
    idx = np.flatnonzero(~held)

    def full(xf: np.ndarray) -> np.ndarray:
        out = x.copy()
        out[idx] = xf
        return out

    # least_squares asks for the Jacobian where it has just evaluated the residuals (an accepted
    # step): those are its f0, one model evaluation fewer per iteration, the same numbers.
    last: list[tuple[np.ndarray, np.ndarray]] = []

    def residuals(xf: np.ndarray) -> np.ndarray:
        r = obj(full(xf))
        last[:] = [(xf.copy(), r)]
        return r

    def jacobian(xf: np.ndarray) -> np.ndarray:
        f0 = last[0][1] if last and np.array_equal(last[0][0], xf) else None
        return jac(full(xf), idx, f0)[:, idx]

    fit = least_squares(
        residuals,
        x[idx],
        jac=jacobian,
        bounds=(lb[idx], ub[idx]),
        method="trf",
        loss=loss,
        x_scale=FIRST_STEP_LOG,
        **options,
    )
    mask = np.zeros(len(x), dtype=int)
    mask[idx] = fit.active_mask
    fit.active_mask = mask
    return fit, full(fit.x)


def _best_fit(obj, jac, starts, lb, ub, held, loss):
    """:func:`_solve` from every start; the one of least cost."""
    best = None
    for start in starts:
        fit, x = _solve(obj, jac, start, lb, ub, held, loss)
        if best is None or fit.cost < best[0].cost:
            best = (fit, x)
    return best


def _starts(obj, jac, x0, j0, lb, ub, held, keys) -> tuple[list[np.ndarray], str | None, np.ndarray]:
    """The starts of the fit, a note on how they were found, and the keys scanned (a mask).

    A key the data do not depend on at ``x0`` (a volume the nominal plant never fills) would stay
    frozen there, or drift by the noise of its finite difference. Each such key is tried at
    :data:`SCAN_LOG_OFFSETS`, and at each value the keys that have a gradient are refitted (the
    cost's profile, :data:`SCAN_REFIT`): on a plateau the key alone cannot lower the cost when the
    others must move with it (a smaller volume fills only at a larger d_eff). The first start is
    ``x0`` with those keys refitted; the scan's best point is a second where it is lower by more
    than :data:`SCAN_GAIN`. Judged on costs that differ by Δχ² of order one or more, not on the
    size of a Jacobian column's noise, the choice does not turn on the model's last digits.
    """
    frozen = _hardly_depend(j0) & ~held
    if not frozen.any():
        return [x0], None, frozen
    before = obj.evaluations
    hold = held | frozen

    def profile(x: np.ndarray) -> tuple[float, np.ndarray]:
        if hold.all():
            r = obj(x)
            return float(r @ r), x
        fit, refitted = _solve(obj, jac, x, lb, ub, hold, "linear", **SCAN_REFIT)
        return 2.0 * float(fit.cost), refitted

    base, first = profile(x0)
    start = first
    tried = 0
    for k in np.flatnonzero(frozen):
        best = (base, start)
        for off in SCAN_LOG_OFFSETS:
            if not lb[k] < x0[k] + off < ub[k]:
                continue
            trial = start.copy()
            trial[k] = x0[k] + off
            tried += 1
            cost, refitted = profile(trial)
            if cost < best[0] - SCAN_GAIN:
                best = (cost, refitted)
        base, start = best
    names = ", ".join(keys[k].key for k in np.flatnonzero(frozen))
    scanned = obj.evaluations - before
    how = f"a coarse scan of {tried} values, the other keys refitted at each ({scanned} model evaluations)"
    if start is first:
        return (
            [first],
            f"no gradient at the start in {names}: {how} found no better start; fitted from 1 start",
            frozen,
        )
    return (
        [first, start],
        f"no gradient at the start in {names}: {how} gave a second start at {obj._at(start)}; fitted from "
        "2 starts, the better kept",
        frozen,
    )


def _degenerate(j0: np.ndarray, keys: Sequence[FitKey], features: set[str]) -> Degeneracy | None:
    """A known degenerate pair (:data:`.identify.DEGENERACIES`) these data make at the start, or None."""
    if len(keys) < 2:
        return None
    cov = np.linalg.pinv(j0.T @ j0)
    with np.errstate(invalid="ignore", divide="ignore"):
        sd = np.sqrt(np.diag(cov))
        corr = cov / np.outer(sd, sd)
    return degenerate_pair([k.key for k in keys], corr, features, limit=DEGENERATE_CORRELATION)


def _degenerate_warning(d: Degeneracy, obj, x, keys, se_log) -> str:
    """The degeneracy named, the key held, the combination's value and standard error."""
    names = [k.key for k in keys]
    other = d.keys[0] if d.held == d.keys[1] else d.keys[1]
    i = names.index(other)
    value = d.value(obj.scenario_at(x))
    text = (
        f"not identifiable: {d.name}: these data depend on {d.keys[0]} and {d.keys[1]} only through "
        f"{d.formula}; {d.held} is held at its value {obj.values(x)[names.index(d.held)]:.6g} and {other} "
        f"fitted with it, so read the fit as the combination, {value:.4g} {d.unit}"
    )
    if se_log is not None and math.isfinite(se_log[i]):
        h = 1e-4
        up, down = x.copy(), x.copy()
        up[i] += h
        down[i] -= h
        slope = (d.value(obj.scenario_at(up)) - d.value(obj.scenario_at(down))) / (2 * h)
        text += f" ± {abs(slope) * se_log[i]:.2g}"
    return text + f"; to fit both, add {d.separate}"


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
        # The σ of each row relative to the others (1/√n of a binned trace's points, else equal).
        shape = g.sigma / float(np.max(g.sigma))
        res = r[offsets[i] : offsets[i + 1]] * g.sigma / shape  # in the measured unit, per row
        n = len(res)
        dof = n - p * n / total
        s = math.sqrt(float(res @ res) / dof) if dof > 0 else 0.0
        if not s > 0:
            s = float(np.max(g.sigma)) * 1e-6 or 1e-12  # an exact fit: any small σ
        g.sigma = s * shape


def _hardly_depend(jac: np.ndarray) -> np.ndarray:
    """Per key: the data hardly depend on it, even alone (the others held) it is not known to a factor e."""
    with np.errstate(divide="ignore"):
        alone = 1.0 / np.sqrt(np.einsum("ij,ij->j", jac, jac))
    return ~(alone <= MAX_LOG_STD_ERROR)


@dataclass
class _GroupFit:
    """Goodness of fit of one measured column: the noise it was judged against and what it did."""

    noise: float | None
    source: str
    reduced_chi2: float | None
    tau: float
    inflation: float


@dataclass
class _Bars:
    """What the error bars of a fit rest on: the inflated Jacobian, extra covariance, their story."""

    jac: np.ndarray
    extra: np.ndarray | None
    groups: list[_GroupFit]
    warnings: list[str]
    notes: list[str]
    method: str
    #: Per row: the factor each residual's variance was inflated by.
    inflation: np.ndarray


def _slices(groups: list[_Group]) -> list[slice]:
    offsets = np.cumsum([0] + [len(g.sigma) for g in groups])
    return [slice(int(a), int(b)) for a, b in itertools.pairwise(offsets)]


def _error_bars(obj, jac, x, j, groups: list[_Group], *, fixed: np.ndarray) -> _Bars:
    """The Jacobian behind the standard errors, with what the data cannot know folded in.

    - **misfit**: per measured column, the reduced χ² of its weighted residuals; above 1 the
      column's σ is taken as √χ²·σ (its share of the covariance inflated by χ², as curve_fit does
      without ``absolute_sigma``), and beyond :data:`MISFIT_RATIO` a warning gives both numbers;
    - **correlated residuals** (a trace): the autocorrelation time τ of the column's residuals; its
      variance grows by τ (an effective sample size n/τ);
    - **drive edges** known only to a logger's sample interval Δ: the replayed edges sit mid-way
      between the samples; a uniform ±Δ/2 shift of all rising and of all falling edges (the timer's
      phase against the logger's grid) is propagated into the covariance through the Jacobian of
      the residuals in the two shifts.
    """
    r = obj(x)
    free = ~fixed
    p_free = int(free.sum())
    slices = _slices(groups)
    measured = sum(len(g.sigma) for g in groups if g.source != "penalty")
    inflation = np.ones(r.size)
    stats, warnings, notes = [], [], []
    for g, sl in zip(groups, slices, strict=True):
        n = sl.stop - sl.start
        if g.source == "penalty":
            stats.append(_GroupFit(None, g.source, None, 1.0, 1.0))
            continue
        chi2 = reduced_chi2(r[sl], n - p_free * n / measured if measured else n)
        tau = autocorrelation_time(r[sl]) if g.ds.spec.ordered else 1.0
        factor = max(chi2, 1.0) * tau
        inflation[sl] = factor
        # σ of one row (a binned trace's points have σ/√n).
        counts = 1.0 if g.ds.counts is None else g.ds.counts
        noise = float(np.sqrt(np.mean(g.sigma**2 * counts)))
        stats.append(_GroupFit(noise, g.source, chi2, tau, factor))
        rule = COLUMNS.get(g.column)
        unit = f" {rule.unit}" if rule is not None and rule.unit else ""
        where = f"{os.path.basename(g.ds.path)} {g.column}"
        # The residuals' rms per row in the measured unit (a binned trace's points scaled back).
        rms = math.sqrt(float(r[sl] @ r[sl]) / n) * noise
        if g.source in ("stated", "scatter") and rms > MISFIT_RATIO * noise:
            told = "stated" if g.source == "stated" else "from the data's own scatter"
            warnings.append(
                f"misfit: the model does not fit these data to their noise: {where} rms "
                f"{rms:.3g}{unit} against {noise:.3g}{unit} ({told}); its share of "
                f"the standard errors is inflated by √χ² = {math.sqrt(chi2):.3g}, as curve_fit does "
                "without absolute_sigma"
            )
        if tau > 1.5:
            notes.append(
                f"correlated residuals in {where}: autocorrelation time {tau:.3g} rows, an effective "
                f"sample size of {n / tau:.0f} of {n}; its share of the standard errors is widened by "
                f"√τ = {math.sqrt(tau):.3g}"
            )
    jw = j / np.sqrt(inflation)[:, None]
    extra = _edge_covariance(obj, x, jw, groups, slices, inflation, free, notes)
    method = (
        "±SE from (JᵀJ)⁻¹ of the weighted residuals (σ stated, else from the data's scatter, else from "
        "the residuals), each column's share inflated by its reduced χ² where above 1 (as curve_fit "
        "without absolute_sigma) and by its residuals' autocorrelation time; drive edges known to a "
        "logger's sample interval propagated as a uniform shift; profile-likelihood intervals where "
        "the cost is not quadratic within ±2 SE"
    )
    return _Bars(jw, extra, stats, warnings, notes, method, inflation)


def _edge_covariance(obj, x, jw, groups, slices, inflation, free, notes) -> np.ndarray | None:
    """Covariance (log parameters) from drive edges known only to a logger's interval, or None."""
    datasets = [ds for ds in obj.datasets if ds.edge_resolution_s is not None]
    if not datasets or not free.any():
        return None
    cols, variances = [], []
    obj.track = False
    try:
        for ds in datasets:
            delta = ds.edge_resolution_s
            for side in (0, 1):
                shifted = []
                for sign in (1.0, -1.0):
                    shift = [0.0, 0.0]
                    shift[side] = sign * delta / 2
                    ds.edge_shift_s = (shift[0], shift[1])
                    shifted.append(obj(x))
                ds.edge_shift_s = (0.0, 0.0)
                cols.append((shifted[0] - shifted[1]) / delta / np.sqrt(inflation))
                variances.append(delta**2 / 12.0)
    finally:
        obj.track = True
    jd = np.column_stack(cols)
    jf = jw[:, free]
    b = np.linalg.pinv(jf.T @ jf) @ jf.T @ jd
    extra_free = b @ np.diag(variances) @ b.T
    extra = np.zeros((len(x), len(x)))
    extra[np.ix_(free, free)] = extra_free
    names = ", ".join(os.path.basename(ds.path) for ds in datasets)
    notes.append(
        f"drive edges of {names} known to the logger's sample interval "
        f"({', '.join(f'{ds.edge_resolution_s:g} s' for ds in datasets)}): replayed mid-way between samples, "
        "their uniform ±half-interval shift propagated into the standard errors"
    )
    return extra


def _intervals(
    obj, jac, x, bars: _Bars, se_log, keys, *, fixed, features: set[str], bounds
) -> tuple[list[dict[str, Any]], dict[int, str]]:
    """Per key: a 95 % interval, ±2 SE where the cost is quadratic there, else by profile likelihood.

    The check: the cost (with the inflated weights) at ±2 SE along the key's linearised profile
    (the others moved by their regression on it) should rise by 4; where it rises by more than
    :data:`PROFILE_TOLERANCE` more or less on either side, the interval is where the cost along
    that path rises by 4 (Δχ² = 4), widened by the share of the edges' propagated variance.
    """
    out: list[dict[str, Any]] = []
    free = np.flatnonzero(~fixed)
    jf = bars.jac[:, free]
    cov = np.linalg.pinv(jf.T @ jf) if free.size else np.zeros((0, 0))
    weight = 1.0 / np.sqrt(bars.inflation)

    def cost(xx: np.ndarray) -> float:
        r = obj(xx) * weight
        return float(r @ r)

    values = obj.values(x)
    base = None
    one_sided: dict[int, str] = {}
    for i in range(len(keys)):
        if fixed[i] or se_log is None or not math.isfinite(se_log[i]):
            out.append({"low": None, "high": None, "method": None})
            continue
        lin = (float(values[i] * (1 - 2 * se_log[i])), float(values[i] * (1 + 2 * se_log[i])))
        f = int(np.flatnonzero(free == i)[0])
        direction = np.zeros(len(x))
        direction[free] = cov[:, f] / cov[f, f]
        sd = math.sqrt(cov[f, f])
        if base is None:
            base = cost(x)
        # The key alone (the others held), ±2 of its conditional SD: a quadratic cost rises by 4 on
        # both sides. Where one side hardly rises, the data bound the key from the other side only
        # (a volume seen only when the hopper runs empty): no standard error describes that.
        axis = np.zeros(len(x))
        axis[i] = 1.0 / math.sqrt(float(jf[:, f] @ jf[:, f]))
        alone = [cost(x + sgn * 2 * axis) - base for sgn in (1.0, -1.0)]
        # And a factor e^±0.5 away: a side where the data do not exclude that at 3σ (Δχ² < 9) is
        # not bounded by them (a well determined key rises by (0.5/SE)², thousands, there).
        far = [_far_rise(obj, jac, x, i, sgn * FAR_LOG, free, bounds, weight, base) for sgn in (1.0, -1.0)]
        if max(far) >= FAR_CHI2 > min(far):
            alone = [a if f >= FAR_CHI2 else 0.0 for a, f in zip(alone, far, strict=True)]
        if min(alone) < ONE_SIDED_SHARE * max(alone):
            flat, steep = ("above", "below") if alone[0] < alone[1] else ("below", "above")
            one_sided[i] = (
                f"not identifiable: the data bound {keys[i].key} only from {steep}: the cost hardly "
                f"changes {flat} {values[i]:.6g} {keys[i].unit} (Δχ² {min(far):.2g} against "
                f"{max(far):.2g} a factor {math.exp(FAR_LOG):.2g} either side); it has no standard error, "
                "read it as "
                f"{'a lower' if flat == 'above' else 'an upper'} limit; "
                f"{advice(keys[i].key, features)}"
            ).replace("  ", " ")
            out.append({"low": None, "high": None, "method": None})
            continue
        rises = [cost(x + sgn * 2 * sd * direction) - base for sgn in (1.0, -1.0)]
        if all(abs(rise / 4.0 - 1.0) <= PROFILE_TOLERANCE for rise in rises):
            out.append({"low": lin[0], "high": lin[1], "method": "±2 SE"})
            continue
        widen = se_log[i] / sd if sd > 0 else 1.0
        ends = []
        for sgn in (1.0, -1.0):
            path = sgn * direction

            def rise(t: float, path=path, base=base) -> float:
                return cost(x + t * path) - base - 4.0

            step = _profile_end(rise, 2 * sd)
            ends.append(x[i] + sgn * step * widen)
        lo, hi = sorted(float(obj.initial[i] * math.exp(e)) for e in ends)
        out.append({"low": lo, "high": hi, "method": "profile likelihood"})
    return out, one_sided


def _far_rise(obj, jac, x, i, step, free, bounds, weight, base) -> float:
    """Δχ² (inflated weights) with key ``i`` moved by ``step`` in log: held others, else a profile.

    The others stay at their fitted values where the data still depend on key ``i`` there (a
    quadratic or kinked cost rises far more than :data:`FAR_CHI2` and the check is one evaluation);
    where they do not (a plateau, :func:`_hardly_depend` of its Jacobian column), the plateau's
    height is a profile's: the other keys fitted again with key ``i`` held, at each phase of
    :data:`EDGE_PHASES` of the drive edges known only to a logger's interval, the least kept
    (see :data:`FAR_CHI2`). Its cost: one fit of the others per phase (9 with a logged drive).
    """
    xx = x.copy()
    xx[i] += step
    r = obj(xx) * weight
    held_rise = float(r @ r) - base
    if held_rise < FAR_CHI2:
        return held_rise
    column = jac(xx, [i])[:, i] * weight
    if not _hardly_depend(column[:, None])[0]:
        return held_rise
    others = np.array([k for k in free if k != i], dtype=int)
    logged = [ds for ds in obj.datasets if ds.edge_resolution_s is not None]
    rises = [held_rise]
    obj.track = False  # a profile point is no point of the fit (Ctrl-C keeps the fit's best)
    try:
        # The others fitted again at each phase of the edges (the phase and the others interact:
        # a later drive-off fills the hopper more, as a larger d_eff does, so one fit per phase).
        for phase in itertools.product(EDGE_PHASES, repeat=2) if logged else [(0.0, 0.0)]:
            _shift_edges(logged, phase)
            fitted = _refit(obj, jac, xx, others, bounds, weight)
            rises.append(_cost_at(obj, fitted, weight, logged, phase) - base)
    finally:
        _shift_edges(logged, (0.0, 0.0))
        obj.track = True
    return min(rises)


def _refit(obj, jac, x, others: np.ndarray, bounds, weight) -> np.ndarray:
    """``x`` with the keys ``others`` fitted again (inflated weights), the rest held; as is if none."""
    if others.size == 0:
        return x
    lb, ub = bounds

    def full(xf: np.ndarray) -> np.ndarray:
        out = x.copy()
        out[others] = xf
        return out

    fit = least_squares(
        lambda xf: obj(full(xf)) * weight,
        x[others],
        jac=lambda xf: jac(full(xf), others)[:, others] * weight[:, None],
        bounds=(lb[others], ub[others]),
        method="trf",
        x_scale=FIRST_STEP_LOG,
    )
    return full(fit.x)


def _shift_edges(datasets, phase: tuple[float, float]) -> None:
    """Every rising and every falling edge of ``datasets`` moved by its share of the logger's interval."""
    for ds in datasets:
        ds.edge_shift_s = (phase[0] * ds.edge_resolution_s, phase[1] * ds.edge_resolution_s)


def _cost_at(obj, x, weight, datasets, phase) -> float:
    """The inflated cost at ``x`` with the drive edges of ``datasets`` at ``phase``."""
    _shift_edges(datasets, phase)
    r = obj(x) * weight
    return float(r @ r)


def _profile_end(g: Callable[[float], float], guess: float) -> float:
    """Where g (Δcost − 4 along a path) crosses 0 beyond 0, from a first guess; inf if it never does."""
    lo, hi = 0.0, guess
    for _ in range(12):
        if g(hi) >= 0:
            break
        lo, hi = hi, 2.0 * hi
    else:
        return math.inf
    return float(brentq(g, lo, hi, xtol=1e-3 * guess, maxiter=30))


def _uncertainty(
    jac: np.ndarray,
    keys: Sequence[FitKey],
    *,
    fixed: np.ndarray | None = None,
    extra: np.ndarray | None = None,
    features: set[str] | None = None,
) -> tuple[np.ndarray, np.ndarray, bool, list[str]]:
    """:func:`_free_uncertainty` of the keys not ``fixed`` (at a bound); NaN (null) for the fixed ones.

    A fixed key is held where it is, as in the reduced problem of a bound-constrained fit: the
    others' covariance is (J_freeᵀJ_free)⁻¹ (+ ``extra``), their correlations with it NaN (its
    diagonal 1), and ``identifiable`` is false (a key at its bound is not identified by the data).
    """
    p = len(keys)
    fixed = np.zeros(p, dtype=bool) if fixed is None else np.asarray(fixed, dtype=bool)
    free = np.flatnonzero(~fixed)
    se = np.full(p, np.nan)
    corr = np.full((p, p), np.nan)
    np.fill_diagonal(corr, 1.0)
    if free.size == 0:
        return se, corr, False, []
    se_free, corr_free, ident, why = _free_uncertainty(
        jac[:, free],
        [keys[i] for i in free],
        extra=None if extra is None else extra[np.ix_(free, free)],
        features=features or set(),
    )
    se[free] = se_free
    corr[np.ix_(free, free)] = corr_free
    return se, corr, ident and not fixed.any(), why


def _free_uncertainty(
    jac: np.ndarray,
    keys: Sequence[FitKey],
    *,
    extra: np.ndarray | None = None,
    features: set[str] = frozenset(),
) -> tuple[np.ndarray, np.ndarray, bool, list[str]]:
    """Log-space standard errors and correlation from (JᵀJ)⁻¹ (+ ``extra``); do the data tell them apart."""
    names = [k.key for k in keys]
    jtj = jac.T @ jac
    eig = np.linalg.eigvalsh(jtj)
    cond = math.inf if eig[0] <= 0 else float(eig[-1] / eig[0])
    cov = np.linalg.pinv(jtj)
    if extra is not None:
        cov = cov + extra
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
            f"{advice(n, features)}"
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
        hint = advice(b, features) if b in ADVICE else advice(a, features)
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


def _residual_summary(
    datasets, models, groups, bars: _Bars | None
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Per file and measured column: kind, n, rms of fitted − measured in the column's unit, and its fit.

    A file that measures two quantities (a gap velocity and an outlet mass flow, say) has one
    entry for each, named by ``column``: their units differ, so one rms of both would mean
    nothing. Bridging observations: the rms of the margins on the wrong side of b_min, in m.
    ``noise`` is the σ the column was judged against (``noise_from``: stated, scatter, residuals
    or penalty), ``reduced_chi2`` its reduced χ², ``effective_n`` its rows over the residuals'
    autocorrelation time.
    """
    out, series = [], []
    fits = iter(bars.groups) if bars is not None else None
    by_group = {(id(g.ds), g.column): g for g in groups}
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
            gf = next(fits) if fits is not None else None
            g = by_group[(id(ds), m)]
            out.append(
                {
                    "file": ds.path,
                    "kind": ds.kind,
                    "n": ds.n if ds.rows is None else ds.rows,
                    "rms": rms,
                    "column": m,
                    "noise": None if gf is None else gf.noise,
                    "noise_from": g.source,
                    "reduced_chi2": None if gf is None else gf.reduced_chi2,
                    "effective_n": None if gf is None or gf.noise is None else ds.n / gf.tau,
                    "points": ds.n,
                }
            )
    return out, series


def model_of(scenario: Scenario, ds: DataSet) -> dict[str, np.ndarray]:
    """The model's values of every measured column of ``ds`` (bridging: the margin b − b_min, m)."""
    return ds.spec.model(scenario, ds)


__all__ = ["BOUND_RTOL", "LOSSES", "MAX_CONDITION", "MAX_CORRELATION", "calibrate", "model_of"]
