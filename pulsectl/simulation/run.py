"""``pulsectl simulate``'s engine: a scenario's plant and controller in one SimPy environment.

:class:`Simulation` builds the plant (:class:`plant_model.plant.HopperPlant`), the
controller (:class:`pulsectl.control.controller.PulseController`) and the link between
them, runs the silo from full to empty (or to ``until``) and returns a
:class:`SimulationResult`: the trace (samples plus every event instant), the
events, and the summary.

The rows and events go to a recorder as they are made: by default they are
kept in memory (the result's ``trace`` and ``events``); with
``recorder=OutputSet(...)`` they are streamed to ``trace.csv`` and
``events.jsonl`` and none is held, so a run's memory does not grow with its
length. The summary comes from running aggregates (:class:`CyclePeaks`), not
from the trace.
"""

from __future__ import annotations

import collections
import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import simpy

from plant_model.design import HopperDesign
from plant_model.errors import EventBudgetError
from plant_model.plant import TRACE_COLUMNS, HopperPlant
from pulsectl.control.link import InProcessLoop
from pulsectl.control.loop import Loop
from pulsectl.errors import ScenarioError, SimulationError
from pulsectl.scenario import budget
from pulsectl.scenario.adapters import (
    default_horizon_s,
    design_scenario,
    make_controller,
    plant_config,
    schedule_times,
    true_design,
)
from pulsectl.scenario.settings import Scenario
from pulsectl.simulation.outputs import OutputSet

#: Why a run ended.
STATUSES = {
    "empty": "silo and the volume below the gap are empty",
    "until": "reached the requested end time",
    "horizon": "reached the default horizon without emptying",
    "interrupted": "interrupted (Ctrl-C or SIGTERM); the results run to the moment of interruption",
    "event_budget": "stopped: the plant made events faster than any hopper can",
}


@dataclass(frozen=True)
class SimulationResult:
    """The outcome of a run: ``status`` and ``message`` say why it ended.

    ``trace`` and ``events`` are None when the run streamed them to a
    recorder other than the in-memory one (they are in its files).
    """

    scenario: Scenario
    design: HopperDesign
    status: str
    message: str
    trace: dict[str, np.ndarray] | None
    events: list[dict[str, Any]] | None
    summary: dict[str, Any]
    columns: tuple[str, ...] = field(default=TRACE_COLUMNS)
    rows: int = 0


class Recorder(Protocol):
    """Where a run's rows and events go.

    :class:`MemoryRecorder`, or :class:`~pulsectl.simulation.outputs.OutputSet` for files.
    """

    def add_row(self, row: Sequence[Any]) -> None: ...

    def add_event(self, event: dict[str, Any]) -> None: ...


class MemoryRecorder:
    """Keeps the rows and events in memory: the result then carries ``trace`` and ``events``."""

    def __init__(self) -> None:
        self.rows: list[Sequence[Any]] = []
        self.events: list[dict[str, Any]] = []

    def add_row(self, row: Sequence[Any]) -> None:
        self.rows.append(row)

    def add_event(self, event: dict[str, Any]) -> None:
        self.events.append(event)

    def trace(self) -> dict[str, np.ndarray]:
        """The rows as named columns."""
        return {name: np.array([row[i] for row in self.rows]) for i, name in enumerate(TRACE_COLUMNS)}


class NullRecorder:
    """Keeps no row and no event: a run of which only the summary is wanted (a batch of truths,
    ``simulate`` without ``--out``). Such a run takes no sample ticks: the summary comes from the
    events alone (Ψ is monotone between events, so the peaks are exact), and samples that nobody
    keeps would cost most of the run (issue 25: 5x at 0 s ramps)."""

    keeps_rows = False

    def add_row(self, row: Sequence[Any]) -> None:
        pass

    def add_event(self, event: dict[str, Any]) -> None:
        pass


