"""The adaptive pulse controller: learns the powder from the load cells and one level switch.

:class:`AdaptiveController` has :class:`~pulsectl.control.controller.PulseController`'s
contract (``update(now_s, observation) -> DriveCommand | None``, ``next_deadline_s``,
``phase``, ``cycles``, ``reason``, ``stop()``), so the in-process loop, the CAN loop and
the real-time controller node run it unchanged. It reads only what a plant has:
``observation.mass_kg`` (the silo's load cells: silo plus the volume below the gap, with
their noise and resolution), ``observation.switches`` (point level switches),
``drive_state``, ``frequency_hz`` and ``drive_fault``; never ``level_psi``.

What it knows and what it learns
--------------------------------
The load cells weigh silo plus volume, so their rate is −ṁ_out, the outlet's flow, whatever
the gap does; they never see the fill Ψ. A Kalman filter on (mass, rate), sampled every
``sample_period_s``, gives ṁ_II. The gap's flow is the nominal model's ṁ_I(f) scaled by a
learned factor α, integrated along the drive frequency the drive reports (linear between
updates, which is exact in-process where every ramp end is an event): G(t) = ∫ṁ_I,nom(f)dt.
The switch at Ψ_s (mass m_s = Ψ_s·C in the volume, C its capacity) is an exact timing
reference:

- between a rise and the next fall of the switch the volume gains nothing, so
  α·(G_fall − G_rise) = ṁ_II·(t_fall − t_rise): α from every cycle;
- from a fall to the volume's emptying (the load cells go flat) the drop of the load cells
  is m_s plus what the gap still passed: m_s, hence C = m_s/Ψ_s, from each of the first
  ``learning_cycles`` cycles, which drain the volume to empty to weigh it.

Each cycle: run until the switch rises, then for τ so that the predicted peak (the rest of
the fill plus the ramp-down, from α, ṁ_II and the nominal ṁ_I(f)) reaches
Ψ_max − margin; the margin is ``margin_sigmas`` standard deviations of the predicted peak,
at least ``margin``, so it shrinks as the estimates settle (the first cycles, on the
``initial_uncertainty`` of the nominal model, stop at or near the switch). After the switch
falls, idle until the volume is predicted at ``psi_low`` at the deepest point of the next
ramp-up, so that the outlet never runs dry and the throughput is ṁ_II. While the switch is
off the volume is below Ψ_s < Ψ_max, so running is safe whatever the estimates.

Detections (:attr:`AdaptiveController.alarm`, one of :data:`ALARMS`)
---------------------------------------------------------------------
- ``outlet_bridged``: the switch has been on for ``flat_window_s`` and the load cells are
  flat: powder in the volume and nothing leaves. The drive stops (vibrating into a blocked
  outlet only packs the volume).
- ``gap_not_opening``: the drive has run at speed for ``flat_window_s`` with the switch off
  and the load cells flat: nothing enters the volume. The drive stops.
- ``discharge_falling``: ṁ_II has fallen by ``falling_threshold`` below what the learning
  cycles measured (consolidation). Reported; the controller keeps pulsing on the new ṁ_II.
- ``sensors_stale``: no load-cell reading (an observation without one, or none at all): the
  drive stops until readings come back.

Plausibility of the sensors and the drive against the model (issue 19): each stops the drive
for good and names the sensor in :attr:`AdaptiveController.reason`.

- ``level_switch_implausible``: the switch has not risen by the latest time the model allows for a
  fill from empty to it (the switch mass at +2σ over the net inflow at α − 2σ, plus the ramp-up and
  :data:`~pulsectl.control.controller.DRIVE_SLACK_S`); it rose with the drive at rest (the gap
  passes nothing then: only a switch that lies can rise); it changed more than
  :data:`MAX_SWITCH_EDGES` times in a flat window (flicker); or it stayed on at rest while the
  load cells fell by more than the volume holds (+2σ).
- ``load_cells_implausible``: a reading moved between two samples by more than the outlet can
  take out (its ṁ_II bound, the nominal's at +3 initial uncertainties) or rose, each beyond 10σ
  of the cells' noise (a step, a spike, a change of gain or noise); after the learning cycles the
  outflow rose above the learned one by twice the falling threshold, or the mass rose (a drift);
  or the cells did not fall while the switch showed the volume discharging (stuck); or a weighing
  of the volume (the drop from the switch's fall to empty, a learning cycle's) is not the
  switch's mass ρ_b·V·Ψ_s that the nominal's spreads allow (a gain, an offset that scales: the
  second, independent measurement of the cells, :meth:`AdaptiveController._weighing_implausible`).

Whether the drive obeys (running after a stop, not at speed after a run) is not the controller's
to judge: the loop's guard (:mod:`pulsectl.control.guard`) checks it for every mode.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pulsectl.control.controller import DRIVE_SLACK_S, TIME_TOL_S, DriveCommand
from pulsectl.errors import ControllerError

#: What the controller reports it detected (CS_Alarm on the bus).
ALARMS = (
    "none",
    "outlet_bridged",
    "discharge_falling",
    "gap_not_opening",
    "sensors_stale",
    "level_switch_implausible",
    "load_cells_implausible",
)
#: More switch edges than this within a flat window: a flickering switch.
MAX_SWITCH_EDGES = 4
#: A load-cell step beyond this many standard deviations of their noise is no flow.
STEP_SIGMAS = 10.0
#: This many samples in a row of one reading, from cells whose noise exceeds their resolution: stuck.
FROZEN_SAMPLES = 10
#: The relative error allowed one weighing of the switch's mass: 3× the 3 % σ given one weighing.
WEIGHING_ERROR = 0.09
#: Step of the predicted trajectories (s).
_PREDICT_DT_S = 0.02


@dataclass(frozen=True)
class AdaptiveSettings:
    """The adaptive controller's settings (``[control]`` keys of ``mode = "adaptive"``).

    Parameters
    ----------
    psi_max : float
        Ψ no cycle's peak may exceed, in (0, 1].
    psi_low : float
        Ψ the volume is kept above at the deepest point of each ramp-up, in [0, psi_max).
    margin : float
        Least margin of the predicted peak below psi_max, in Ψ.
    margin_sigmas : float
        The margin is at least this many standard deviations of the predicted peak.
    learning_cycles : int
        First cycles that drain the volume to empty to weigh it (>= 1).
    initial_uncertainty : float
        Relative standard deviation assumed of the nominal ṁ_I and volume before they are measured.
    rate_noise_kg_s : float
        Random walk of the outflow in the Kalman filter, kg/s per √s.
    falling_threshold : float
        Relative fall of ṁ_II, against the learning cycles', that counts as falling discharge.
    sample_period_s : float
        Load-cell sampling period of the filter, s.
    flat_window_s : float
        Window over which flat load cells count as no outflow, s.
    """

    psi_max: float = 0.8
    psi_low: float = 0.1
    margin: float = 0.05
    margin_sigmas: float = 3.0
    learning_cycles: int = 2
    initial_uncertainty: float = 0.3
    rate_noise_kg_s: float = 1e-3
    falling_threshold: float = 0.2
    sample_period_s: float = 1.0
    flat_window_s: float = 20.0

    def __post_init__(self) -> None:
        checks = {
            "psi_max": 0.0 < self.psi_max <= 1.0,
            "psi_low": 0.0 <= self.psi_low < self.psi_max,
            "margin": 0.0 <= self.margin < self.psi_max,
            "margin_sigmas": self.margin_sigmas >= 0.0,
            "learning_cycles": self.learning_cycles >= 1,
            "initial_uncertainty": 0.0 < self.initial_uncertainty < 1.0,
            "rate_noise_kg_s": self.rate_noise_kg_s > 0.0,
            "falling_threshold": 0.0 < self.falling_threshold < 1.0,
            "sample_period_s": self.sample_period_s > 0.0,
            "flat_window_s": self.flat_window_s > self.sample_period_s,
        }
        for name, ok in checks.items():
            value = getattr(self, name)
            if not (ok and math.isfinite(value)):
                raise ControllerError(f"adaptive controller: {name} out of range, got {value!r}")


@dataclass(frozen=True)
class NominalModel:
    """What the controller believes of the plant: the nominal scenario's drive, volume and flows.

    ``frequency_table_hz`` and ``gap_flow_table_kg_s`` sample the nominal ṁ_I(f) from 0 to the
    running frequency (ascending); ``level_switches`` are the Ψ of the plant's switches, in the
    order of the observation's ``switches``. ``capacity_range`` is the range of the true volume's
    capacity ρ_b·V that the nominal's spreads allow, as shares of ``capacity_kg`` (low, high); None
    where the scenario gives no spreads (then 1 ± 3 ``initial_uncertainty``, at least 0).
    """

    frequency_hz: float
    ramp_up_s: float
    ramp_down_s: float
    capacity_kg: float
    outlet_flow_kg_s: float
    frequency_table_hz: np.ndarray
    gap_flow_table_kg_s: np.ndarray
    level_switches: tuple[float, ...]
    mass_noise_kg: float = 0.0
    mass_resolution_kg: float = 0.0
    capacity_range: tuple[float, float] | None = None
    # ∫ṁ_I,nom df from 0, on the table (for the mass over a linear ramp).
    _antiderivative: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        f, g = self.frequency_table_hz, self.gap_flow_table_kg_s
        if not (self.frequency_hz > 0.0 and self.capacity_kg > 0.0 and self.outlet_flow_kg_s > 0.0):
            raise ControllerError(
                "adaptive controller: the nominal model needs a running frequency, a volume and an "
                f"outlet flow > 0, got {self.frequency_hz!r} Hz, {self.capacity_kg!r} kg, "
                f"{self.outlet_flow_kg_s!r} kg/s"
            )
        if f.shape != g.shape or f.size < 2 or np.any(np.diff(f) <= 0.0):
            raise ControllerError(
                "adaptive controller: the ṁ_I(f) table must be ascending, two points or more"
            )
        r = self.capacity_range
        if r is not None and not (len(r) == 2 and 0.0 <= r[0] <= 1.0 <= r[1] and math.isfinite(r[1])):
            raise ControllerError(
                f"adaptive controller: the capacity range must be (low <= 1, high >= 1) shares, got {r!r}"
            )
        cum = np.concatenate([[0.0], np.cumsum(np.diff(f) * (g[1:] + g[:-1]) / 2.0)])
        object.__setattr__(self, "_antiderivative", cum)

    def gap_flow(self, frequency_hz: np.ndarray | float) -> np.ndarray:
        """Nominal ṁ_I at the frequency, in kg/s."""
        return np.interp(frequency_hz, self.frequency_table_hz, self.gap_flow_table_kg_s)

    def gap_mass(self, f0_hz: float, f1_hz: float, duration_s: float) -> float:
        """Nominal mass through the gap while f goes linearly from f0 to f1 over ``duration_s``, kg."""
        if duration_s <= 0.0:
            return 0.0
        if abs(f1_hz - f0_hz) < 1e-9:
            return float(self.gap_flow(0.5 * (f0_hz + f1_hz))) * duration_s
        a = np.interp([f0_hz, f1_hz], self.frequency_table_hz, self._antiderivative)
        return float((a[1] - a[0]) / (f1_hz - f0_hz)) * duration_s

    @property
    def full_gap_flow_kg_s(self) -> float:
        return float(self.gap_flow(self.frequency_hz))


class _MassFilter:
    """Kalman filter of the load cells: state (mass M in kg, rate dM/dt in kg/s), white-noise acceleration.

    Innovations that drift (their sum over the last five samples beyond 3σ: a regime change, the
    volume emptied, the outflow started) re-open the rate's variance, so the filter follows the
    new rate within a few samples.
    """

    def __init__(self, measurement_var: float, rate_noise: float, rate_var0: float) -> None:
        self.r = measurement_var
        self.q = rate_noise**2
        self.rate_var0 = rate_var0
        self.x: np.ndarray | None = None
        self.p = np.zeros((2, 2))
        self.t_s = 0.0
        self._recent: deque[float] = deque(maxlen=5)  # the last normalised innovations

    def update(self, t_s: float, mass_kg: float) -> None:
        if self.x is None:
            self.x, self.t_s = np.array([mass_kg, 0.0]), t_s
            self.p = np.diag([self.r, self.rate_var0])
            return
        dt = t_s - self.t_s
        f = np.array([[1.0, dt], [0.0, 1.0]])
        q = self.q * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
        x, p = f @ self.x, f @ self.p @ f.T + q
        s = p[0, 0] + self.r
        innovation = mass_kg - x[0]
        self._recent.append(innovation / math.sqrt(s))
        if len(self._recent) == self._recent.maxlen and abs(sum(self._recent)) > 3.0 * math.sqrt(
            len(self._recent)
        ):
            p[1, 1] += self.rate_var0  # the innovations drift: a new regime, let the rate move
            p[0, 0] += self.r
            s = p[0, 0] + self.r
            self._recent.clear()
        k = p[:, 0] / s
        self.x = x + k * innovation
        self.p = p - np.outer(k, p[0, :])
        self.t_s = t_s

    def reopen(self, rate_kg_s: float) -> None:
        """Set the rate (a known regime change) and let it move."""
        if self.x is not None:
            self.x[1] = rate_kg_s
            self.p[1, 1] = self.rate_var0
            self.p[0, 1] = self.p[1, 0] = 0.0

    def mass_at(self, t_s: float) -> float:
        assert self.x is not None
        return float(self.x[0] + self.x[1] * (t_s - self.t_s))

    @property
    def rate_kg_s(self) -> float:
        return 0.0 if self.x is None else float(self.x[1])

    @property
    def rate_std_kg_s(self) -> float:
        return math.sqrt(max(self.p[1, 1], 0.0))


class AdaptiveController:
    """Pulse the drive on estimates learned from the load cells and one level switch.

    Parameters
    ----------
    nominal : NominalModel
        The nominal scenario's drive, volume and flows.
    settings : AdaptiveSettings

    Examples
    --------
    >>> import numpy as np
    >>> m = NominalModel(25.0, 0.0, 0.0, 33.3, 0.446, np.array([0.0, 25.0]), np.array([0.0, 1.8]), (0.4,))
    >>> c = AdaptiveController(m)
    >>> c.update(0.0, None) is None, c.phase, c.alarm   # no load-cell reading: blind, stays stopped
    (True, 'stopped', 'sensors_stale')
    """

    mode = "adaptive"
    #: Blind (no load-cell reading) it stops; the loop holds the drive too.
    needs_sensors = True
    #: It times switch edges and load-cell samples: in process, it is given the sensors as sampled
    #: (:class:`~pulsectl.control.link.SampledLink`), as the CAN plant node sends them.
    sampled_sensors = True

    def __init__(self, nominal: NominalModel, settings: AdaptiveSettings | None = None) -> None:
        self.nominal = nominal
        self.settings = s = settings or AdaptiveSettings()
        usable = [(psi, i) for i, psi in enumerate(nominal.level_switches) if psi < s.psi_max - s.margin]
        if not usable:
            raise ControllerError(
                "adaptive mode needs a level switch below psi_max - margin "
                f"({s.psi_max - s.margin:g}), got level switches {list(nominal.level_switches)}"
            )
        self.switch_psi, self._switch_index = max(usable)
        self.frequency_hz = nominal.frequency_hz
        self.phase = "stopped"
        self.cycles = 0
        self.reason = "not started"
        self.alarm = "none"
        self.command = DriveCommand(False, self.frequency_hz)
        self.history: list[dict[str, Any]] = []
        self._started = False
        self._halted = False  # stopped for good (alarm, fault, operator)
        self._phase_end_s = math.inf
        self._last_now_s = -math.inf
        # Drive model: the reported frequency, linear between updates.
        self._f_hz = 0.0
        self._t_s: float | None = None
        self._gap_mass = 0.0  # G: ∫ nominal ṁ_I(f) dt since the start, kg
        self._running_since_s: float | None = None
        # Load cells.
        var = nominal.mass_noise_kg**2 + nominal.mass_resolution_kg**2 / 12.0
        self._filter = _MassFilter(max(var, 1e-4), s.rate_noise_kg_s, nominal.outlet_flow_kg_s**2)
        self._next_sample_s: float | None = None
        self._window: deque[tuple[float, float]] = deque()
        # Estimates and their spread.
        self.outlet_flow_kg_s = nominal.outlet_flow_kg_s
        self._outlet_ref_kg_s: float | None = None
        self._falls_q2: list[float] = []
        self._low_samples = 0  # consecutive samples with ṁ_II below the falling threshold
        self.alpha = 1.0
        self._alphas: list[float] = []
        self.switch_mass_kg = self.switch_psi * nominal.capacity_kg
        self._anchors: list[float] = []
        # The cycle in progress.
        self._switch = False
        self._switch_on_since_s: float | None = None
        self._rise: tuple[float, float] | None = None  # (t, G) of this cycle's rise
        self._fall: tuple[float, float, float] | None = None  # (t, G, M̂) of the last fall
        self._switched_on: tuple[float, float, float] | None = None  # (t_rise, t_fall, G gained) of the last
        self._learning = True
        self._waiting_empty = False
        self._weighed = ""  # the reason of a start planned after weighing
        self._from_empty = True  # the volume was empty since the last rise
        self._drain: list[tuple[float, float]] = []  # load-cell samples since the rise, while learning
        self._rise_s: float | None = None  # the learning cycle's first rise
        self._cycle: dict[str, Any] = {}
        # Plausibility (issue 19): the switch's edges, the load cells' steps.
        self._edges: deque[float] = deque()
        self._rest_since_s: float | None = None
        self._on_at_rest: float | None = None  # load-cell reading when the switch was on at rest
        self._rise_mass: float | None = None
        self._last_sample: tuple[float, float] | None = None
        self._high_samples = 0
        self._same_samples = 0
        self._operation_since_s = 0.0
        self._start_content_kg = 0.0

    # -- the contract -----------------------------------------------------------

    @property
    def next_deadline_s(self) -> float | None:
        """When the controller next wants to be called: its phase end or its next load-cell sample."""
        if self._halted or self._next_sample_s is None:
            return self._phase_end_s if math.isfinite(self._phase_end_s) else None
        return min(self._phase_end_s, self._next_sample_s)

    def time_to_switch_s(self, now_s: float) -> float | None:
        """Seconds to the next planned switch of the drive, None where none is planned."""
        return None if not math.isfinite(self._phase_end_s) else max(self._phase_end_s - now_s, 0.0)

    def stop(self, reason: str) -> DriveCommand:
        """Stop pulsing for good (a silent or faulted drive, an operator's stop)."""
        self._halt(reason)
        return self.command

    def update(self, now_s: float, observation: Any) -> DriveCommand | None:
        """Decide at ``now_s`` from ``observation``; the new command where it changed, else None."""
        if now_s < self._last_now_s:
            raise ControllerError(f"time must not run backwards: {now_s!r} after {self._last_now_s!r}")
        self._last_now_s = now_s
        before = self.command
        self._step(now_s, observation)
        return self.command if self.command != before else None

    def status(self) -> dict[str, Any]:
        """What the controller estimates now, for a run's summary (SI units)."""
        return {
            "alarm": self.alarm,
            "reason": self.reason,
            "switch_psi": self.switch_psi,
            "outlet_flow_kg_s": self.outlet_flow_kg_s,
            "gap_flow_factor": self.alpha,
            "switch_mass_kg": self.switch_mass_kg,
            "volume_capacity_kg": self.switch_mass_kg / self.switch_psi,
            "cycles": list(self.history),
        }

    # -- one step -------------------------------------------------------------------

    def _step(self, now: float, obs: Any) -> None:
        if self._halted:
            return
        mass = None if obs is None else obs.mass_kg
        if obs is not None and obs.drive_fault:
            self._halt(f"drive fault {obs.drive_fault}: pulsing stopped")
            return
        if mass is None or not math.isfinite(mass):
            self._blind(now)
            return
        if self.alarm == "sensors_stale":
            self.alarm = "none"
            self._resume(now, obs)
        self._track_drive(now, obs)
        sampled = self._sample(now, mass)
        if self._halted:
            return
        switch = bool(obs.switches[self._switch_index]) if self._switch_index < len(obs.switches) else False
        rise, fall = switch and not self._switch, self._switch and not switch
        self._switch = switch
        if self._switch_implausible(now, mass, rise, fall, sampled):
            return
        # Edges are timed when the sensors were read (over CAN, the HopperSensors frame's time; in
        # process, the crossing itself: a switch reads as its last crossing left it).
        read_s = min(float(getattr(obs, "time_s", now)), now)
        if rise:
            self._switch_on_since_s = now
        elif fall:
            self._switch_on_since_s = None
        if not self._started:
            self._started = True
            self._operate(now, "start: learning cycle 1 (the volume is taken as empty)")
            return
        if fall:
            self._on_fall(read_s)
        if self.phase == "operation":
            if rise:
                self._on_rise(read_s)
            if now >= self._phase_end_s - TIME_TOL_S:
                self._idle(now, "planned peak reached: stop")
        elif self.phase == "idle":
            if self._waiting_empty and sampled and self._fall is not None and self._flat(self._fall[0]):
                self._weigh(now)
            elif now >= self._phase_end_s - TIME_TOL_S:
                why = self._weighed or "predicted Ψ at psi_low at the next ramp-up's deepest point"
                self._operate(now, why)
                self._weighed = ""
        if sampled and not self._halted:
            self._detect(now, obs)

    # -- drive, load cells --------------------------------------------------------------

    def _track_drive(self, now: float, obs: Any) -> None:
        f = float(obs.frequency_hz) if math.isfinite(obs.frequency_hz) else self._f_hz
        if self._t_s is not None and now > self._t_s:
            self._gap_mass += self.nominal.gap_mass(self._f_hz, f, now - self._t_s)
        self._t_s, self._f_hz = now, f
        if obs.drive_state == "running":
            if self._running_since_s is None:
                self._running_since_s = now
        else:
            self._running_since_s = None

    def _sample(self, now: float, mass: float) -> bool:
        s = self.settings
        if self._next_sample_s is None:  # on the absolute grid k·period, whoever calls when
            self._next_sample_s = math.ceil(now / s.sample_period_s - TIME_TOL_S) * s.sample_period_s
        if now < self._next_sample_s - TIME_TOL_S:
            return False
        if self._cells_implausible(now, mass):
            return True
        self._filter.update(now, mass)
        self._window.append((now, mass))
        if self._learning and self._rise_s is not None:
            self._drain.append((now, mass))
        while self._window and self._window[0][0] < now - s.flat_window_s - TIME_TOL_S:
            self._window.popleft()
        k = math.floor((now - self._next_sample_s) / s.sample_period_s + TIME_TOL_S) + 1
        self._next_sample_s += k * s.sample_period_s
        steady_flow = self._switch or not (self._learning or self._waiting_empty)
        settled = self._filter.rate_std_kg_s < 0.1 * max(self.outlet_flow_kg_s, self._outlet_ref_kg_s or 0.0)
        if steady_flow and settled and not self._flat():
            self.outlet_flow_kg_s = max(-self._filter.rate_kg_s, 1e-6)
        return True

    def _flat(self, since_s: float = -math.inf) -> bool:
        """The load cells are flat over the last flat window (which lies after ``since_s``)."""
        s, w = self.settings, self._window
        if len(w) < 3 or w[-1][0] - w[0][0] < s.flat_window_s - s.sample_period_s - TIME_TOL_S:
            return False
        if w[0][0] < since_s:
            return False
        t = np.array([p[0] for p in w])
        m = np.array([p[1] for p in w])
        slope = np.polyfit(t - t.mean(), m, 1)[0]
        reference = self._outlet_ref_kg_s or self.outlet_flow_kg_s
        return abs(slope) < 0.25 * reference

    # -- events of the cycle ----------------------------------------------------------------

    def _on_rise(self, now: float) -> None:
        # G at the read time: the gap passed g(f) since (the drive runs between the two).
        late = self._last_now_s - now
        self._rise = (now, self._gap_mass - float(self.nominal.gap_flow(self._f_hz)) * late)
        if self._rise_s is None:
            self._rise_s, self._drain = now, []
        if self._from_empty:
            # Filled from empty: the outlet flows from here on at ṁ_II, whatever the filter settled on.
            self._filter.reopen(-self.outlet_flow_kg_s)
            self._from_empty = False
        s = self.settings
        target, sigma = self._target_psi()
        capacity = self.switch_mass_kg / self.switch_psi
        tau = self._time_to_peak(target * capacity - self.switch_mass_kg)
        if math.isinf(tau):
            self._phase_end_s = math.inf
            self.reason = "switch reached but the estimated ṁ_I <= ṁ_II: running on"
        else:
            self._phase_end_s = now + tau
            self.reason = f"switch risen: stop in {tau:.1f} s for a predicted peak Ψ {target:.3f}"
        self._cycle.update(
            t_rise_s=now,
            predicted_peak_psi=target,
            peak_sigma_psi=sigma,
            margin_psi=s.psi_max - target,
        )

    def _on_fall(self, now: float) -> None:
        m_hat = self._filter.mass_at(now)
        self._fall = (now, self._gap_mass, m_hat)
        q2 = self.outlet_flow_kg_s
        self._switched_on = (
            None if self._rise is None else (self._rise[0], now, self._gap_mass - self._rise[1])
        )
        self._rise = None
        if self._learning:
            # α waits for the drain's ṁ_II (the filter has not settled since the volume was empty).
            if self.phase == "idle":
                self._waiting_empty = True
                self._phase_end_s = math.inf
                self.reason = "switch fallen: draining to empty to weigh the volume (learning)"
            return
        self._learn_alpha(q2)
        self._falls_q2.append(q2)
        if self.phase != "idle":
            return
        # Next start: the volume at psi_low at the deepest point of the coming ramp-up.
        capacity = self.switch_mass_kg / self.switch_psi
        low = self.settings.psi_low * capacity
        dip = self._ramp_up_dip()
        wait = (self.switch_mass_kg - low - dip) / q2
        self._phase_end_s = now + max(wait, 0.0)
        self.reason = f"switch fallen: start in {max(wait, 0.0):.1f} s"

    def _learn_alpha(self, q2: float) -> None:
        """α from the last stretch with the switch on: the volume gained nothing between rise and fall."""
        on = self._switched_on
        if on is not None and on[2] > 0.0:
            self._alphas.append(q2 * (on[1] - on[0]) / on[2])
            self.alpha = float(np.mean(self._alphas[-6:]))
        self._switched_on = None

    def _weigh(self, now: float) -> None:
        """The volume has drained to empty after the fall: its drop is the switch's mass.

        A hinge, M(t) = a − ṁ_II·min(t − t_e, 0), fitted to the samples since the rise (the volume
        holds powder from then until t_e, and the load cells fall at ṁ_II whatever the gap does)
        gives ṁ_II, the empty time t_e and the drop ṁ_II·(t_e − t_fall).
        """
        t_fall, g_fall, _ = self._fall  # type: ignore[misc]
        t = np.array([p[0] for p in self._drain])
        m = np.array([p[1] for p in self._drain])
        q2, t_empty = _hinge(t, m)
        if q2 is not None:
            self.outlet_flow_kg_s = q2
            drop = q2 * (t_empty - t_fall) - self.alpha * (self._gap_mass - g_fall)
            if drop > 0.0:
                if self._weighing_implausible(drop):
                    return
                self._anchors.append(drop)
                self.switch_mass_kg = float(np.mean(self._anchors))
            self._falls_q2.append(q2)
            self._outlet_ref_kg_s = float(np.median(self._falls_q2))
        self._learn_alpha(self.outlet_flow_kg_s)
        self._drain, self._rise_s = [], None
        drop_text = f"{self.switch_mass_kg:.2f} kg" if q2 is not None else "not measured"
        self._filter.reopen(0.0)
        self._from_empty = True
        self._waiting_empty = False
        if self.cycles >= self.settings.learning_cycles:
            self._learning = False
        # Start a flat window after the empty time: a time the data give, not the sample that saw it.
        start = t_empty + self.settings.flat_window_s if q2 is not None else now
        self._weighed = f"volume empty at {t_empty:.1f} s: weighed, switch mass {drop_text}"
        if start <= now + TIME_TOL_S:
            self._operate(now, self._weighed)
        else:
            self._phase_end_s = start
            self.reason = self._weighed + f"; start at {start:.1f} s"

    # -- phases ---------------------------------------------------------------------------------

    def _operate(self, now: float, reason: str) -> None:
        planned_low = not (self._learning or self._from_empty or self._weighed) and self._fall is not None
        self._start_content_kg = (
            self.settings.psi_low * self.switch_mass_kg / self.switch_psi if planned_low else 0.0
        )
        self._close_cycle(now)
        self._operation_since_s = now
        self.phase = "operation"
        self.cycles += 1
        self.reason = reason
        self.command = DriveCommand(True, self.frequency_hz)
        self._phase_end_s = math.inf  # until the switch rises
        self._rise = None
        self._cycle = {"cycle": self.cycles, "t_start_s": now, "learning": self._learning}
        if self._switch:  # already above the switch: nothing to fill, stop at once
            self._idle(now, "switch already on at the start: stop")

    def _idle(self, now: float, reason: str) -> None:
        self.phase = "idle"
        self.reason = reason
        self.command = DriveCommand(False, self.frequency_hz)
        self._phase_end_s = math.inf  # until the switch falls
        self._cycle["t_stop_s"] = now

    def _close_cycle(self, now: float) -> None:
        c = self._cycle
        if not c:
            return
        stop = c.get("t_stop_s", now)
        c["t_op_s"] = stop - c["t_start_s"]
        c["t_idle_s"] = now - stop
        c.update(
            outlet_flow_kg_s=self.outlet_flow_kg_s,
            gap_flow_factor=self.alpha,
            switch_mass_kg=self.switch_mass_kg,
        )
        self.history.append(c)
        self._cycle = {}

    def _halt(self, reason: str) -> None:
        self._halted = True
        self._started = True
        self.phase = "stopped"
        self.reason = reason
        self.command = DriveCommand(False, self.frequency_hz)
        self._phase_end_s = math.inf

    def _blind(self, now: float) -> None:
        """No load-cell reading: the controller cannot see what it decides on, so the drive stops."""
        if self._next_sample_s is not None and now >= self._next_sample_s:
            period = self.settings.sample_period_s
            self._next_sample_s += (math.floor((now - self._next_sample_s) / period) + 1) * period
        if self.alarm != "sensors_stale":
            self.alarm = "sensors_stale"
            self.reason = "sensors stale: no load-cell reading; drive stopped"
            self.phase = "stopped"
            self.command = DriveCommand(False, self.frequency_hz)
            self._phase_end_s = math.inf

    def _resume(self, now: float, obs: Any) -> None:
        """Readings are back: wait for the switch to fall if it is on, else run (safe below it)."""
        self._started = True
        self._next_sample_s = None
        self._window.clear()
        self._filter = _MassFilter(
            self._filter.r, self.settings.rate_noise_kg_s, self.nominal.outlet_flow_kg_s**2
        )
        self._switch = (
            bool(obs.switches[self._switch_index]) if self._switch_index < len(obs.switches) else False
        )
        self._rise = None
        self._fall = None
        self._waiting_empty = False
        self._t_s = None
        if self._switch:
            self._cycle = {}
            self._idle(now, "sensors fresh again: above the switch, waiting for it to fall")
        else:
            self._cycle = {}
            self._operate(now, "sensors fresh again: below the switch, running")

    # -- plausibility (issue 19) -----------------------------------------------------------------

    def _alarm(self, alarm: str, reason: str) -> None:
        self.alarm = alarm
        self._halt(reason)

    def _noise_kg(self) -> float:
        return max(math.sqrt(self._filter.r), 0.05)

    def _outflow_bound_kg_s(self) -> float:
        """The most the outlet can take out: the nominal ṁ_II at +3 initial uncertainties, or the learned."""
        u = self.settings.initial_uncertainty
        return max(self.nominal.outlet_flow_kg_s, self._outlet_ref_kg_s or 0.0) * (1.0 + 3.0 * u)

    def _cells_implausible(self, now: float, mass: float) -> bool:
        """A load-cell sample that no flow explains (a step, a spike, a drift): alarm, True."""
        last, self._last_sample = self._last_sample, (now, mass)
        n = self.nominal
        self._same_samples = self._same_samples + 1 if last is not None and mass == last[1] else 0
        if n.mass_noise_kg > n.mass_resolution_kg and self._same_samples >= FROZEN_SAMPLES:
            # Noisy cells give one reading twice in a row about once in 15 samples: ten is a frozen ADC.
            self._alarm(
                "load_cells_implausible",
                f"load cells implausible: {self._same_samples + 1} readings of exactly {mass:.3f} kg, where "
                f"their noise is {n.mass_noise_kg:g} kg (stuck); drive stopped",
            )
            return True
        if last is not None and now > last[0]:
            dt, step = now - last[0], mass - last[1]
            band = STEP_SIGMAS * self._noise_kg()
            if step > band or step < -self._outflow_bound_kg_s() * dt - band:
                self._alarm(
                    "load_cells_implausible",
                    f"load cells implausible: the reading moved {step:+.2f} kg in {dt:.2f} s, beyond what "
                    f"the outlet ({self._outflow_bound_kg_s():.3f} kg/s at most) and the cells' noise "
                    "explain; drive stopped",
                )
                return True
        ref = self._outlet_ref_kg_s
        q2 = self.nominal.outlet_flow_kg_s
        settled = self._filter.x is not None and self._filter.rate_std_kg_s < 0.1 * q2
        rate = self._filter.rate_kg_s
        high = settled and (
            rate > 0.2 * self.nominal.outlet_flow_kg_s
            or (
                ref is not None
                and not self._learning
                and -rate > (1.0 + 2.0 * self.settings.falling_threshold) * ref
            )
        )
        self._high_samples = self._high_samples + 1 if high else 0
        if self._high_samples >= 10:
            self._alarm(
                "load_cells_implausible",
                f"load cells implausible: they change at {rate:+.3f} kg/s, which no outflow gives (learned "
                f"ṁ_II {ref or self.nominal.outlet_flow_kg_s:.3f} kg/s): a drift; drive stopped",
            )
            return True
        return False

    def weighing_bounds_kg(self) -> tuple[float, float]:
        """The least and most a weighing of the switch's mass may give, kg (see below)."""
        n, u = self.nominal, self.settings.initial_uncertainty
        low, high = n.capacity_range or (max(1.0 - 3.0 * u, 0.0), 1.0 + 3.0 * u)
        nominal = self.switch_psi * n.capacity_kg
        slack = 3.0 * self._noise_kg()
        return (
            low * (1.0 - WEIGHING_ERROR) * nominal - slack,
            high * (1.0 + WEIGHING_ERROR) * nominal + slack,
        )

    def _weighing_implausible(self, drop_kg: float) -> bool:
        """A weighing of the switch's mass that no plant within the nominal's spreads gives: alarm.

        The second measurement of the load cells, independent of the flows they also give: the
        volume below the gap holds ρ_b·V·Ψ_s at the switch, a fact of geometry and of the powder's
        bulk density, not of d_eff. The cells measure it as the drop from the switch's fall to the
        volume's emptying (:meth:`_weigh`). Bound, derived: the true capacity ρ_b·V lies within
        the nominal's :attr:`NominalModel.capacity_range` (from the scenario's [uncertainty] of
        bulk_density and volume_below_gap: 1 ± 3σ of the product, σ = hypot of the two relative
        spreads, and not below the draws' floor; a uniform's half-widths are hard limits), Ψ_s is
        the switch's place (exact), and one weighing is within :data:`WEIGHING_ERROR` (3× the 3 %
        σ the controller gives one weighing) and 3σ of the cells' noise of the truth. Outside:
        the cells are off scale (a gain; an offset does not change a drop). Healthy truths drawn
        from the same spreads raise it only beyond 3σ (normal) or never (uniform).

        What it cannot see (issue 19's campaign): cells at half scale from the start on a plant
        whose volume is known only to ±30 % (the uncertain rig A) weigh half the switch's mass,
        which that spread still allows (0.1-1.9, the floor 0.25); a plant whose volume is known
        better (a measured V, a spread of 10 %) sees it at the first weighing.
        """
        low, high = self.weighing_bounds_kg()
        if low <= drop_kg <= high:
            return False
        self._alarm(
            "load_cells_implausible",
            f"load cells implausible: they weighed the volume up to the switch at {drop_kg:.2f} kg, where "
            f"ρ_b·V·Ψ_s within the nominal's spreads is {max(low, 0.0):.2f}-{high:.2f} kg (a gain?); "
            "drive stopped",
        )
        return True

    def _switch_implausible(self, now: float, mass: float, rise: bool, fall: bool, sampled: bool) -> bool:
        """The level switch against the model (see the module): alarm and True where it lies."""
        s = self.settings
        if rise or fall:
            self._edges.append(now)
        while self._edges and self._edges[0] < now - s.flat_window_s:
            self._edges.popleft()
        at_rest = self._f_hz == 0.0
        if not at_rest:
            self._rest_since_s = None
        elif self._rest_since_s is None:
            self._rest_since_s = now
        why = None
        if len(self._edges) > MAX_SWITCH_EDGES:
            why = f"{len(self._edges)} edges in {s.flat_window_s:g} s (flicker)"
        elif (
            rise
            and self._rest_since_s is not None
            and now - self._rest_since_s > DRIVE_SLACK_S
            and float(self.nominal.gap_flow(0.0)) == 0.0
        ):
            why = "it rose with the drive at rest, when the gap passes nothing"
        elif fall and self.phase == "operation" and self._f_hz >= 0.9 * self.frequency_hz and self._filling():
            why = "it fell while the drive ran at speed and the model has the volume filling"
        elif fall and self.phase == "idle" and now < self._earliest_fall_s():
            why = (
                f"it fell {self._earliest_fall_s() - now:.1f} s before the predicted peak can have drained "
                "to it"
            )
        elif self.phase == "operation" and not self._switch and self._cycle.get("t_rise_s") is None:
            deadline = self._operation_since_s + self._max_fill_s()
            if now >= deadline:
                late = now - self._operation_since_s
                why = f"not risen {late:.1f} s into operation, later than a fill from empty may take"
        if rise:
            self._rise_mass = mass
        if self._switch and at_rest and sampled:
            if self._on_at_rest is None:
                self._on_at_rest = mass
            capacity = self.switch_mass_kg / self.switch_psi
            sm, _ = self._sigmas()
            most = capacity * (1.0 + 2.0 * sm)  # the volume cannot give more
            c = self._cycle
            if not self._learning and "predicted_peak_psi" in c:
                # Nor, truthful, more than the predicted peak's mass above the switch before it falls.
                slack = max(3.0 * c["peak_sigma_psi"], self.settings.margin) * capacity
                most = min(most, c["predicted_peak_psi"] * capacity - self.switch_mass_kg + slack)
            if self._on_at_rest - mass > most + STEP_SIGMAS * self._noise_kg():
                why = "on at rest while the load cells fell by more than the volume above it holds (stuck on)"
        elif not (self._switch and at_rest):
            self._on_at_rest = None
        if fall and self._rise_mass is not None and self._switched_on_s(now) >= 3.0 * s.sample_period_s:
            drop, span = self._rise_mass - mass, self._switched_on_s(now)
            if drop < 0.25 * self.nominal.outlet_flow_kg_s * span - STEP_SIGMAS * self._noise_kg():
                self._alarm(
                    "load_cells_implausible",
                    f"load cells implausible: they fell {drop:.2f} kg in the {span:.1f} s the switch showed "
                    "the volume discharging (stuck?); drive stopped",
                )
                return True
        if why is None:
            return False
        self._alarm("level_switch_implausible", f"level switch implausible: {why}; drive stopped")
        return True

    def _switched_on_s(self, now: float) -> float:
        rise = self._cycle.get("t_rise_s")
        if self._rise is not None:
            return now - self._rise[0]
        return 0.0 if rise is None else now - rise

    def _filling(self) -> bool:
        """The model has the volume gaining at full speed (α·ṁ_I − ṁ_II > 0 beyond 2σ of α)."""
        _, sa = self._sigmas()
        return self.alpha * (1.0 - 2.0 * sa) * self.nominal.full_gap_flow_kg_s > self.outlet_flow_kg_s

    def _earliest_fall_s(self) -> float:
        """The earliest the switch may fall after this cycle's stop: the predicted peak, less its
        margin (3σ, at least ``margin``), drained at 1.2·ṁ_II; -inf where the cycle predicted none."""
        c = self._cycle
        if self._learning or "t_stop_s" not in c or "predicted_peak_psi" not in c:
            return -math.inf
        capacity = self.switch_mass_kg / self.switch_psi
        slack = max(3.0 * c["peak_sigma_psi"], self.settings.margin) * capacity
        above = c["predicted_peak_psi"] * capacity - self.switch_mass_kg - slack
        return c["t_stop_s"] + max(above, 0.0) / (1.2 * self.outlet_flow_kg_s)

    @property
    def switch_deadline_s(self) -> float:
        """How long after a start the switch must have risen, on the present estimates (s)."""
        return self._max_fill_s()

    def _max_fill_s(self) -> float:
        """The latest a fill from empty to the switch may take (the module's bound), s."""
        sm, sa = self._sigmas()
        n = self.nominal
        net = self.alpha * (1.0 - 2.0 * sa) * n.full_gap_flow_kg_s - self.outlet_flow_kg_s
        if net <= 0.0:
            return math.inf
        # From the content the start was planned at (psi_low after a fall; empty when learning).
        fill = self.switch_mass_kg * (1.0 + 2.0 * sm) - self._start_content_kg * (1.0 - 2.0 * sm)
        return max(fill, 0.0) / net + n.ramp_up_s + DRIVE_SLACK_S

    # -- detections -----------------------------------------------------------------------------

    def _detect(self, now: float, obs: Any) -> None:
        s = self.settings
        on_since = self._switch_on_since_s
        if on_since is not None and now - on_since >= s.flat_window_s and self._flat(on_since):
            self.alarm = "outlet_bridged"
            self._halt("outlet bridged: the switch is on and the load cells are flat; drive stopped")
            return
        running = self._running_since_s
        if (
            not self._switch
            and running is not None
            and now - running >= s.flat_window_s
            and self._flat(running)
        ):
            self.alarm = "gap_not_opening"
            self._halt(
                "gap not opening: vibrating at speed, the switch off and the load cells flat; drive stopped"
            )
            return
        ref = self._outlet_ref_kg_s
        low = (
            ref is not None
            and not self._learning
            and self._switch
            and self._filter.rate_std_kg_s < 0.1 * ref
            and -self._filter.rate_kg_s < (1.0 - s.falling_threshold) * ref
        )
        self._low_samples = self._low_samples + 1 if low else 0
        if self._low_samples >= 10 and self.alarm == "none":
            self.alarm = "discharge_falling"
            self.reason = (
                f"discharge falling: ṁ_II {self.outlet_flow_kg_s:.3f} kg/s against {ref:.3f} kg/s learned "
                "(consolidation?)"
            )

    # -- predictions --------------------------------------------------------------------------------

    def _sigmas(self) -> tuple[float, float]:
        """Relative standard deviations of the switch mass and of α."""
        u = self.settings.initial_uncertainty
        a, m = self._alphas, self._anchors
        sa = (
            u if not a else (0.05 if len(a) == 1 else max(float(np.std(a, ddof=1)) / math.sqrt(len(a)), 0.01))
        )
        sm = (
            u if not m else (0.03 if len(m) == 1 else max(float(np.std(m, ddof=1)) / math.sqrt(len(m)), 0.01))
        )
        return sm, sa

    def _target_psi(self) -> tuple[float, float]:
        """The peak Ψ to aim at, and the predicted peak's standard deviation (in Ψ)."""
        s = self.settings
        capacity = self.switch_mass_kg / self.switch_psi
        sm, sa = self._sigmas()
        target = s.psi_max - s.margin
        sigma = 0.0
        for _ in range(2):
            fill = max(target - self.switch_psi, 0.0) * capacity
            net = self.alpha * self.nominal.full_gap_flow_kg_s - self.outlet_flow_kg_s
            tau = fill / net if net > 0.0 else 0.0
            inflow = self.alpha * self.nominal.full_gap_flow_kg_s * (tau + 0.5 * self.nominal.ramp_down_s)
            q2_sd = self._filter.rate_std_kg_s * (tau + self.nominal.ramp_down_s)
            sigma = math.hypot(
                sm * self.switch_mass_kg * (target / self.switch_psi - 1.0), sa * inflow, q2_sd
            )
            sigma /= capacity
            target = s.psi_max - max(s.margin, s.margin_sigmas * sigma)
        return max(target, self.switch_psi), sigma

    def _time_to_peak(self, gain_kg: float) -> float:
        """Seconds to keep running after now for the predicted gain to the peak to be ``gain_kg``."""
        net = self.alpha * self.nominal.full_gap_flow_kg_s - self.outlet_flow_kg_s
        if net <= 0.0:
            return math.inf
        if self._peak_gain(0.0) >= gain_kg:
            return 0.0
        lo, hi = 0.0, gain_kg / net + self.nominal.ramp_up_s + 1.0
        while self._peak_gain(hi) < gain_kg:
            hi *= 2.0
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if self._peak_gain(mid) < gain_kg else (lo, mid)
            if hi - lo < 1e-3:
                break
        return hi

    def _drive_profile(self, f0: float, run_s: float) -> np.ndarray:
        """Frequency on a grid from now: ramp up (or stay) for ``run_s``, then ramp down to 0."""
        n = self.nominal
        f_top = n.frequency_hz
        up = f_top / n.ramp_up_s if n.ramp_up_s > 0.0 else math.inf
        down = f_top / n.ramp_down_s if n.ramp_down_s > 0.0 else math.inf
        t_run = np.arange(0.0, run_s, _PREDICT_DT_S)
        f_run = np.minimum(f0 + up * t_run, f_top) if math.isfinite(up) else np.full_like(t_run, f_top)
        f_stop = float(min(f0 + up * run_s, f_top)) if math.isfinite(up) else f_top
        t_down = np.arange(0.0, f_stop / down + _PREDICT_DT_S, _PREDICT_DT_S) if math.isfinite(down) else []
        f_down = np.maximum(f_stop - down * np.asarray(t_down), 0.0)
        return np.concatenate([f_run, f_down, [0.0]])

    def _peak_gain(self, run_s: float) -> float:
        """Predicted largest gain of the volume from now, running ``run_s`` more, then stopping, kg."""
        f = self._drive_profile(self._f_hz, run_s)
        net = (self.alpha * self.nominal.gap_flow(f) - self.outlet_flow_kg_s) * _PREDICT_DT_S
        return float(np.max(np.concatenate([[0.0], np.cumsum(net)])))

    def _ramp_up_dip(self) -> float:
        """Predicted deepest fall of the volume after a start from rest (the ramp-up's lag), kg."""
        n = self.nominal
        t = np.arange(0.0, n.ramp_up_s + 30.0, _PREDICT_DT_S)
        f = (
            np.minimum(n.frequency_hz * t / n.ramp_up_s, n.frequency_hz)
            if n.ramp_up_s > 0.0
            else np.full_like(t, n.frequency_hz)
        )
        net = (self.alpha * n.gap_flow(f) - self.outlet_flow_kg_s) * _PREDICT_DT_S
        return float(max(-np.min(np.concatenate([[0.0], np.cumsum(net)])), 0.0))


def _hinge(t: np.ndarray, m: np.ndarray) -> tuple[float | None, float]:
    """Least-squares hinge m = a + b·min(t − t_e, 0), t_e on a 0.05 s grid: (b, t_e), or (None, nan).

    >>> t = np.arange(0.0, 40.0)
    >>> q2, t_e = _hinge(t, 100.0 - 0.5 * np.minimum(t, 25.3))
    >>> round(q2, 3), round(t_e, 2)
    (0.5, 25.3)
    """
    if t.size < 6:
        return None, math.nan
    candidates = np.arange(t[1], t[-2], 0.05)
    x = np.minimum(t[None, :] - candidates[:, None], 0.0)
    xc = x - x.mean(axis=1, keepdims=True)
    mc = m - m.mean()
    sxx = np.sum(xc * xc, axis=1)
    sxm = xc @ mc
    ok = sxx > 0.0
    sse = np.where(ok, np.sum(mc * mc) - np.where(ok, sxm**2 / np.where(ok, sxx, 1.0), 0.0), np.inf)
    k = int(np.argmin(sse))
    if not ok[k]:
        return None, math.nan
    q2 = -float(sxm[k] / sxx[k])  # m = a − ṁ_II·x before t_e
    return (q2, float(candidates[k])) if q2 > 0.0 else (None, math.nan)
