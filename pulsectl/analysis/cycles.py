"""A pulse schedule's cycles from start-up to steady cycling: per-cycle peaks, the Ψ_max limit, throughput.

Every evaluator answers the same question for a schedule (t_op, t_idle): start
with the volume below the gap empty (Ψ = 0), the drive off and a silo that does
not run empty; run the drive for t_op, idle it for t_idle, again and again.
What is the peak Ψ of each cycle, does every cycle keep Ψ <= psi_max, and what
do the steady cycles discharge on average?

- :func:`instant_cycles`, closed form for instant switching (0 s ramps): Ψ rises
  at (ṁ_I − ṁ_II)/(ρ_b·V) for t_op and falls at ṁ_II/(ρ_b·V) for t_idle
  (Eq. 32), bounded at 0 and 1; numpy, broadcast over arrays of schedules and
  parameter samples.
- :class:`RampCycleMap`, semi-analytic with the drive's linear ramps: between
  the frequencies where ṁ_I(f) − ṁ_II(f) changes sign, Ψ moves one way only, so
  the exact masses of each piece (:meth:`plant_model.flows.FlowModel.ramp_integral`,
  which do not depend on Ψ) and the two bounds give the cycle exactly.
- :func:`plant_cycles`, the event-driven plant (:class:`plant_model.plant.HopperPlant`
  driven by :class:`pulsectl.control.controller.PulseController`, as ``pulsectl simulate``
  runs them): the reference the other two are tested against.

Steady cycling and the start-up
-------------------------------
The flows do not depend on Ψ except at its bounds, so a cycle that touches
neither Ψ = 0 nor Ψ = 1 moves the start of the next cycle by a fixed Δ: the
volume ratchets up (or down) linearly until a bound is touched. The first two
evaluators carry such a drift forward in one step (``skipped_cycles``) instead
of simulating every cycle of it, so a ratchet of 0.001 per cycle is found to
fill the volume; the plant path simulates each cycle up to ``max_cycles``.
A schedule is steady once Ψ at the start of a cycle repeats within
:data:`REPEAT_TOL`; slower drifts are taken as steady (documented tolerance).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import simpy
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import brentq

from plant_model.flows import FlowModel
from plant_model.plant import PSI_TOL, HopperPlant, PlantConfig, PlantInputs
from pulsectl.control.controller import PulseController
from pulsectl.control.link import InProcessLink, control_loop
from pulsectl.errors import PulsectlError
from pulsectl.scenario.settings import UNCERTAIN_PARAMETERS

__all__ = [
    "FEASIBLE_TOL",
    "METHODS",
    "REPEAT_TOL",
    "CycleResult",
    "EvaluationError",
    "RampCycleMap",
    "evaluate_elements",
    "evaluate_schedules",
    "instant_cycles",
    "plant_cycles",
    "with_parameters",
]

#: Ψ at the start of a cycle that repeats within this is steady cycling.
REPEAT_TOL = 1e-9
#: A cycle keeps the limit where its peak is <= psi_max + FEASIBLE_TOL.
FEASIBLE_TOL = 1e-9
#: Default bound on the cycles evaluated (closed form and ramp map; drifts are carried forward).
MAX_CYCLES = 200
#: Default bound on the cycles the event-driven plant simulates.
MAX_PLANT_CYCLES = 60
#: The evaluators, by name.
METHODS = ("instant", "ramp-map", "plant")
#: Why an evaluation ended: steady cycling below Ψ = 1, steady cycling with the
#: volume full (the gap throttled, region II), or no steady cycle within max_cycles.
STATUSES = ("steady", "full", "max_cycles")


class EvaluationError(PulsectlError, ValueError):
    """A schedule or evaluator that cannot be evaluated (bad times, instant switching with ramps)."""


@dataclass(frozen=True)
class CycleResult:
    """Cycles of schedules from start-up to steady cycling; arrays of the broadcast shape S.

    Attributes
    ----------
    t_op_s, t_idle_s : ndarray, shape S
        The schedules, in s.
    psi_max : float
        The limit the peaks are held to.
    peaks : ndarray, shape (n, *S)
        Peak Ψ of each cycle evaluated (after a schedule is steady: its steady
        peak); cycles carried forward in a drift are not listed (``skipped_cycles``).
    max_psi : ndarray, shape S
        The largest Ψ of all cycles from start-up to steady cycling.
    steady_max_psi : ndarray, shape S
        Peak Ψ of the steady cycle (NaN where none was reached).
    mean_throughput_kg_s : ndarray, shape S
        Mean discharge of the steady cycle, mass out over t_op + t_idle (NaN where none).
    cycles : ndarray of int, shape S
        Cycles up to and including the first steady one (skipped ones counted).
    skipped_cycles : ndarray of int, shape S
        Cycles of a linear drift carried forward in one step.
    status : ndarray of str, shape S
        One of :data:`STATUSES`.
    """

    t_op_s: NDArray[np.float64]
    t_idle_s: NDArray[np.float64]
    psi_max: float
    peaks: NDArray[np.float64]
    max_psi: NDArray[np.float64]
    steady_max_psi: NDArray[np.float64]
    mean_throughput_kg_s: NDArray[np.float64]
    cycles: NDArray[np.int64]
    skipped_cycles: NDArray[np.int64]
    status: NDArray[np.str_]

    @property
    def feasible(self) -> NDArray[np.bool_]:
        """Every cycle from start-up keeps Ψ <= psi_max (and a steady cycle was reached)."""
        return (self.max_psi <= self.psi_max + FEASIBLE_TOL) & (self.status != "max_cycles")

    @property
    def margin(self) -> NDArray[np.float64]:
        """psi_max − max Ψ: > 0 below the limit."""
        return self.psi_max - self.max_psi

    @classmethod
    def from_fields(cls, t_op_s, t_idle_s, psi_max: float, shape: tuple[int, ...], fields) -> CycleResult:
        """A result of the schedules' shape ``shape`` from flat or shaped arrays: ``fields`` maps
        ``peaks`` (cycles first) and every name of :data:`SCHEDULE_FIELDS` to its values."""
        peaks = np.asarray(fields["peaks"])
        return cls(
            t_op_s=np.broadcast_to(t_op_s, shape).astype(float),
            t_idle_s=np.broadcast_to(t_idle_s, shape).astype(float),
            psi_max=float(psi_max),
            peaks=peaks.reshape((peaks.shape[0], *shape)),
            **{name: np.asarray(fields[name]).reshape(shape) for name in SCHEDULE_FIELDS},
        )

    def fields(self) -> dict[str, np.ndarray]:
        """``peaks`` and the :data:`SCHEDULE_FIELDS`, by name."""
        return {"peaks": self.peaks, **{name: getattr(self, name) for name in SCHEDULE_FIELDS}}

    def reshape(self, shape: tuple[int, ...]) -> CycleResult:
        """The same schedules in the shape ``shape`` (peaks keep their leading cycle axis)."""
        return CycleResult.from_fields(
            self.t_op_s.reshape(shape), self.t_idle_s.reshape(shape), self.psi_max, shape, self.fields()
        )


#: The fields of a :class:`CycleResult` with one value per schedule (``peaks`` has one per cycle too).
SCHEDULE_FIELDS = ("max_psi", "steady_max_psi", "mean_throughput_kg_s", "cycles", "skipped_cycles", "status")


# --------------------------------------------------------------------------- the cycle core


def _run_segments(psi, masses_in, masses_out, capacity):
    """One cycle through its pieces, each with a constant sign of ṁ_I − ṁ_II.

    psi: Ψ at the start, shape (E,); masses_in/out: gap and outlet masses the
    bottlenecks can pass in each piece, shape (P, E); capacity ρ_b·V, (E,).
    Returns Ψ at the end, the cycle's peak and trough, the mass discharged, and
    whether a bound held Ψ in some piece (then the next cycle does not simply shift).
    """
    peak = psi.copy()
    trough = psi.copy()
    out = np.zeros_like(psi)
    touched = np.zeros(psi.shape, dtype=bool)
    for g, o in zip(masses_in, masses_out, strict=True):
        x = psi + (g - o) / capacity
        filling = g >= o
        new = np.where(filling, np.minimum(x, 1.0), np.maximum(x, 0.0))
        new = np.where(new <= PSI_TOL, 0.0, np.where(new >= 1.0 - PSI_TOL, 1.0, new))
        # Filling (or throttled at Ψ = 1): the outlet passes o. Draining (or passing at Ψ = 0):
        # the outlet passes what the gap brings plus what the volume loses.
        out += np.where(filling, o, g + capacity * (psi - new))
        touched |= np.where(filling, (g > o) & (x >= 1.0 - PSI_TOL), (g < o) & (x <= PSI_TOL))
        peak = np.maximum(peak, new)
        trough = np.minimum(trough, new)
        psi = new
    return psi, peak, trough, out, touched


def _iterate(
    segments: Callable[[int], tuple[np.ndarray, np.ndarray, np.ndarray]],
    capacity: np.ndarray,
    period: np.ndarray,
    max_cycles: int,
) -> dict[str, np.ndarray]:
    """Cycles from Ψ = 0 until each element repeats; ``segments(n)`` gives cycle n's pieces.

    ``segments(n)`` returns (masses_in, masses_out, same) with ``same`` true where
    the drive's frequency at the start of cycle n + 1 equals that of cycle n (the
    pieces then repeat).
    """
    n_elem = capacity.shape[0]
    psi = np.zeros(n_elem)
    done = np.zeros(n_elem, dtype=bool)
    max_psi = np.zeros(n_elem)
    steady_peak = np.full(n_elem, np.nan)
    throughput = np.full(n_elem, np.nan)
    cycles = np.zeros(n_elem, dtype=np.int64)
    skipped = np.zeros(n_elem, dtype=np.int64)
    peaks: list[np.ndarray] = []
    for n in range(max_cycles):
        masses_in, masses_out, same = segments(n)
        end, peak, trough, out, touched = _run_segments(psi, masses_in, masses_out, capacity)
        active = ~done
        peaks.append(np.where(done, steady_peak, peak))
        max_psi = np.where(active, np.maximum(max_psi, peak), max_psi)
        delta = end - psi
        repeat = active & same & (np.abs(delta) <= REPEAT_TOL)
        steady_peak = np.where(repeat, peak, steady_peak)
        throughput = np.where(repeat, out / period, throughput)
        cycles = np.where(repeat, n + 1 + skipped, cycles)
        done |= repeat
        # A cycle that no bound held shifts the next one by delta: carry the drift forward
        # to just before the cycle that reaches a bound.
        drift = active & ~repeat & same & ~touched
        with np.errstate(divide="ignore", invalid="ignore"):
            k_up = np.where(drift & (delta > 0.0), np.floor((1.0 - peak) / delta) - 1.0, 0.0)
            k_down = np.where(drift & (delta < 0.0), np.floor(trough / -delta) - 1.0, 0.0)
        k = np.maximum(np.maximum(k_up, k_down), 0.0)
        k = np.minimum(k, 1e12)
        end = np.where(k > 0.0, end + k * delta, end)
        skipped = skipped + k.astype(np.int64)
        psi = np.clip(end, 0.0, 1.0)
        if done.all():
            break
    if len(peaks) and (~done).any():
        cycles = np.where(done, cycles, len(peaks) + skipped)
    status = np.where(~done, "max_cycles", np.where(steady_peak >= 1.0 - PSI_TOL, "full", "steady"))
    return {
        "peaks": np.array(peaks) if peaks else np.zeros((0, n_elem)),
        "max_psi": max_psi,
        "steady_max_psi": steady_peak,
        "mean_throughput_kg_s": throughput,
        "cycles": cycles,
        "skipped_cycles": skipped,
        "status": status,
    }


def _check_times(t_op, t_idle) -> None:
    bad_op = ~(np.isfinite(t_op) & (t_op > 0.0))
    if bad_op.any():
        raise EvaluationError(
            f"t_op must be finite and > 0 s, got {float(np.asarray(t_op)[bad_op].flat[0])!r} s"
        )
    bad_idle = ~(np.isfinite(t_idle) & (t_idle >= 0.0))
    if bad_idle.any():
        value = float(np.asarray(t_idle)[bad_idle].flat[0])
        raise EvaluationError(f"t_idle must be finite and >= 0 s, got {value!r} s")


def _check_psi_max(psi_max: float) -> None:
    if not 0.0 < psi_max <= 1.0:
        raise EvaluationError(f"psi_max must be in (0, 1], got {psi_max!r}")


# --------------------------------------------------------------------------- (a) closed form


def instant_cycles(
    t_op_s: ArrayLike,
    t_idle_s: ArrayLike,
    *,
    gap_flow_kg_s: ArrayLike,
    outlet_flow_kg_s: ArrayLike,
    capacity_kg: ArrayLike,
    idle_gap_flow_kg_s: ArrayLike = 0.0,
    idle_outlet_flow_kg_s: ArrayLike | None = None,
    psi_max: float = 0.8,
    max_cycles: int = MAX_CYCLES,
) -> CycleResult:
    """Cycles of schedules with instant switching, closed form (Eq. 32 bounded at Ψ = 0 and 1).

    During t_op Ψ moves at (ṁ_I − ṁ_II)/(ρ_b·V), during t_idle at
    (ṁ_I,idle − ṁ_II,idle)/(ρ_b·V); at Ψ = 1 the gap is throttled to the outlet,
    at Ψ = 0 the outlet passes what the gap brings.

    Parameters
    ----------
    t_op_s, t_idle_s : array_like
        Operation (> 0) and idle (>= 0) times, in s.
    gap_flow_kg_s, outlet_flow_kg_s : array_like
        ṁ_I and ṁ_II with the drive running (Eqs. 27, 28), in kg/s.
    capacity_kg : array_like
        ρ_b·V_hopper, the mass of the full volume below the gap, in kg; > 0.
    idle_gap_flow_kg_s : array_like
        ṁ_I with the drive off, in kg/s (0: the gap bridges at rest).
    idle_outlet_flow_kg_s : array_like, optional
        ṁ_II with the drive off, in kg/s; default ``outlet_flow_kg_s`` (the
        outlet keeps flowing, as Eq. 34 assumes).
    psi_max : float
        The limit, in (0, 1].
    max_cycles : int
        Bound on the cycles evaluated (drifts are carried forward, see the module).

    Returns
    -------
    CycleResult
        Arrays of the broadcast shape of all inputs.

    Examples
    --------
    The Eqs. 33-34 schedule of the paper's 30 s / 60 s pair (ṁ_I = 3·ṁ_II, docs/model.md §7.1) fills
    to Ψ_max and empties exactly, at the mean throughput ṁ_II; a shorter idle fills the volume within cycles:

    >>> r = instant_cycles([30.0, 30.0], [60.0, 50.0], gap_flow_kg_s=1.5, outlet_flow_kg_s=0.5,
    ...                    capacity_kg=37.5)
    >>> r.max_psi.round(6).tolist(), r.mean_throughput_kg_s.round(6).tolist(), r.status.tolist()
    ([0.8, 1.0], [0.5, 0.5], ['steady', 'full'])
    """
    _check_psi_max(psi_max)
    idle_out = outlet_flow_kg_s if idle_outlet_flow_kg_s is None else idle_outlet_flow_kg_s
    arrays = np.broadcast_arrays(
        *(
            np.asarray(a, dtype=float)
            for a in (
                t_op_s,
                t_idle_s,
                gap_flow_kg_s,
                outlet_flow_kg_s,
                capacity_kg,
                idle_gap_flow_kg_s,
                idle_out,
            )
        )
    )
    shape = arrays[0].shape
    t_op, t_idle, g, o, cap, g_idle, o_idle = (a.ravel() for a in arrays)
    _check_times(t_op, t_idle)
    if not np.all(cap > 0.0):
        raise EvaluationError(f"capacity_kg must be > 0, got {np.min(cap)!r}")
    flows = np.stack([g, o, g_idle, o_idle])
    if not (np.all(np.isfinite(flows)) and np.all(flows >= 0.0)):
        raise EvaluationError("flows must be finite and >= 0 kg/s")
    masses_in = np.stack([g * t_op, g_idle * t_idle])
    masses_out = np.stack([o * t_op, o_idle * t_idle])
    same = np.ones(t_op.shape, dtype=bool)
    raw = _iterate(lambda n: (masses_in, masses_out, same), cap, t_op + t_idle, max_cycles)
    return CycleResult.from_fields(arrays[0], arrays[1], psi_max, shape, raw)


# --------------------------------------------------------------------------- (c) ramp cycle map


class _SampleRamps:
    """One parameter set's flows along the drive's ramps, for :class:`RampCycleMap`."""

    def __init__(self, inputs: PlantInputs, n_scan: int = 129) -> None:
        drive = inputs.drive
        self.flows = inputs.flow_model()
        self.capacity = self.flows.capacity_kg
        self.f_nom = drive.frequency_hz
        self.ramp_up_s = drive.ramp_up_s
        self.ramp_down_s = drive.ramp_down_s
        self.rate_up = math.inf if drive.ramp_up_s == 0.0 else self.f_nom / drive.ramp_up_s
        self.rate_down = math.inf if drive.ramp_down_s == 0.0 else self.f_nom / drive.ramp_down_s
        self.g_nom, self.o_nom = self.flows.flows_at(self.f_nom)
        self.g_off, self.o_off = self.flows.flows_at(0.0)
        self.crossings = self._crossings(n_scan)
        self._antiderivatives: dict[tuple[str, float], float] = {}

    def _net(self, f):
        return self.flows.gap_flow(f) - self.flows.outlet_flow(f)

    def _crossings(self, n_scan: int) -> list[float]:
        """Frequencies in (0, f_nom) where ṁ_I(f) − ṁ_II(f) changes sign."""
        extra = [x for x in (self.flows.gap_open_hz, self.flows.outlet_open_hz) if 0.0 < x < self.f_nom]
        f = np.unique(np.concatenate([np.linspace(0.0, self.f_nom, n_scan), extra]))
        r = self._net(f)
        sign = np.sign(r)
        out: list[float] = []
        last_i, last_s = None, 0.0
        for i, s in enumerate(sign):
            if s == 0.0:
                continue
            if last_i is not None and s != last_s:
                lo, hi = f[last_i], f[i]
                out.append(float(brentq(lambda x: float(self._net(x)), lo, hi, xtol=1e-13, rtol=1e-15)))
            last_i, last_s = i, s
        return out

    def antiderivative(self, which: str, f: float) -> float:
        """∫_0^f ṁ(φ) dφ of the gap or the outlet, in kg·Hz/s (memoised)."""
        key = (which, float(f))
        hit = self._antiderivatives.get(key)
        if hit is None:
            hit = self.flows.ramp_integral(which, 0.0, float(f), float(f)) if f > 0.0 else 0.0
            if len(self._antiderivatives) < 10_000:
                self._antiderivatives[key] = hit
        return hit

    def ramp(self, f_a: float, f_b: float, rate: float) -> list[tuple[float, float]]:
        """(gap mass, outlet mass) of each piece of a linear ramp f_a -> f_b at ``rate`` Hz/s."""
        if f_a == f_b or not math.isfinite(rate):
            return []
        lo, hi = min(f_a, f_b), max(f_a, f_b)
        points = [lo, *(c for c in self.crossings if lo < c < hi), hi]
        if f_a > f_b:
            points.reverse()
        pieces = []
        for a, b in itertools.pairwise(points):
            pieces.append(
                (
                    abs(self.antiderivative("gap", b) - self.antiderivative("gap", a)) / rate,
                    abs(self.antiderivative("outlet", b) - self.antiderivative("outlet", a)) / rate,
                )
            )
        return pieces

    def standard_pieces(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Masses of the full ramp up (0 -> f_nom) and down (f_nom -> 0), piece by piece."""
        up = self.ramp(0.0, self.f_nom, self.rate_up)
        down = self.ramp(self.f_nom, 0.0, self.rate_down)
        n = len(self.crossings) + 1
        up_g, up_o, dn_g, dn_o = (np.zeros(n) for _ in range(4))
        for i, (g, o) in enumerate(up):
            up_g[i], up_o[i] = g, o
        for i, (g, o) in enumerate(down):
            dn_g[i], dn_o[i] = g, o
        return up_g, up_o, dn_g, dn_o

    def cycle_pieces(self, f_start: float, t_op: float, t_idle: float) -> tuple[list, float]:
        """The pieces of a cycle that starts at drive frequency ``f_start``, and the frequency at its end."""
        pieces: list[tuple[float, float]] = []
        if math.isinf(self.rate_up):
            f_top, hold = self.f_nom, t_op
        else:
            tau = (self.f_nom - f_start) / self.rate_up
            if t_op >= tau:
                pieces += self.ramp(f_start, self.f_nom, self.rate_up)
                f_top, hold = self.f_nom, t_op - tau
            else:
                f_top, hold = f_start + self.rate_up * t_op, 0.0
                pieces += self.ramp(f_start, f_top, self.rate_up)
        if hold > 0.0:
            pieces.append((self.g_nom * hold, self.o_nom * hold))
        if math.isinf(self.rate_down):
            f_end, off = 0.0, t_idle
        else:
            tau = f_top / self.rate_down
            if t_idle >= tau:
                pieces += self.ramp(f_top, 0.0, self.rate_down)
                f_end, off = 0.0, t_idle - tau
            else:
                f_end, off = f_top - self.rate_down * t_idle, 0.0
                pieces += self.ramp(f_top, f_end, self.rate_down)
        if off > 0.0:
            pieces.append((self.g_off * off, self.o_off * off))
        return pieces, f_end