class Simulation:
    """One run of a scenario: plant, controller and link in a SimPy environment.

    Parameters
    ----------
    scenario : Scenario
    until_s : float, optional
        End time; default ``[simulation] until``, else until empty (within
        :func:`default_horizon_s`).
    sample_interval_s : float, optional
        Trace sampling; default ``[simulation] sample_interval``. Event instants
        are always in the trace too.
    on_progress : callable, optional
        ``on_progress(now_s, horizon_s)`` at every sample tick.
    env : simpy.Environment, optional
        The environment (default a new, simulated-time one).
    loop : Loop, optional
        How controller and plant are connected: default an
        :class:`~pulsectl.control.link.InProcessLoop` (the controller straight on the
        plant); :class:`pulsectl.canbus.loop.CanLoop` runs the same controller and plant
        as CAN nodes exchanging the DBC's frames.
    recorder : Recorder, optional
        Where the rows and events go as they are made; default a
        :class:`MemoryRecorder` (the result then has ``trace`` and ``events``).
    stop_requested : callable, optional
        Asked between every two SimPy events; when it returns true the run ends
        there with status ``interrupted`` (the plant's state is whole between
        events). So a stop request is obeyed within one event's wall time,
        however slow the scenario is per simulated second. Without it, a
        KeyboardInterrupt ends the run ``interrupted``; with it, the
        KeyboardInterrupt propagates (it means: stop at once, write nothing).
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        until_s: float | None = None,
        sample_interval_s: float | None = None,
        on_progress: Callable[[float, float], None] | None = None,
        env: simpy.Environment | None = None,
        loop: Loop | None = None,
        recorder: Recorder | None = None,
        stop_requested: Callable[[], bool] | None = None,
    ) -> None:
        self.scenario = scenario
        self.design = design_scenario(scenario)
        sim = scenario.simulation
        self.until_s = until_s if until_s is not None else sim.until_s
        # The plant empties at its own pace: the horizon is the truth's where there is one.
        plant_design = true_design(scenario) or self.design
        self.horizon_s = self.until_s if self.until_s is not None else default_horizon_s(plant_design)
        self.sample_interval_s = sample_interval_s if sample_interval_s is not None else sim.sample_interval_s
        if not self.sample_interval_s > 0.0:
            raise SimulationError(f"sample interval must be > 0, got {self.sample_interval_s!r}")
        self.on_progress = on_progress
        self.env = env or simpy.Environment()
        self.controller = make_controller(scenario, self.design)
        self._check_size()
        self.budget_error: EventBudgetError | None = None
        on_probe = scenario.control.mode == "level" and scenario.sensors.level_probe
        watch = (self.controller.psi_high, self.controller.psi_low) if on_probe else ()
        watch = tuple(x for x in watch if 0.0 < x < 1.0)
        self.recorder: Recorder = recorder if recorder is not None else MemoryRecorder()
        self.stop_requested = stop_requested
        self.rows = self.events = 0
        self.plant = HopperPlant(
            self.env,
            plant_config(scenario, watch_levels=watch),
            row_sink=self._on_row,
            event_sink=self._on_event,
        )
        self.status = ""
        self.loop: Loop = loop if loop is not None else InProcessLoop()
        self.loop.start(self.env, self.plant, self.controller, scenario)
        self.cycle_starts_s = self.loop.cycle_starts_s
        self.peaks = CyclePeaks(self.cycle_starts_s)
        self._ticking = False

    def _on_row(self, row: tuple) -> None:
        self.rows += 1
        self.peaks.add(row[_T], row[_PSI], self.env.now)
        self.recorder.add_row(row)

    def _on_event(self, event: Any) -> None:
        self.events += 1
        self.recorder.add_event(event.to_dict())

    def _check_size(self) -> None:
        """Refuse a run whose samples and pulse cycles over its horizon exceed the budget.

        See :mod:`pulsectl.scenario.budget`.

        The loader checks the file against the shortest horizon; here the horizon is the run's
        own, and the pulse period may come from Eqs. 33-34, which scale with V_hopper.
        """
        sc = self.scenario
        t_op, t_idle = schedule_times(sc, self.design) if sc.control.mode == "schedule" else (None, None)
        period = t_op + t_idle if t_op is not None and t_idle is not None else None
        # The run's expected length: to until, else to the closed-form time to empty (the horizon
        # only where the silo would not empty).
        length = self.horizon_s
        if self.until_s is None and self.design.silo_discharge_time_s is not None:
            length = min(length, self.design.silo_discharge_time_s)
        samples = budget.rows_needed(length, sample_interval_s=self.sample_interval_s)
        rows = budget.rows_needed(length, sample_interval_s=self.sample_interval_s, period_s=period)
        if rows <= budget.MAX_TRACE_ROWS:
            return
        over = f"{length:.6g} s of simulated time would take {rows:,} trace rows or more"
        fits = f"at most {budget.longest_rows_text()}"
        if samples > budget.MAX_TRACE_ROWS:
            what = f"[simulation] sample_interval (or --sample-interval) = {self.sample_interval_s:.6g} s:"
            shortest = length / budget.MAX_TRACE_ROWS
            fix = f"sample at least every {shortest:.3g} s or give a shorter --until"
        elif sc.control.t_op_s is not None:
            what = f"[control] t_op + t_idle = {period:.6g} s:"
            fix = f"make it >= {budget.shortest_period_s(length):.3g} s or give a shorter --until"
        else:
            volume = self.design.hopper_volume_m3
            what = (
                f"[hopper] volume_below_gap = {volume:.6g} m^3 gives the Eqs. 33-34 pulse period "
                f"t_op + t_idle = {period:.6g} s, and"
            )
            fix = "give a larger volume_below_gap, fixed [control] t_op and t_idle, or a shorter --until"
        raise ScenarioError(f"{sc.source}: {what} {over}, {fits}: {fix}")

    def _sample(self, *, rows: bool):
        """Sample ticks on an absolute grid k·Δt (no drift): a trace row each where ``rows``, and the
        progress report. Without rows a tick leaves the plant alone (the answer is the same)."""
        k = 0
        interval = self.sample_interval_s if rows else max(self.sample_interval_s, self.horizon_s / 1000.0)
        while True:
            k += 1
            yield self.env.timeout(max(k * interval - self.env.now, 0.0))
            if rows:
                self.plant.sample()
            if self.on_progress is not None:
                self.on_progress(self.env.now, self.horizon_s)

    def _start_ticks(self) -> None:
        """The sample ticks, once: for a recorder that keeps rows, or for a progress report alone."""
        if self._ticking:
            return
        rows = getattr(self.recorder, "keeps_rows", True)
        if (rows or self.on_progress is not None) and self.sample_interval_s < float("inf"):
            self.env.process(self._sample(rows=rows))
        self._ticking = True

    def run(self) -> SimulationResult:
        """Run to empty, ``until`` or the horizon; a stop request or Ctrl-C ends it ``interrupted``."""
        env, stop = self.env, self.stop_requested
        self._start_ticks()
        end = env.timeout(max(self.horizon_s - env.now, 0.0))
        until = env.any_of([self.plant.done, end])
        try:
            # env.run(until=...) by hand, to ask for a stop between every two events. The loop runs
            # once per event (near a million over a CAN loop): SimPy's step bound once, and
            # ``until.processed`` read as what it is (no callbacks left).
            step = env.step
            while until.callbacks is not None:
                if stop is not None and stop():
                    self.status = "interrupted"
                    break
                step()
            else:
                if self.plant.done.triggered:
                    self.status = "empty"
                else:
                    self.status = "until" if self.until_s is not None else "horizon"
        except KeyboardInterrupt:
            if stop is not None:
                raise  # with a stop hook, a KeyboardInterrupt means "at once" (a second signal)
            self.status = "interrupted"
        except EventBudgetError as exc:
            self.status, self.budget_error = "event_budget", exc
        self.plant.sample()
        return self.result()

    def result(self, status: str | None = None) -> SimulationResult:
        """The result so far (also after an interruption); ``status`` overrides the run's."""
        status = status or self.status or "interrupted"
        recorder = self.recorder
        in_memory = isinstance(recorder, MemoryRecorder)
        return SimulationResult(
            scenario=self.scenario,
            design=self.design,
            status=status,
            message=self._message(status),
            trace=recorder.trace() if in_memory else None,
            events=list(recorder.events) if in_memory else None,
            summary=self.summary(status),
            rows=self.rows,
        )

    def _message(self, status: str) -> str:
        message = STATUSES[status]
        if status == "event_budget" and self.budget_error is not None:
            message = f"stopped: {self.budget_error}"
        if status == "horizon":
            message += f" ({self.horizon_s:.0f} s; give --until to run longer)"
        return message

    def summary(self, status: str) -> dict[str, Any]:
        """The summary JSON (SI units), from the plant's state and running aggregates."""
        plant, design = self.plant, self.design
        duration = plant.t_s
        total = plant.silo_kg + plant.hopper_kg + plant.discharged_kg
        peaks = self.peaks.result()
        t_op, t_idle = schedule_times(self.scenario, design)
        return {
            "scenario": self.scenario.name,
            "source": self.scenario.source,
            "status": status,
            "message": self._message(status),
            "mode": self.scenario.control.mode,
            "initial_mass_kg": plant.initial_mass_kg,
            "discharged_kg": plant.discharged_kg,
            "silo_mass_kg": plant.silo_kg,
            "hopper_mass_kg": plant.hopper_kg,
            "mass_balance_error_kg": total - plant.initial_mass_kg,
            "duration_s": duration,
            "silo_empty_time_s": plant.silo_empty_time_s,
            "mean_throughput_kg_s": plant.discharged_kg / duration if duration > 0.0 else 0.0,
            "cycles": self.controller.cycles,
            "max_psi": plant.max_psi,
            "psi_max": self.scenario.control.psi_max,
            "time_above_psi_max_vibrating_s": plant.time_above_psi_max_vibrating_s,
            "time_full_vibrating_s": plant.time_full_vibrating_s,
            "gap_bridged_time_s": plant.gap_bridged_time_s,
            "cycle_peak_psi": peaks,
            "t_op_s": t_op if self.scenario.control.mode == "schedule" else None,
            "t_idle_s": t_idle if self.scenario.control.mode == "schedule" else None,
            "until_s": self.until_s,
            "horizon_s": self.horizon_s,
            "sample_interval_s": self.sample_interval_s,
            "bus": self.loop.name,
            "ramp_up_s": self.scenario.drive.ramp_up_s,
            "ramp_down_s": self.scenario.drive.ramp_down_s,
            "design": _design_summary(design),
            "events": self.events,
            "schedule_applies": design.schedule_applies,
            "warnings": list(design.warnings),
            "truth": self._truth_summary(plant.discharged_kg / duration if duration > 0.0 else 0.0),
            **self._adaptive_summary(),
            **self.loop.summary(),
        }

    def _adaptive_summary(self) -> dict[str, Any]:
        """The summary's key of the controller's mode where its ``status()`` tells more (adaptive: alarm,
        reason, estimates and each cycle's plan)."""
        status = self.controller.status()
        return {} if status is None else {self.controller.mode: status}

    def _truth_summary(self, mean_throughput_kg_s: float) -> dict[str, Any] | None:
        """The summary's ``truth``: the plant's own design and how far the run is from its ideal.

        None without a ``[truth]``. ``throughput_ratio`` is the run's mean throughput over the
        true ṁ_II (1 is the most a pulsed outlet-limited hopper gives), ``max_psi_margin`` is
        psi_max − max Ψ (negative: the run overfilled the volume of the truth).
        """
        truth = true_design(self.scenario)
        if truth is None:
            return None
        outlet = truth.outlet.mass_flow_kg_s
        return {
            "design": _design_summary(truth),
            "overrides": _truth_overrides(self.scenario),
            "throughput_ratio": mean_throughput_kg_s / outlet if outlet > 0.0 else None,
            "max_psi_margin": self.scenario.control.psi_max - self.plant.max_psi,
        }


