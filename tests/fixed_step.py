"""A fixed-step reference of the plant: explicit forward Euler on the mass balance of Eq. 32.

This module (under tests/, not shipped) is the test oracle of :mod:`plant_model.plant` and the baseline of
``benchmarks/bench_plant.py``. It integrates *the same model* as
:class:`~plant_model.plant.HopperPlant` but shares none of its event logic: no
regimes, no root finding, no ramp integrals. Every step of length dt does the
same few things, in this order:

1. the drive takes the commands due at this step (instant switch for a ramp
   time of 0, else a linear ramp at ``drive.frequency_hz / ramp_s``);
2. the flows are taken at the frequency at the start of the step (left-point
   rule): ṁ_I(f) while the silo holds powder, ṁ_II(f) (or ṁ_II at the nominal
   frequency for ``outlet_when_idle="keeps_flowing"``), times the consolidation
   factor while consolidated;
3. the volume below the gap is updated by Euler, V·ρ_b·ΔΨ = (ṁ_I − ṁ_II)·dt, and
   the two bounds are applied as clamps: above Ψ = 1 the gap passes only what
   fits (throttled), below Ψ = 0 the outlet passes only what there is
   (passing); the gap never takes more than the silo holds.

Mass only moves between the three inventories, so the mass balance closes to
round-off, step by step. The flows, which *are* the model, come from
:class:`plant_model.flows.FlowModel` (``gap_flow``/``outlet_flow``), evaluated once
per ramp on the step grid of that ramp, so the loop itself is plain float
arithmetic.

Accuracy: O(dt). The left-point rule on a ramp, commands applied at the first
step boundary at or after their time, and the consolidation clock counted in
whole steps each contribute an error of order dt; crossing times (a Ψ level, the
gap opening, the silo emptying) are linear interpolations within the step in
which they happen. It is a *reference*, slow by design: the event-driven plant
should be both faster and more accurate.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from plant_model.errors import ModelError
from plant_model.flows import FlowModel, flow_model_of
from plant_model.plant import PlantConfig

#: Kinds of :class:`Crossing`, named as the plant names its events.
CROSSING_KINDS = (
    "gap_opens",
    "gap_closes",
    "outlet_opens",
    "outlet_closes",
    "level",
    "full",
    "hopper_empty",
    "silo_empty",
    "consolidated",
    "consolidation_recovered",
    "empty",
)


class FixedStepState(NamedTuple):
    """What a ``controller`` of :func:`simulate_fixed_step` sees at the start of a step."""

    t_s: float
    silo_mass_kg: float
    hopper_mass_kg: float
    discharged_kg: float
    psi: float
    frequency_hz: float
    consolidated: bool


@dataclass(frozen=True)
class Crossing:
    """One crossing, its time interpolated linearly within the step it falls in.

    ``level`` is the Ψ level for ``level``/``full``/``hopper_empty`` (1 and 0 for the
    last two), the frequency in Hz for the opening kinds, else NaN; ``rising`` is
    the direction (Ψ or f increasing).
    """

    time_s: float
    kind: str
    level: float = math.nan
    rising: bool = True


@dataclass(frozen=True)
class FixedStepResult:
    """Result of :func:`simulate_fixed_step`: named arrays sampled every ``record_every_s``.

    Attributes
    ----------
    t_s, silo_mass_kg, hopper_mass_kg, discharged_kg, psi, frequency_hz : ndarray, shape (n,)
        The state at the recorded step boundaries (before that step's commands),
        and at the final time; SI units, Ψ dimensionless.
    crossings : tuple of Crossing
        All crossings, in time order.
    status : str
        ``"empty"`` (silo and hopper ran empty) or ``"until"`` (the horizon came first).
    message : str
        A sentence on how the run ended.
    mass_balance_error : float
        max |silo + hopper + discharged − initial| / initial over the recorded rows
        (absolute, in kg, where the initial mass is 0).
    """

    t_s: NDArray[np.float64]
    silo_mass_kg: NDArray[np.float64]
    hopper_mass_kg: NDArray[np.float64]
    discharged_kg: NDArray[np.float64]
    psi: NDArray[np.float64]
    frequency_hz: NDArray[np.float64]
    crossings: tuple[Crossing, ...]
    status: str
    message: str
    dt_s: float
    steps: int
    initial_mass_kg: float
    capacity_kg: float
    mass_balance_error: float
    max_psi: float
    silo_empty_time_s: float | None
    empty_time_s: float | None
    time_above_psi_max_vibrating_s: float
    time_full_vibrating_s: float
    gap_bridged_time_s: float
    gap_open_hz: float
    outlet_open_hz: float

    @property
    def success(self) -> bool:
        """True where the run ended by emptying (the plant's ``done``)."""
        return self.status == "empty"

    def times(self, kind: str, *, level: float | None = None, rising: bool | None = None) -> NDArray:
        """Times of all crossings of ``kind`` (optionally of one ``level`` and direction), in s."""
        if kind not in CROSSING_KINDS:
            raise ModelError(f"crossing kind must be one of {CROSSING_KINDS}, got {kind!r}")
        return np.array(
            [
                c.time_s
                for c in self.crossings
                if c.kind == kind
                and (level is None or c.level == level)
                and (rising is None or c.rising == rising)
            ],
            dtype=float,
        )

    def first(
        self, kind: str, *, level: float | None = None, rising: bool | None = None, after_s: float = -math.inf
    ) -> float | None:
        """Time of the first crossing of ``kind`` at or after ``after_s``, or None."""
        later = [t for t in self.times(kind, level=level, rising=rising) if t >= after_s]
        return float(later[0]) if later else None


def opening_frequency(flow: Callable[[float], float], *, upper_hz: float = 1e4) -> float:
    """Lowest frequency above which ``flow(f) > 0``, by bisection on the flow itself, in Hz.

    0 where the flow is positive at rest, +inf where it is 0 up to ``upper_hz``.
    Relies only on the flow rising with f (b_min falls with v_peak).
    """
    if flow(0.0) > 0.0:
        return 0.0
    if not flow(upper_hz) > 0.0:
        return math.inf
    lo, hi = 0.0, upper_hz
    while hi - lo > 1e-13 * hi:
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if flow(mid) > 0.0:
            hi = mid
        else:
            lo = mid
    return lo


class _Ramp:
    """Flows on the step grid of one linear ramp, f_j = f0 + rate·dt·j (j < n), f_n = target."""

    __slots__ = ("f", "gap_dm", "n", "out_dm")

    def __init__(self, flows: FlowModel, f0: float, target: float, rate: float, dt: float) -> None:
        n = max(math.ceil((target - f0) / (rate * dt) - 1e-9), 1)
        f = f0 + rate * dt * np.arange(n)
        f = np.minimum(f, target) if rate > 0.0 else np.maximum(f, target)
        self.n = n
        self.f = f.tolist()
        self.gap_dm = (np.asarray(flows.gap_flow(f), dtype=float) * dt).tolist()
        self.out_dm = (np.asarray(flows.outlet_flow(f), dtype=float) * dt).tolist()


class _Drive:
    """The VFD: target, linear ramp from (k0, f0) at ``rate``, flows per step of the ramp."""

    def __init__(self, config: PlantConfig, flows: FlowModel, dt: float, openings: Sequence[tuple]) -> None:
        self.drive = config.drive
        self.flows = flows
        self.dt = dt
        self.openings = openings  # (frequency, kind) of the gap and the outlet
        self.f = 0.0  # frequency while not ramping
        self.target = 0.0
        self.rate = 0.0
        self.ramp: _Ramp | None = None
        self.k0 = 0
        self.f0 = 0.0
        self._ramps: dict[tuple[float, float, float], _Ramp] = {}
        self._const: dict[float, tuple[float, float]] = {}
        self.last_command: tuple[bool, float] = (False, 0.0)

    def constant_masses(self, f: float) -> tuple[float, float]:
        hit = self._const.get(f)
        if hit is None:
            hit = (float(self.flows.gap_flow(f)) * self.dt, float(self.flows.outlet_flow(f)) * self.dt)
            self._const[f] = hit
        return hit

    def frequency_at(self, k: int) -> float:
        if self.ramp is None:
            return self.f
        j = k - self.k0
        return self.ramp.f[j] if j < self.ramp.n else self.target

    def _ramp_crossings(self, k_end: int, crossings: list[Crossing]) -> None:
        """The openings passed by the ramp from step k0 to step k_end."""
        t_end = k_end * self.dt
        for fo, kind in self.openings:
            up = self.rate > 0.0 and self.f0 <= fo < self.target
            down = self.rate < 0.0 and self.f0 > fo >= self.target
            if up or down:
                tc = self.k0 * self.dt + (fo - self.f0) / self.rate
                if tc < t_end:
                    crossings.append(Crossing(tc, f"{kind}_{'opens' if up else 'closes'}", fo, up))

    def end_ramp(self, k: int, crossings: list[Crossing]) -> None:
        """Stop the ramp at step k (at its end, or interrupted by a command)."""
        if self.ramp is None:
            return
        self._ramp_crossings(k, crossings)
        self.f = self.frequency_at(k)
        self.ramp = None
        self.rate = 0.0

    def command(self, k: int, run: bool, frequency_hz: float | None, crossings: list[Crossing]) -> bool:
        """Take a command at step k; False where it repeats the last one (nothing changes)."""
        f_cmd = self.drive.frequency_hz if frequency_hz is None else float(frequency_hz)
        if not (math.isfinite(f_cmd) and f_cmd >= 0.0):
            raise ModelError(f"commanded frequency must be a finite number >= 0, got {f_cmd!r}")
        if (bool(run), f_cmd) == self.last_command:
            return False
        self.last_command = (bool(run), f_cmd)
        target = f_cmd if run else 0.0
        self.end_ramp(k, crossings)
        f_now = self.f
        self.target = target
        ramp_s = self.drive.ramp_up_s if target > f_now else self.drive.ramp_down_s
        if target == f_now:
            return True
        if ramp_s == 0.0 or not math.isfinite(self.drive.frequency_hz / ramp_s):
            for fo, kind in self.openings:
                if f_now <= fo < target or f_now > fo >= target:
                    up = target > f_now
                    crossings.append(Crossing(k * self.dt, f"{kind}_{'opens' if up else 'closes'}", fo, up))
            self.f = target
            return True
        self.rate = math.copysign(self.drive.frequency_hz / ramp_s, target - f_now)
        key = (f_now, target, self.rate)
        ramp = self._ramps.get(key)
        if ramp is None:
            if len(self._ramps) >= 64:
                self._ramps.pop(next(iter(self._ramps)))
            ramp = self._ramps[key] = _Ramp(self.flows, f_now, target, self.rate, self.dt)
        self.ramp, self.k0, self.f0 = ramp, k, f_now
        return True


def _edges(commands: Iterable[tuple], dt: float) -> list[tuple[int, bool, float | None]]:
    edges = []
    for i, edge in enumerate(commands):
        try:
            t_s, run, frequency_hz = edge
        except (TypeError, ValueError) as exc:
            raise ModelError(f"command {i} must be (t_s, run, frequency_hz), got {edge!r}") from exc
        if not math.isfinite(t_s):
            raise ModelError(f"command {i}: time must be finite, got {t_s!r}")
        # The first step boundary at or after the command (1e-9 of a step absorbs round-off).
        edges.append((max(math.ceil(t_s / dt - 1e-9), 0), bool(run), frequency_hz))
    edges.sort(key=lambda e: e[0])  # stable: edges at one step keep their order
    return edges


def simulate_fixed_step(
    config: PlantConfig,
    commands: Iterable[tuple[float, bool, float | None]] = (),
    *,
    dt_s: float = 1e-3,
    until_s: float,
    controller: Callable[[float, FixedStepState], tuple[bool, float | None] | None] | None = None,
    record_every_s: float = 1.0,
    stop_when_empty: bool = True,
) -> FixedStepResult:
    """Integrate the plant's model with a fixed step: the O(dt) reference of :mod:`plant_model.plant`.

    Parameters
    ----------
    config : PlantConfig
        The plant, as for :class:`~plant_model.plant.HopperPlant`. Sensors are not
        modelled (the reference has no noise); their level switches, ``watch_levels``
        and ``psi_max`` are the Ψ levels whose crossings are recorded.
    commands : iterable of (t_s, run, frequency_hz)
        Drive commands: time in s, run or stop, commanded frequency in Hz (None:
        the drive's). Each takes effect at the first step boundary at or after its
        time; one repeating the previous command changes nothing.
    dt_s : float
        Step, in s; > 0.
    until_s : float
        Horizon, in s; the run ends at the first step boundary at or after it.
    controller : callable, optional
        ``controller(t_s, state) -> (run, frequency_hz) | None``, called at every
        step after the due ``commands``, with a :class:`FixedStepState`; None leaves
        the drive as it is.
    record_every_s : float
        Interval of the recorded rows, in s, rounded to a whole number of steps.
    stop_when_empty : bool
        End the run once silo and hopper are empty (the plant's ``done``).

    Returns
    -------
    FixedStepResult

    Notes
    -----
    Forward Euler on Eq. 32 with the bounds Ψ ∈ [0, 1] as clamps; O(dt) accurate
    in the crossing times and in Ψ(t). See the module docstring for the rules.

    Examples
    --------
    >>> import math
    >>> from plant_model import REFERENCE_LIMESTONE, Drive, HopperGeometry
    >>> rig_a = HopperGeometry(0.6, 0.16, 0.273, math.radians(30))
    >>> config = PlantConfig(rig_a, REFERENCE_LIMESTONE, Drive(25.0, 1e-3), fill_mass_kg=100.0)
    >>> result = simulate_fixed_step(config, [(0.0, True, None)], until_s=60.0)
    >>> round(result.first("full"), 2), result.mass_balance_error < 1e-9
    (24.46, True)
    """
    dt = float(dt_s)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ModelError(f"dt_s must be a finite number > 0, got {dt_s!r}")
    if not (math.isfinite(until_s) and until_s >= 0.0):
        raise ModelError(f"until_s must be a finite number >= 0, got {until_s!r}")
    if not (math.isfinite(record_every_s) and record_every_s > 0.0):
        raise ModelError(f"record_every_s must be a finite number > 0, got {record_every_s!r}")
    flows = flow_model_of(config)
    follows = config.outlet_when_idle == "bridges_below_b_min"
    gap_open_hz = opening_frequency(lambda f: float(flows.gap_flow(f)))
    # A gap that passes powder at rest never bridges (its flow, not the plant's flag, says so).
    gap_never_bridges = float(flows.gap_flow(0.0)) > 0.0
    outlet_open_hz = opening_frequency(lambda f: float(flows.outlet_flow(f))) if follows else -math.inf
    openings = [(gap_open_hz, "gap")]
    if follows and 0.0 < outlet_open_hz < math.inf:
        openings.append((outlet_open_hz, "outlet"))
    openings = [(fo, kind) for fo, kind in openings if 0.0 < fo < math.inf]

    capacity = config.powder.bulk_density_kg_m3 * config.hopper.hopper_volume_m3
    psi_max_kg = config.psi_max * capacity
    levels = sorted({config.psi_max, *config.sensors.level_switches, *config.watch_levels})
    levels = [x for x in levels if 0.0 < x < 1.0]
    level_psi = [0.0, *levels, 1.0]
    level_kg = [x * capacity for x in level_psi]
    cons = config.consolidation
    step_model = cons.model == "step"
    exposure_time = cons.exposure_time_s

    n_steps = max(math.ceil(until_s / dt - 1e-9), 0)
    stride = max(round(record_every_s / dt), 1)
    edges = _edges(commands, dt)

    silo = float(config.fill_mass_kg)
    hopper = config.initial_psi * capacity
    discharged = 0.0
    initial = silo + hopper
    crossings: list[Crossing] = []
    drive = _Drive(config, flows, dt, openings)
    gap_dm, out_dm = drive.constant_masses(0.0)
    ramp: _Ramp | None = None
    k0 = 0
    factor = 1.0
    consolidated = False
    exposure = 0.0
    above_s = full_s = bridged_s = 0.0
    max_hopper = hopper
    silo_empty_time = 0.0 if silo <= 0.0 else None
    rows: list[tuple[float, float, float, float, float]] = []
    ci = 0
    n_edges = len(edges)
    next_edge = edges[0][0] if edges else -1
    status, k_end = "until", 0

    def band(h: float) -> tuple[float, float]:
        """(lo, hi): no level is crossed while the hopper mass stays in the open interval (lo, hi).

        Strictly between two levels, those two; exactly at a level, (level, level), so that the
        next step that moves at all is checked.
        """
        i = bisect.bisect_left(level_kg, h)
        if i < len(level_kg) and level_kg[i] == h:
            return h, h
        return (level_kg[i - 1] if i > 0 else -math.inf), (level_kg[i] if i < len(level_kg) else math.inf)

    down_kg, up_kg = band(hopper)
    f = 0.0
    hopper_empty_time = 0.0
    if silo <= 0.0 and hopper <= 0.0 and stop_when_empty:
        status = "empty"
        n_steps = 0
        crossings.append(Crossing(0.0, "empty"))

    for k in range(n_steps):
        if k % stride == 0:
            rows.append((k * dt, silo, hopper, discharged, drive.frequency_at(k)))
        # 1. Commands due at this step.
        changed = False
        while ci < n_edges and next_edge <= k:
            _, run, f_cmd = edges[ci]
            changed |= drive.command(k, run, f_cmd, crossings)
            ci += 1
            next_edge = edges[ci][0] if ci < n_edges else -1
        if controller is not None:
            out = controller(
                k * dt,
                FixedStepState(
                    k * dt, silo, hopper, discharged, hopper / capacity, drive.frequency_at(k), consolidated
                ),
            )
            if out is not None:
                changed |= drive.command(k, out[0], out[1], crossings)
        if changed:
            ramp, k0 = drive.ramp, drive.k0
            if ramp is None:
                f = drive.f
                gap_dm, out_dm = drive.constant_masses(f)
        # 2. Flows at the start of the step.
        if ramp is not None:
            j = k - k0
            if j < ramp.n:
                f = ramp.f[j]
                gap_dm = ramp.gap_dm[j]
                out_dm = ramp.out_dm[j]
            else:
                drive.end_ramp(k, crossings)
                ramp = None
                f = drive.f
                gap_dm, out_dm = drive.constant_masses(f)
        vibrating = f > 0.0 or (ramp is not None and drive.rate > 0.0)
        if f <= gap_open_hz and not gap_never_bridges:
            bridged_s += dt
        if vibrating and hopper >= capacity:
            full_s += dt
        if vibrating and hopper > psi_max_kg:
            above_s += dt
            if step_model and not consolidated:
                exposure += dt
                if exposure >= exposure_time:
                    consolidated = True
                    factor = cons.outlet_flow_factor
                    crossings.append(Crossing(k * dt + dt - (exposure - exposure_time), "consolidated"))
        # 3. Euler on Eq. 32 with the bounds as clamps.
        m_in = gap_dm if silo > 0.0 else 0.0
        m_out = out_dm * factor
        raw = hopper + m_in - m_out
        if raw > capacity:
            m_in = capacity - hopper + m_out  # throttled: the gap passes what the outlet takes
        if m_in >= silo and silo > 0.0:
            if m_in > 0.0:
                silo_empty_time = k * dt + dt * silo / m_in
                crossings.append(Crossing(silo_empty_time, "silo_empty"))
            m_in = silo
        new = hopper + m_in - m_out
        if new < 0.0:
            m_out = hopper + m_in  # passing: the outlet passes what comes in
            new = 0.0
        elif new > capacity:
            new = capacity
        silo -= m_in
        discharged += m_out
        if new != hopper and (new >= up_kg or new <= down_kg):
            # Linear interpolation within the step, on the unclamped Euler increment where it
            # points the same way as the realised one.
            delta = raw - hopper if (raw - hopper) * (new - hopper) > 0.0 else new - hopper
            for level, kg in zip(level_psi, level_kg, strict=True):
                rising = hopper < kg <= new
                if rising or hopper > kg >= new:
                    tc = k * dt + dt * min(max((kg - hopper) / delta, 0.0), 1.0)
                    kind = "full" if level == 1.0 else "hopper_empty" if level == 0.0 else "level"
                    crossings.append(Crossing(tc, kind, level, rising))
                    if level == 0.0:
                        hopper_empty_time = tc
            down_kg, up_kg = band(new)
            if new <= 0.0 and consolidated:
                consolidated, factor, exposure = False, 1.0, 0.0
                crossings.append(Crossing(hopper_empty_time, "consolidation_recovered"))
        hopper = new
        if new <= 0.0 and silo <= 0.0 and stop_when_empty:
            t_empty = max(hopper_empty_time, silo_empty_time if silo_empty_time is not None else 0.0)
            crossings.append(Crossing(t_empty, "empty"))
            status = "empty"
            k_end = k + 1
            break
        if new > max_hopper:
            max_hopper = new
    else:
        k_end = n_steps
    k = k_end
    t_end = crossings[-1].time_s if status == "empty" else k * dt
    f_end = drive.frequency_at(k)
    drive.end_ramp(k, crossings)
    rows.append((t_end, silo, hopper, discharged, f_end))
    crossings = sorted((c for c in crossings if c.time_s <= t_end), key=lambda c: c.time_s)

    data = np.array(rows, dtype=float).reshape(-1, 5)
    total = data[:, 1] + data[:, 2] + data[:, 3]
    scale = initial if initial > 0.0 else 1.0
    balance = float(np.max(np.abs(total - initial)) / scale)
    empty_times = [c.time_s for c in crossings if c.kind == "empty"]
    message = (
        f"silo and hopper empty at t = {empty_times[0]:.6g} s"
        if status == "empty"
        else f"horizon of {until_s:g} s reached with {silo + hopper:.6g} kg left"
    )
    return FixedStepResult(
        t_s=data[:, 0],
        silo_mass_kg=data[:, 1],
        hopper_mass_kg=data[:, 2],
        discharged_kg=data[:, 3],
        psi=data[:, 2] / capacity,
        frequency_hz=data[:, 4],
        crossings=tuple(crossings),
        status=status,
        message=message,
        dt_s=dt,
        steps=k,
        initial_mass_kg=initial,
        capacity_kg=capacity,
        mass_balance_error=balance,
        max_psi=max_hopper / capacity,
        silo_empty_time_s=silo_empty_time,
        empty_time_s=empty_times[0] if empty_times else None,
        time_above_psi_max_vibrating_s=above_s,
        time_full_vibrating_s=full_s,
        gap_bridged_time_s=bridged_s,
        gap_open_hz=gap_open_hz,
        outlet_open_hz=outlet_open_hz,
    )