class RampCycleMap:
    """Cycles of schedules with the drive's linear ramps, semi-analytic, for a set of parameter samples.

    The drive ramps linearly between 0 and its frequency (``ramp_up``,
    ``ramp_down``; 0 s switches at once) as the plant's does; the outlet follows
    ``outlet_when_idle``. Each ramp is cut where ṁ_I(f) − ṁ_II(f) changes sign;
    within a piece Ψ moves one way, so its exact masses (Gauss-Legendre ramp
    integrals of :class:`~plant_model.flows.FlowModel`) and the bounds Ψ = 0, 1
    give Ψ at the piece's end, its peak and the mass discharged. Schedules whose
    ramps complete (t_op >= ramp_up, t_idle >= ramp_down) are evaluated
    vectorized; the others (a ramp cut short, so the next cycle starts at a
    frequency above 0) piece by piece.

    Parameters
    ----------
    samples : sequence of PlantInputs
        Parameter sets; they must share the drive's frequency and ramps.

    Examples
    --------
    >>> from pulsectl.scenario import load_scenario
    >>> from pulsectl.scenario.adapters import plant_inputs
    >>> ramps = RampCycleMap([plant_inputs(load_scenario("scenarios/rig_a_gap160_ramps3s.toml"))])
    >>> r = ramps.evaluate([19.6, 21.0], [59.8, 59.8])
    >>> r.max_psi.round(3).tolist(), r.status.tolist()
    ([[0.766, 1.0]], [['steady', 'full']])
    """

    def __init__(self, samples: Sequence[PlantInputs]) -> None:
        if not samples:
            raise EvaluationError("a ramp cycle map needs at least one parameter set")
        drives = {(s.drive.frequency_hz, s.drive.ramp_up_s, s.drive.ramp_down_s) for s in samples}
        if len(drives) != 1:
            raise EvaluationError("the parameter sets of a ramp cycle map must share frequency and ramps")
        self.samples = [_SampleRamps(s) for s in samples]
        self.ramp_up_s = self.samples[0].ramp_up_s
        self.ramp_down_s = self.samples[0].ramp_down_s
        k = max(len(s.crossings) for s in self.samples) + 1
        self._up_g, self._up_o, self._dn_g, self._dn_o = (np.zeros((len(self.samples), k)) for _ in range(4))
        for i, s in enumerate(self.samples):
            for arr, piece in zip(
                (self._up_g, self._up_o, self._dn_g, self._dn_o), s.standard_pieces(), strict=True
            ):
                arr[i, : piece.size] = piece
        self._capacity = np.array([s.capacity for s in self.samples])
        self._g_nom = np.array([s.g_nom for s in self.samples])
        self._o_nom = np.array([s.o_nom for s in self.samples])
        self._g_off = np.array([s.g_off for s in self.samples])
        self._o_off = np.array([s.o_off for s in self.samples])

    def __len__(self) -> int:
        return len(self.samples)

    def evaluate(
        self,
        t_op_s: ArrayLike,
        t_idle_s: ArrayLike,
        *,
        psi_max: float = 0.8,
        max_cycles: int = MAX_CYCLES,
    ) -> CycleResult:
        """Cycles of each sample for each schedule: arrays of shape (n_samples, *broadcast(t_op, t_idle))."""
        return evaluate_schedules(
            self.samples,
            t_op_s,
            t_idle_s,
            method="ramp-map",
            psi_max=psi_max,
            max_cycles=max_cycles,
            model=self,
        )

    def evaluate_elements(
        self,
        sample: ArrayLike,
        t_op_s: ArrayLike,
        t_idle_s: ArrayLike,
        *,
        psi_max: float = 0.8,
        max_cycles: int = MAX_CYCLES,
    ) -> CycleResult:
        """Cycles of sample ``sample[i]`` at schedule i, for flat arrays of equal length."""
        _check_psi_max(psi_max)
        sample = np.asarray(sample, dtype=np.int64).ravel()
        t_op = np.asarray(t_op_s, dtype=float).ravel()
        t_idle = np.asarray(t_idle_s, dtype=float).ravel()
        _check_times(t_op, t_idle)
        standard = (t_op >= self.ramp_up_s) & (t_idle >= self.ramp_down_s)
        parts: list[tuple[np.ndarray, dict[str, np.ndarray]]] = []
        if standard.any():
            parts.append(
                (standard, self._standard(t_op[standard], t_idle[standard], sample[standard], max_cycles))
            )
        if (~standard).any():
            other = ~standard
            parts.append((other, self._general(t_op[other], t_idle[other], sample[other], max_cycles)))
        return CycleResult.from_fields(t_op, t_idle, psi_max, t_op.shape, _merge(parts, t_op.shape))

    def instant_elements(
        self,
        sample: ArrayLike,
        t_op_s: ArrayLike,
        t_idle_s: ArrayLike,
        *,
        psi_max: float = 0.8,
        max_cycles: int = MAX_CYCLES,
    ) -> CycleResult:
        """As :meth:`evaluate_elements` by the closed form :func:`instant_cycles` (0 s ramps)."""
        if self.ramp_up_s != 0.0 or self.ramp_down_s != 0.0:
            raise EvaluationError("the closed form (instant) needs 0 s drive ramps; use the ramp-map method")
        i = np.asarray(sample, dtype=np.int64).ravel()
        return instant_cycles(
            np.asarray(t_op_s, dtype=float).ravel(),
            np.asarray(t_idle_s, dtype=float).ravel(),
            gap_flow_kg_s=self._g_nom[i],
            outlet_flow_kg_s=self._o_nom[i],
            capacity_kg=self._capacity[i],
            idle_gap_flow_kg_s=self._g_off[i],
            idle_outlet_flow_kg_s=self._o_off[i],
            psi_max=psi_max,
            max_cycles=max_cycles,
        )

    def _standard(self, t_op, t_idle, sample, max_cycles):
        hold = t_op - self.ramp_up_s
        off = t_idle - self.ramp_down_s
        masses_in = np.concatenate(
            [
                self._up_g[sample].T,
                (self._g_nom[sample] * hold)[None],
                self._dn_g[sample].T,
                (self._g_off[sample] * off)[None],
            ]
        )
        masses_out = np.concatenate(
            [
                self._up_o[sample].T,
                (self._o_nom[sample] * hold)[None],
                self._dn_o[sample].T,
                (self._o_off[sample] * off)[None],
            ]
        )
        same = np.ones(t_op.shape, dtype=bool)
        return _iterate(
            lambda n: (masses_in, masses_out, same), self._capacity[sample], t_op + t_idle, max_cycles
        )

    def _general(self, t_op, t_idle, sample, max_cycles):
        n = t_op.size
        f_state = np.zeros(n)

        def segments(_cycle):
            per = []
            same = np.zeros(n, dtype=bool)
            for e in range(n):
                s = self.samples[int(sample[e])]
                pieces, f_end = s.cycle_pieces(float(f_state[e]), float(t_op[e]), float(t_idle[e]))
                per.append(pieces)
                same[e] = abs(f_end - f_state[e]) <= 1e-12 * max(s.f_nom, 1.0)
                f_state[e] = f_end
            width = max((len(p) for p in per), default=0)
            masses_in = np.zeros((width, n))
            masses_out = np.zeros((width, n))
            for e, pieces in enumerate(per):
                for i, (g, o) in enumerate(pieces):
                    masses_in[i, e], masses_out[i, e] = g, o
            return masses_in, masses_out, same

        return _iterate(segments, self._capacity[sample], t_op + t_idle, max_cycles)