_T, _PSI = TRACE_COLUMNS.index("t_s"), TRACE_COLUMNS.index("psi")


def _design_summary(design: HopperDesign) -> dict[str, Any]:
    """A design's part of the summary: the Ψ_max schedule, ṁ_II and the throughput it gives."""
    return {
        "t_op_s": design.t_op_s,
        "t_idle_s": design.t_idle_s,
        "mean_throughput_kg_s": design.mean_throughput_kg_s,
        "silo_discharge_time_s": design.silo_discharge_time_s,
        "outlet_mass_flow_kg_s": design.outlet.mass_flow_kg_s,
        "gap_mass_flow_kg_s": design.gap.mass_flow_kg_s,
    }


def _truth_overrides(scenario: Scenario) -> dict[str, Any]:
    """The keys ``[truth]`` gives, as written: ``{"hopper.volume_below_gap": "0.06 m^3"}``."""
    truth = scenario.raw.get("truth") or {}
    return {
        f"{section}.{key}": value
        for section, table in truth.items()
        if isinstance(table, dict)
        for key, value in table.items()
    }


class CyclePeaks:
    """Peak Ψ of each cycle as a running aggregate over the rows: :func:`cycle_peaks` without the trace.

    ``starts_s`` is the run's list of cycle starts, which grows during the run
    (a start is registered at ``env.now``, possibly after rows of that same
    instant). A row is settled, i.e. assigned to its cycles, once the clock has
    passed its time, when no later start can precede it; until then it waits
    in a queue that holds only the rows of the present instant. Each settled
    row goes to the cycle it lies in and, if it is the first row at or after
    the next start, to both (Ψ is continuous there), exactly as
    :func:`cycle_peaks` cuts a whole trace.

    >>> starts = []
    >>> peaks = CyclePeaks(starts)
    >>> for t, psi in [(0.0, 0.1), (1.0, 0.5), (2.0, 0.3)]:
    ...     if t == 1.0:
    ...         starts.append(1.0)
    ...     peaks.add(t, psi, now_s=t)
    >>> peaks.result() == cycle_peaks(np.array([0.0, 1.0, 2.0]), np.array([0.1, 0.5, 0.3]), [1.0])
    True
    """

    def __init__(self, starts_s: list[float]) -> None:
        self.starts_s = starts_s
        self._next = 0  # index of the next start not yet reached by a settled row
        self._current: float | None = None  # running peak of the cycle in progress
        self._done: list[float] = []
        self._waiting: collections.deque[tuple[float, float]] = collections.deque()

    @property
    def waiting(self) -> int:
        """Rows held, not yet settled (those of the present instant)."""
        return len(self._waiting)

    def add(self, t_s: float, psi: float, now_s: float) -> None:
        """One row, made when the clock read ``now_s``."""
        self._waiting.append((t_s, psi))
        while self._waiting and self._waiting[0][0] < now_s:
            self._settle(*self._waiting.popleft())

    def _settle(self, t_s: float, psi: float) -> None:
        starts = self.starts_s
        while self._next < len(starts) and t_s >= starts[self._next]:
            if self._current is not None:
                self._done.append(max(self._current, psi))
            self._current = psi
            self._next += 1
        if self._current is not None:
            self._current = max(self._current, psi)

    def result(self) -> list[float]:
        """The peaks so far, the cycle in progress last (settles every waiting row)."""
        while self._waiting:
            self._settle(*self._waiting.popleft())
        tail = [] if self._current is None else [self._current]
        return [float(p) for p in [*self._done, *tail]]