def _merge(
    parts: list[tuple[np.ndarray, dict[str, np.ndarray]]], shape: tuple[int, ...]
) -> dict[str, np.ndarray]:
    """The results of disjoint masks of an array of ``shape``, put together (peaks padded by repeats)."""
    n_cycles = max(p["peaks"].shape[0] for _, p in parts)
    out: dict[str, np.ndarray] = {
        "peaks": np.full((n_cycles, *shape), np.nan),
        "max_psi": np.zeros(shape),
        "steady_max_psi": np.zeros(shape),
        "mean_throughput_kg_s": np.zeros(shape),
        "cycles": np.zeros(shape, dtype=np.int64),
        "skipped_cycles": np.zeros(shape, dtype=np.int64),
        "status": np.full(shape, "max_cycles", dtype="<U10"),
    }
    for mask, raw in parts:
        peaks = raw["peaks"]
        if peaks.shape[0] < n_cycles:
            pad = np.repeat(peaks[-1:], n_cycles - peaks.shape[0], axis=0)
            peaks = np.concatenate([peaks, pad])
        out["peaks"][:, mask] = peaks
        for key in SCHEDULE_FIELDS:
            out[key][mask] = raw[key]
    return out


# --------------------------------------------------------------------------- (b) event-driven plant


def plant_cycles(
    inputs: PlantInputs,
    t_op_s: float,
    t_idle_s: float,
    *,
    psi_max: float = 0.8,
    max_cycles: int = MAX_PLANT_CYCLES,
    flows: FlowModel | None = None,
) -> CycleResult:
    """Cycles of one schedule on the event-driven plant, from start-up to steady cycling.

    :class:`~plant_model.plant.HopperPlant` (no trace recorded, no consolidation
    model, a silo too large to run empty) driven by a schedule-mode
    :class:`~pulsectl.control.controller.PulseController` through the in-process link,
    in a SimPy environment, one period at a time. Stops once Ψ at the start of a
    period and the period's peak repeat within :data:`REPEAT_TOL`, or after
    ``max_cycles``. ``flows``: ``inputs.flow_model()``, given to share it (its tables, its
    memoised flows and balance frequencies) between the schedules of one set of inputs.

    Returns
    -------
    CycleResult
        Arrays of shape ().
    """
    _check_psi_max(psi_max)
    t_op, t_idle = float(t_op_s), float(t_idle_s)
    _check_times(np.array(t_op), np.array(t_idle))
    flows = flows if flows is not None else inputs.flow_model()
    period = t_op + t_idle
    # Enough powder that the silo cannot run empty within max_cycles.
    fill = 10.0 * (flows.flows_at(inputs.drive.frequency_hz)[0] + 1.0) * period * (max_cycles + 2) + 1e3
    config = PlantConfig(
        hopper=inputs.hopper,
        powder=inputs.powder,
        drive=inputs.drive,
        fill_mass_kg=fill,
        air=inputs.air,
        vibration=inputs.vibration,
        outlet_when_idle=inputs.outlet_when_idle,
        psi_max=psi_max,
    )
    env = simpy.Environment()
    plant = HopperPlant(env, config, record=False, flows=flows)
    controller = PulseController(
        "schedule", frequency_hz=inputs.drive.frequency_hz, t_op_s=t_op, t_idle_s=t_idle
    )
    env.process(control_loop(env, controller, InProcessLink(plant), plant))
    peaks: list[float] = []
    psi_start, out_start = 0.0, 0.0
    status, steady_peak, throughput, cycles = "max_cycles", math.nan, math.nan, max_cycles
    for k in range(1, max_cycles + 1):
        env.run(until=k * period)
        peak = plant.take_peak_psi()  # the period's peak; the plant is now at the period's end
        out = plant.discharged_kg - out_start
        psi_end = plant.psi
        peaks.append(peak)
        if abs(psi_end - psi_start) <= REPEAT_TOL and (
            len(peaks) == 1 or abs(peak - peaks[-2]) <= REPEAT_TOL
        ):
            steady_peak, throughput, cycles = peak, out / period, k
            status = "full" if peak >= 1.0 - PSI_TOL else "steady"
            break
        psi_start, out_start = psi_end, plant.discharged_kg
    raw = {
        "peaks": np.array(peaks)[:, None],
        "max_psi": np.array([max(peaks)]),
        "steady_max_psi": np.array([steady_peak]),
        "mean_throughput_kg_s": np.array([throughput]),
        "cycles": np.array([cycles]),
        "skipped_cycles": np.array([0]),
        "status": np.array([status]),
    }
    return CycleResult.from_fields(np.array(t_op), np.array(t_idle), psi_max, (), raw)


# --------------------------------------------------------------------------- one front


def evaluate_schedules(
    samples: Sequence[PlantInputs],
    t_op_s: ArrayLike,
    t_idle_s: ArrayLike,
    *,
    method: str = "ramp-map",
    psi_max: float = 0.8,
    max_cycles: int | None = None,
    model: RampCycleMap | None = None,
) -> CycleResult:
    """Cycles of each parameter set for each schedule, by one of :data:`METHODS`.

    Returns arrays of shape (n_samples, *broadcast(t_op, t_idle)). ``model`` is a
    prebuilt :class:`RampCycleMap` of the same samples (``ramp-map`` and
    ``instant`` reuse its flows).
    """
    t_op_b, t_idle_b = np.broadcast_arrays(np.asarray(t_op_s, dtype=float), np.asarray(t_idle_s, dtype=float))
    n_s = len(samples)
    shape = (n_s, *t_op_b.shape)
    sample = np.broadcast_to(np.arange(n_s).reshape((n_s,) + (1,) * t_op_b.ndim), shape)
    flat = evaluate_elements(
        samples,
        sample.ravel(),
        np.broadcast_to(t_op_b, shape).ravel(),
        np.broadcast_to(t_idle_b, shape).ravel(),
        method=method,
        psi_max=psi_max,
        max_cycles=max_cycles,
        model=model,
    )
    return flat.reshape(shape)