def cycle_peaks(t_s: np.ndarray, psi: np.ndarray, starts_s: list[float]) -> list[float]:
    """Peak Ψ of each cycle (operation start to the next), from the trace.

    Ψ is monotone between trace rows (every turning point is an event), so the
    largest row of a cycle is its exact peak.
    """
    if not starts_s or t_s.size == 0:
        return []
    edges = np.searchsorted(t_s, np.asarray(starts_s), side="left")
    bounds = [*edges.tolist(), t_s.size]
    peaks = []
    for a, b in itertools.pairwise(bounds):
        # The row at the next start belongs to both cycles (Ψ is continuous there).
        stop = min(b + 1, t_s.size)
        if stop > a:
            peaks.append(float(np.max(psi[a:stop])))
    return peaks


def simulate(
    scenario: Scenario, *, out_dir: Any = None, plot: bool = True, **kwargs: Any
) -> SimulationResult:
    """Run a scenario; see :class:`Simulation` for the keyword arguments.

    Without ``out_dir`` the result holds the trace and the events. With it,
    they are streamed into that directory's files (one run's set, swapped in
    whole at the end; see :mod:`pulsectl.simulation.outputs`) and the result holds the
    summary only, so memory stays flat however long the run.
    """
    if out_dir is None:
        return Simulation(scenario, **kwargs).run()
    with OutputSet(out_dir, option="out_dir") as out:
        result = Simulation(scenario, recorder=out, **kwargs).run()
        out.finish(result.summary, plot=plot)
    return result