def evaluate_elements(
    samples: Sequence[PlantInputs],
    sample: ArrayLike,
    t_op_s: ArrayLike,
    t_idle_s: ArrayLike,
    *,
    method: str = "ramp-map",
    psi_max: float = 0.8,
    max_cycles: int | None = None,
    model: RampCycleMap | None = None,
) -> CycleResult:
    """Cycles of parameter set ``samples[sample[i]]`` at schedule i (flat arrays), by a :data:`METHODS`."""
    if method not in METHODS:
        raise EvaluationError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    index = np.asarray(sample, dtype=np.int64).ravel()
    t_op = np.asarray(t_op_s, dtype=float).ravel()
    t_idle = np.asarray(t_idle_s, dtype=float).ravel()
    if method == "plant":
        cycles = max_cycles or MAX_PLANT_CYCLES
        # One FlowModel per sample, shared by its schedules: what repeats across the grid is the
        # flows' tables and the memoised flows and balance frequencies, not the cycles themselves
        # (each schedule's start-up transient is its own).
        flows: dict[int, FlowModel] = {}

        def flows_of(i: int) -> FlowModel:
            if i not in flows:
                flows[i] = samples[i].flow_model()
            return flows[i]

        results = [
            plant_cycles(samples[int(i)], a, b, psi_max=psi_max, max_cycles=cycles, flows=flows_of(int(i)))
            for i, a, b in zip(index, t_op, t_idle, strict=True)
        ]
        return _stack(results, t_op, t_idle, psi_max)
    ramps = model if model is not None else RampCycleMap(samples)
    cycles = max_cycles or MAX_CYCLES
    if method == "instant":
        return ramps.instant_elements(index, t_op, t_idle, psi_max=psi_max, max_cycles=cycles)
    return ramps.evaluate_elements(index, t_op, t_idle, psi_max=psi_max, max_cycles=cycles)


def _stack(results: list[CycleResult], t_op, t_idle, psi_max) -> CycleResult:
    """Shape-() results of the plant, as one flat result (peaks padded by their last value)."""
    n_cycles = max((r.peaks.shape[0] for r in results), default=0)
    peaks = np.array(
        [np.concatenate([r.peaks, np.repeat(r.peaks[-1:], n_cycles - r.peaks.shape[0])]) for r in results]
    ).T.reshape((n_cycles, len(results)))

    fields = {
        name: np.array([getattr(r, name) for r in results]).reshape(len(results)) for name in SCHEDULE_FIELDS
    }
    return CycleResult.from_fields(t_op, t_idle, psi_max, (len(results),), {"peaks": peaks, **fields})


def with_parameters(inputs: PlantInputs, **changes: float) -> PlantInputs:
    """A copy of ``inputs`` with fields of its objects replaced: ``porosity=0.7``, ``k_inf=0.05``, ..."""
    groups: dict[str, dict[str, str]] = {}
    for name, parameter in UNCERTAIN_PARAMETERS.items():
        groups.setdefault(parameter.section, {})[name] = parameter.field
    new = {}
    for attr, names in groups.items():
        fields = {names[k]: float(v) for k, v in changes.items() if k in names}
        if fields:
            new[attr] = dataclasses.replace(getattr(inputs, attr), **fields)
    unknown = set(changes) - {k for names in groups.values() for k in names}
    if unknown:
        raise EvaluationError(f"unknown parameters {sorted(unknown)}")
    return dataclasses.replace(inputs, **new)
