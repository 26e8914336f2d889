"""The discrete-event plant: one silo, its vibrating hopper, the drive and the sensors, on SimPy.

State: powder in the silo, in the volume below the gap (Ψ·ρ_b·V_hopper), and
discharged; the drive's frequency, which ramps linearly towards its target.
Between events the state follows the closed form (constant flows, or the exact
integral of the flows over a linear ramp, :meth:`FlowModel.ramp_integral`);
every crossing (the gap or outlet opening or closing as b_min crosses the width
during a ramp, Ψ reaching a watched level, 0 or 1, the two flows balancing,
the silo emptying, consolidation setting in) is computed from that trajectory
by root finding, never by small time steps.

Mass moves only from the silo into the hopper volume and from there out, so
silo + hopper + discharged equals the initial mass to round-off at every instant.

Regimes of the volume below the gap (Eq. 32 with its two bounds):

- ``filling``/``draining``: V·ρ_b·dΨ/dt = ṁ_I − ṁ_II;
- ``passing`` (Ψ = 0, ṁ_I <= ṁ_II): the outlet passes what the gap delivers;
- ``throttled`` (Ψ = 1, ṁ_I >= ṁ_II): the gap is throttled to what the outlet
  takes (region II of Fig. 6).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from plant_model.errors import EventBudgetError, ModelError
from plant_model.faults import SPIKES_PER_READING, PlantFault
from plant_model.flows import FlowModel, brentq, flow_model_of
from plant_model.hopper import HopperGeometry
from plant_model.materials import AIR, Fluid, Powder
from plant_model.settings import (
    OUTLET_IDLE_BEHAVIOURS,
    ConsolidationSettings,
    SensorSettings,
)
from plant_model.vibration import Drive, VibrationCurve

if TYPE_CHECKING:  # the plant runs in the caller's environment; importing it needs no simpy
    import simpy

#: Ψ closer than this to a level counts as at the level (guards re-triggering).
PSI_TOL = 1e-12
#: Most events one plant may emit. An event adds about two trace rows, and a row about 480 bytes
#: with its share of a run's result, so this is about 1 GB of trace: more is no run a machine holds.
MAX_EVENTS = 1_000_000
#: Most events per simulated second, on average from the start, once RATE_GRACE_EVENTS are made.
#: A controller commands the drive at most once a CAN command cycle (20 ms) and a command gives a
#: handful of events (the edge, openings, the balance, levels: under 10), about 500 a second; a
#: plant making more than twice that is switching at a rate no hopper has (a volume of a few
#: grams, a level band of nothing), and would run for ever on its own round-off.
MAX_EVENT_RATE_HZ = 1000.0
RATE_GRACE_EVENTS = 10_000
#: Drive states, as the drive status reports them.
DRIVE_STATES = ("off", "accelerating", "running", "decelerating", "fault")


@dataclass(frozen=True)
class PlantConfig:
    """Everything the plant needs, in SI units.

    ``psi_max`` sets the level above which vibration counts as consolidating
    exposure; ``watch_levels`` are extra Ψ levels whose crossings are events
    (a level controller's thresholds, say).
    """

    hopper: HopperGeometry
    powder: Powder
    drive: Drive
    fill_mass_kg: float
    air: Fluid = AIR
    vibration: VibrationCurve = field(default_factory=VibrationCurve)
    outlet_when_idle: str = "keeps_flowing"
    sensors: SensorSettings = field(default_factory=SensorSettings)
    consolidation: ConsolidationSettings = field(default_factory=ConsolidationSettings)
    psi_max: float = 0.8
    initial_psi: float = 0.0
    watch_levels: tuple[float, ...] = ()
    #: Faults of the sensors and the drive (:mod:`plant_model.faults`).
    faults: tuple[PlantFault, ...] = ()

    def __post_init__(self) -> None:
        if self.outlet_when_idle not in OUTLET_IDLE_BEHAVIOURS:
            raise ModelError(
                f"outlet_when_idle must be one of {OUTLET_IDLE_BEHAVIOURS}, got {self.outlet_when_idle!r}"
            )
        if not (math.isfinite(self.fill_mass_kg) and self.fill_mass_kg >= 0.0):
            raise ModelError(f"fill_mass_kg must be >= 0, got {self.fill_mass_kg!r}")
        if not 0.0 < self.psi_max <= 1.0:
            raise ModelError(f"psi_max must be in (0, 1], got {self.psi_max!r}")
        if not 0.0 <= self.initial_psi <= 1.0:
            raise ModelError(f"initial_psi must be in [0, 1], got {self.initial_psi!r}")
        for level in self.watch_levels:
            if not 0.0 < level < 1.0:
                raise ModelError(f"watch levels must be in (0, 1), got {level!r}")
        n_switches = len(self.sensors.level_switches)
        for f in self.faults:
            i = f.switch_index()
            missing = n_switches == 0 or (i is not None and i >= n_switches)
            if f.target.startswith("level_switch") and missing:
                raise ModelError(
                    f"{f.target}: the plant has {n_switches} level switch(es); the fault would never apply"
                )
            if f.target == "hopper_load_cells" and not self.sensors.hopper_load_cells:
                raise ModelError("hopper_load_cells: the plant weighs no hopper; the fault would never apply")

    def inputs(self) -> PlantInputs:
        """What the flows of this plant depend on (:class:`PlantInputs`)."""
        return PlantInputs(
            hopper=self.hopper,
            powder=self.powder,
            air=self.air,
            vibration=self.vibration,
            drive=self.drive,
            outlet_when_idle=self.outlet_when_idle,
        )


@dataclass(frozen=True)
class PlantInputs:
    """What the flows of a plant depend on, without its fill, sensors and levels (SI units; picklable).

    The cycle evaluators of ``pulsectl.analysis`` take these; :meth:`PlantConfig.inputs` gives them.
    """

    hopper: HopperGeometry
    powder: Powder
    air: Fluid
    vibration: VibrationCurve
    drive: Drive
    outlet_when_idle: str = "keeps_flowing"

    def flow_model(self) -> FlowModel:
        """ṁ_I(f) and ṁ_II(f) of these inputs (:class:`plant_model.flows.FlowModel`)."""
        return flow_model_of(self)


@dataclass(frozen=True)
class Observation:
    """What the sensors and the drive report at one instant (noise and quantisation applied)."""

    time_s: float
    mass_kg: float  # load cells: silo plus hopper contents
    level_psi: float | None  # continuous level measurement of Ψ; None without a level probe
    switches: tuple[bool, ...]  # point level switches, in the order of SensorSettings.level_switches
    drive_state: str
    frequency_hz: float
    drive_fault: int = 0
    hopper_mass_kg: float | None = None  # a weighed vibrating hopper: powder in it; None without one


@dataclass
class PlantEvent:
    """One event of the plant: a crossing, a command or a drive edge."""

    time_s: float
    kind: str
    detail: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"t_s": self.time_s, "event": self.kind, **self.detail}


#: Columns of the trace, in order.
TRACE_COLUMNS = (
    "t_s",
    "silo_mass_kg",
    "hopper_mass_kg",
    "discharged_kg",
    "psi",
    "frequency_hz",
    "peak_velocity_m_s",
    "gap_flow_kg_s",
    "outlet_flow_kg_s",
    "drive_state",
    "gap_bridged",
    "consolidated",
    "event",
)


def _reading(value: float, noise: float, resolution: float, rng: np.random.Generator) -> float:
    """A sensor's reading of ``value``: Gaussian noise of σ ``noise``, then rounded to ``resolution``."""
    if noise > 0.0:
        value += float(rng.normal(0.0, noise))
    if resolution > 0.0:
        value = round(value / resolution) * resolution
    return value


class HopperPlant:
    """The plant as a SimPy process: mass balance, drive ramps, bridging, sensors.

    Parameters
    ----------
    env : simpy.Environment
        The environment it runs in (also a ``simpy.rt.RealtimeEnvironment``).
    config : PlantConfig
    record : bool
        Make trace rows and keep events (default True); False makes neither.
    row_sink : callable, optional
        Called with each trace row (a tuple in :data:`TRACE_COLUMNS` order) as
        it is made; default ``rows.append``, which keeps them in :attr:`rows`.
        A sink that writes the row to a file keeps memory flat on long runs.
    event_sink : callable, optional
        Called with each :class:`PlantEvent` when ``record``; default
        ``events.append`` (:attr:`events`).
    on_event : callable, optional
        Called with each :class:`PlantEvent` as it happens (to stream a log).
    max_events, max_event_rate_hz : int, float
        The event budget: :class:`EventBudgetError` once the plant has emitted more than
        ``max_events``, or (past RATE_GRACE_EVENTS) more than ``max_event_rate_hz`` per
        simulated second on average. Defaults :data:`MAX_EVENTS`, :data:`MAX_EVENT_RATE_HZ`.
    flows : FlowModel, optional
        The flows of ``config`` (``flow_model_of(config)``, built where not given): plants of
        one config may share one, and its tables and memos with it.

    Notes
    -----
    Drive it with :meth:`command` (from a controller process); read it with
    :meth:`observe`; wait for its next event with ``yield plant.changed``; it
    fires :attr:`done` once silo and hopper are empty.
    """

    def __init__(
        self,
        env: simpy.Environment,
        config: PlantConfig,
        *,
        record: bool = True,
        on_event: Callable[[PlantEvent], None] | None = None,
        row_sink: Callable[[tuple], None] | None = None,
        event_sink: Callable[[PlantEvent], None] | None = None,
        max_events: int = MAX_EVENTS,
        max_event_rate_hz: float = MAX_EVENT_RATE_HZ,
        flows: FlowModel | None = None,
    ) -> None:
        self.env = env
        self.max_events = max_events
        self.max_event_rate_hz = max_event_rate_hz
        self.event_count = 0
        self.config = config
        # A FlowModel holds only what the config fixes (flows, opening frequencies, tables, memos):
        # plants of one config may share one and its tables, built once (tune's grid on the plant).
        self.flows = flows if flows is not None else flow_model_of(config)
        self.capacity_kg = self.flows.capacity_kg
        self.record = record
        self.on_event = on_event
        self._rng = np.random.default_rng(config.sensors.seed)
        #: Each point level switch as its last crossing left it: covered from a rising crossing on,
        #: free from a falling one on. Away from its level a switch reads Ψ >= level; at the level
        #: (the crossing instant, where Ψ equals it) it reads the side Ψ is heading to.
        self._switches = [config.initial_psi >= x - PSI_TOL for x in config.sensors.level_switches]
        # The hopper's load cells draw from a stream of their own: adding them leaves the others' draws.
        self._hopper_rng = np.random.default_rng([config.sensors.seed, 1])
        # Faults (plant_model.faults): their draws from a third stream, each one's next edge (its
        # start, a flicker's turn, its end: an event), the readings held by the stuck ones.
        self.faults = config.faults
        self._fault_rng = np.random.default_rng([config.sensors.seed, 2])
        self._fault_edges = [f.start_s for f in self.faults]
        self._held: dict[int, float] = {}
        levels = {config.psi_max, *config.sensors.level_switches, *config.watch_levels}
        self._levels = sorted(x for x in levels if 0.0 < x < 1.0)
        # Inventory and time of the state.
        self.t_s = float(env.now)
        self.initial_mass_kg = config.fill_mass_kg + config.initial_psi * self.capacity_kg
        self.silo_kg = config.fill_mass_kg
        self.hopper_kg = config.initial_psi * self.capacity_kg
        self.discharged_kg = 0.0
        # Drive: frequency f(t) = f0 + rate·(t − t_f0) until the target.
        self.frequency_hz = 0.0
        self.target_hz = 0.0
        self.rate_hz_s = 0.0
        self.run_requested = False
        self.commanded_hz = 0.0
        self.fault = 0
        # Consolidation and the integrals the summary reports.
        self.exposure_s = 0.0
        self.consolidated = False
        self.max_psi = config.initial_psi
        self._peak_psi = config.initial_psi  # since the last take_peak_psi()
        # Peak Ψ of each run (run request after a stop to the next): run_peaks_psi().
        self._run_peaks: list[float] = []
        self._run_peak = config.initial_psi
        self._runs = 0
        self.time_above_psi_max_vibrating_s = 0.0
        self.time_full_vibrating_s = 0.0
        self.gap_bridged_time_s = 0.0
        self.silo_empty_time_s: float | None = 0.0 if config.fill_mass_kg == 0.0 else None
        self.rows: list[tuple] = []
        self.events: list[PlantEvent] = []
        self._row_sink = row_sink if row_sink is not None else self.rows.append
        self._event_sink = event_sink if event_sink is not None else self.events.append
        self.changed: simpy.Event = env.event()
        self.done: simpy.Event = env.event()
        self._wake: simpy.Event = env.event()
        self._planned: tuple[float, str, Any] | None = None
        self.process = env.process(self._run())

    # -- public interface -----------------------------------------------------

    def take_peak_psi(self) -> float:
        """The highest Ψ since the start or the last call, in [0, 1]; the next peak starts at Ψ now.

        A cycle evaluator calls it at the end of each period to get that period's peak
        (:attr:`max_psi` keeps the peak of the whole run).
        """
        self._advance(self.env.now)
        peak, self._peak_psi = self._peak_psi, self.psi
        return peak

    def run_peaks_psi(self) -> list[float]:
        """Peak Ψ of each run so far: from each run request after a stop to the next, the last to now.

        What a drive on a bus sees as its cycles (it knows run requests, not the controller's
        cycle count); empty before the first start.
        """
        if not self._runs:
            return []
        # Not _catch_up(): an event it took without a re-plan would be taken again by the process.
        self._advance(self.env.now)
        return [*self._run_peaks, max(self._run_peak, self.psi)]

    def _note_psi(self, psi: float) -> None:
        self.max_psi = max(self.max_psi, psi)
        self._peak_psi = max(self._peak_psi, psi)
        self._run_peak = max(self._run_peak, psi)

    @property
    def psi(self) -> float:
        """Filling degree Ψ of the volume below the gap."""
        return self.hopper_kg / self.capacity_kg

    @property
    def drive_state(self) -> str:
        if self.fault:
            return "fault"
        if self.rate_hz_s > 0.0:
            return "accelerating"
        if self.rate_hz_s < 0.0:
            return "decelerating"
        return "running" if self.frequency_hz > 0.0 else "off"

    @property
    def gap_bridged(self) -> bool:
        """The gap bridges, so it passes nothing: b_gap <= b_min,wedge at the present v_peak.

        Includes the drive off, except for a gap wider than b_min,wedge at rest, which never bridges.
        """
        return self._bridged_at(self.frequency_hz)

    def _bridged_at(self, frequency_hz: float) -> bool:
        return not self.flows.gap_flows_at_rest and frequency_hz <= self.flows.gap_open_hz

    def command(self, run: bool, frequency_hz: float | None = None) -> None:
        """Command the drive: run at ``frequency_hz`` (default the scenario's), or stop.

        Takes effect at ``env.now``; the frequency then ramps at the drive's rates.
        """
        self._catch_up()
        f_cmd = self.config.drive.frequency_hz if frequency_hz is None else float(frequency_hz)
        if not (math.isfinite(f_cmd) and f_cmd >= 0.0):
            raise ModelError(f"commanded frequency must be >= 0, got {f_cmd!r}")
        changed = (bool(run), f_cmd) != (self.run_requested, self.commanded_hz)
        if run and not self.run_requested:  # a run request after a stop: a new run's peak begins
            if self._runs:
                self._run_peaks.append(self._run_peak)
            self._runs += 1
            self._run_peak = self.psi
        if changed:
            self._row("")  # the state just before the edge, so the trace steps where the drive does
        self.run_requested, self.commanded_hz = bool(run), f_cmd
        self._set_target(self._drive_target())
        if changed:
            self._emit("command", run=bool(run), frequency_hz=f_cmd)
        self._poke()

    def trip(self, code: int) -> None:
        """Latch a drive fault: the drive ramps to stop and ignores run requests until :meth:`reset`."""
        self._catch_up()
        if not self.fault:
            self._row("")
            self.fault = int(code)
            self._set_target(0.0)
            self._emit("drive_fault", code=int(code))
        self._set_target(0.0)
        self._poke()

    def reset(self) -> None:
        """Clear a latched drive fault; the drive stays stopped until the next run command."""
        self._catch_up()
        if self.fault:
            self.fault = 0
            self.run_requested = False
            self._emit("fault_reset")
        self._poke()

    def observe(self) -> Observation:
        """The sensors now: load cells, level Ψ, switches, drive state and frequency, hopper mass.

        Noise is drawn only where a sensor exists and is noisy: the silo's load cells and the
        level probe from one stream (in that order), the hopper's load cells from their own,
        so adding them leaves the other readings' draws as they were.
        """
        self._advance(self.env.now)
        s = self.config.sensors
        mass = _reading(
            self._faulty_mass("load_cells", self.silo_kg + self.hopper_kg),
            s.mass_noise_kg,
            s.mass_resolution_kg,
            self._rng,
        )
        mass = self._faulty_reading("load_cells", mass)
        level = None
        if s.level_probe:
            level = min(max(_reading(self.psi, s.level_noise, s.level_resolution, self._rng), 0.0), 1.0)
        hopper = self.weigh_hopper()
        psi = self.psi
        switches = tuple(
            psi > x + PSI_TOL or (psi >= x - PSI_TOL and covered)
            for x, covered in zip(s.level_switches, self._switches, strict=True)
        )
        return Observation(
            time_s=self.t_s,
            mass_kg=max(mass, 0.0),
            level_psi=level,
            switches=self._faulty_switches(switches) if self.faults else switches,
            drive_state=self.drive_state,
            frequency_hz=self.frequency_hz,
            drive_fault=self.fault,
            hopper_mass_kg=hopper,
        )

    def weigh_hopper(self) -> float | None:
        """The reading of the vibrating hopper's load cells now, kg; None where it has none."""
        s = self.config.sensors
        if not s.hopper_load_cells:
            return None
        self._advance(self.env.now)
        reading = _reading(
            self._faulty_mass("hopper_load_cells", self.hopper_kg),
            s.hopper_mass_noise_kg,
            s.hopper_mass_resolution_kg,
            self._hopper_rng,
        )
        return max(self._faulty_reading("hopper_load_cells", reading), 0.0)

    # -- faults (plant_model.faults) ---------------------------------------------------

    def _active(self, target: str, kinds: tuple[str, ...] | None = None):
        t = self.t_s
        for i, f in enumerate(self.faults):
            if f.target == target and f.active(t) and (kinds is None or f.kind in kinds):
                yield i, f

    def _faulty_mass(self, target: str, true_kg: float) -> float:
        """What faulty load cells measure of ``true_kg`` before their own noise and resolution."""
        if not self.faults:
            return true_kg
        value = true_kg
        for _, f in self._active(target, ("gain",)):
            value *= float(f.value)  # type: ignore[arg-type]
        for _, f in self._active(target, ("offset", "drift")):
            value += float(f.value) * ((self.t_s - f.start_s) if f.kind == "drift" else 1.0)  # type: ignore[arg-type]
        return value

    def _faulty_reading(self, target: str, reading: float) -> float:
        """A reading with a fault's noise and spikes added, or the one a stuck fault holds."""
        if not self.faults:
            return reading
        for _, f in self._active(target, ("noise",)):
            reading += float(self._fault_rng.normal(0.0, float(f.value)))  # type: ignore[arg-type]
        for _, f in self._active(target, ("spikes",)):
            u = float(self._fault_rng.random())
            if u < SPIKES_PER_READING:
                reading += float(f.value) * (1.0 if u < 0.5 * SPIKES_PER_READING else -1.0)  # type: ignore[arg-type]
        for i, _ in self._active(target, ("stuck",)):
            return self._held.setdefault(i, reading)
        return reading

    def _faulty_switches(self, switches: tuple[bool, ...]) -> tuple[bool, ...]:
        out = list(switches)
        t = self.t_s
        for f in self.faults:
            if not (f.target.startswith("level_switch") and f.active(t)):
                continue
            i = f.switch_index()
            if f.kind == "flicker":
                state = math.floor((t - f.start_s) / f.period_s + 1e-9) % 2 == 0
            else:
                state = f.kind == "stuck_on"
            for j in range(len(out)) if i is None else (i,):
                out[j] = state
        return tuple(out)

    def _drive_target(self) -> float:
        """The frequency the drive goes to: the command's, unless a trip or a drive fault says otherwise."""
        if self.fault:
            return 0.0  # a latched trip stops it, faulty or not
        want = self.commanded_hz if self.run_requested else 0.0
        if not self.faults:
            return want
        kinds = {f.kind for _, f in self._active("drive")}
        if "no_start" in kinds and self.frequency_hz == 0.0 and self.target_hz == 0.0:
            want = 0.0
        if "no_stop" in kinds and want < self.target_hz:
            want = self.target_hz
        return want

    def _ramp_factor(self) -> float:
        factor = 1.0
        for _, f in self._active("drive", ("slow_ramp",)):
            factor *= float(f.value)  # type: ignore[arg-type]
        return factor

    def drive_status(self) -> tuple[str, float, int]:
        """What the drive reports of itself now: (state, frequency in Hz, fault code).

        The drive's part of :meth:`observe`, without the sensors (and without drawing their noise).
        """
        self._advance(self.env.now)
        return self.drive_state, self.frequency_hz, self.fault

    def sample(self) -> None:
        """Advance to ``env.now`` and record a trace row."""
        self._advance(self.env.now)
        self._row("")

    def current_flows(self) -> tuple[float, float]:
        """The realised (ṁ_I, ṁ_II) now, after the bounds of the volume, in kg/s."""
        q_in, q_out = self._available(self.frequency_hz)
        regime = self._regime(q_in, q_out)
        return self._realised(regime, q_in, q_out)

    # -- state snapshot --------------------------------------------------------------

    def snapshot(self) -> dict[str, Any]:
        """The plant's state at ``env.now`` as plain numbers, lists and dicts (JSON-able).

        A new plant of the same config on an environment that starts at the snapshot's time
        takes it with :meth:`restore` and runs on as this one does from here. Taking a snapshot
        is a command that changes nothing: the event due now is taken and the plant plans
        anew, as after :meth:`command` (so this plant and a restored one plan from one state).
        """
        self._catch_up()
        self._poke()
        state = {name: _plain(getattr(self, name)) for name in _SNAPSHOT_FIELDS}
        state["rng"] = _plain(self._rng.bit_generator.state)
        state["hopper_rng"] = _plain(self._hopper_rng.bit_generator.state)
        state["fault_rng"] = _plain(self._fault_rng.bit_generator.state)
        state["done"] = self.done.triggered
        return state

    def restore(self, state: dict[str, Any]) -> None:
        """Take a :meth:`snapshot` into this plant, new on an environment at the snapshot's time.

        Raises ModelError where the plant has already run or the clock is not the snapshot's.
        """
        if self.env.now != state["t_s"]:
            raise ModelError(f"a snapshot of t = {state['t_s']!r} s restored at t = {self.env.now!r} s")
        if self._planned is not None or self.event_count:
            raise ModelError("a snapshot is restored into a new plant, not into one that has run")
        for name in _SNAPSHOT_FIELDS:
            value = state[name]
            setattr(self, name, list(value) if isinstance(value, list) else value)
        self._rng.bit_generator.state = state["rng"]
        self._hopper_rng.bit_generator.state = state["hopper_rng"]
        self._fault_rng.bit_generator.state = state["fault_rng"]
        self._held = {int(k): float(v) for k, v in state["_held"].items()}  # JSON's keys are text
        if state["done"] and not self.done.triggered:
            self.done.succeed(self.t_s)

    # -- the process -------------------------------------------------------------

    def _run(self):
        self._row("start")
        while True:
            if self.silo_kg <= 0.0 and self.hopper_kg <= 0.0 and not self.done.triggered:
                self._emit("empty")
                self.done.succeed(self.env.now)
            t_event, kind, data = self._next_event()
            self._planned = (t_event, kind, data)
            self._wake = self.env.event()
            if math.isinf(t_event):
                yield self._wake
                continue
            delay = max(t_event - self.env.now, 0.0)
            timer = self.env.timeout(delay)
            yield timer | self._wake
            if self._wake.triggered:
                continue  # a command changed the trajectory (after taking any event due now): plan anew
            self._planned = None
            self._advance(t_event)
            self._apply(kind, data)

    def _catch_up(self) -> None:
        """Advance to ``env.now`` and take the planned event if it is due now.

        A command at the very instant of a planned event (SimPy may run the
        command's process first) must not swallow the event: the trajectory up
        to now is unchanged, so the event holds and is taken before the command.
        """
        now = self.env.now
        planned = self._planned
        if planned is not None and planned[0] <= now + 1e-12 * max(1.0, abs(now)):
            self._planned = None
            self._advance(planned[0])
            self._apply(planned[1], planned[2])
        self._advance(now)

    def _poke(self) -> None:
        if not self._wake.triggered:
            self._wake.succeed()

    def _emit(self, kind: str, **detail: Any) -> None:
        self._spend_event()
        event = PlantEvent(self.t_s, kind, detail)
        if self.record:
            self._event_sink(event)
            self._row(kind)
        if self.on_event is not None:
            self.on_event(event)
        old, self.changed = self.changed, self.env.event()
        old.succeed(event)

    def _spend_event(self) -> None:
        """Count one event against the budget; raise EventBudgetError where it is spent."""
        self.event_count += 1
        n, t = self.event_count, self.t_s
        if n > self.max_events:
            reason = f"more than the {self.max_events:,} events a run may make"
        elif n > RATE_GRACE_EVENTS and n > self.max_event_rate_hz * t:
            reason = f"{n / t if t > 0.0 else math.inf:.3g} a second, more than {self.max_event_rate_hz:g}"
        else:
            return
        raise EventBudgetError(
            f"the plant made {n:,} events in {t:.6g} s of simulated time ({reason}): something switches "
            "faster than any hopper can (a tiny volume_below_gap, a narrow level band, a short pulse period)",
            t,
            n,
        )

    def _row(self, event: str) -> None:
        if not self.record:
            return
        q_in, q_out = self.current_flows()
        self._row_sink(
            (
                self.t_s,
                self.silo_kg,
                self.hopper_kg,
                self.discharged_kg,
                self.psi,
                self.frequency_hz,
                2.0 * math.pi * self.frequency_hz * self.config.drive.amplitude_m,
                q_in,
                q_out,
                self.drive_state,
                self.gap_bridged,
                self.consolidated,
                event,
            )
        )

    # -- drive ---------------------------------------------------------------------

    def _set_target(self, target_hz: float) -> None:
        d = self.config.drive
        slow = self._ramp_factor() if self.faults else 1.0
        self.target_hz = target_hz
        if target_hz > self.frequency_hz:
            if d.ramp_up_s == 0.0:
                self.frequency_hz, self.rate_hz_s = target_hz, 0.0
            else:
                self.rate_hz_s = d.frequency_hz / (d.ramp_up_s * slow)
        elif target_hz < self.frequency_hz:
            if d.ramp_down_s == 0.0:
                self.frequency_hz, self.rate_hz_s = target_hz, 0.0
            else:
                self.rate_hz_s = -d.frequency_hz / (d.ramp_down_s * slow)
        else:
            self.rate_hz_s = 0.0

    def _frequency_after(self, dt: float) -> float:
        f = self.frequency_hz + self.rate_hz_s * dt
        return min(f, self.target_hz) if self.rate_hz_s > 0.0 else max(f, self.target_hz)

    def _ramp_left_s(self) -> float:
        if self.rate_hz_s == 0.0:
            return math.inf
        return max((self.target_hz - self.frequency_hz) / self.rate_hz_s, 0.0)

    # -- flows and regimes ---------------------------------------------------------

    def _available(self, f: float) -> tuple[float, float]:
        """Flows the bottlenecks can pass at frequency f, before the bounds of the volume."""
        q_gap, q_out = self.flows.flows_at(f)  # >= 0 (FlowModel clamps its tables' round-off)
        if self.silo_kg <= 0.0:
            q_gap = 0.0
        if self.consolidated:
            q_out *= self.config.consolidation.outlet_flow_factor
        return q_gap, q_out

    def _regime(self, q_in: float, q_out: float) -> str:
        psi = self.psi
        if psi <= PSI_TOL and q_in <= q_out:
            return "passing"
        if psi >= 1.0 - PSI_TOL and q_in >= q_out:
            return "throttled"
        return "filling" if q_in > q_out else "draining"

    @staticmethod
    def _realised(regime: str, q_in: float, q_out: float) -> tuple[float, float]:
        if regime == "passing":
            return q_in, q_in
        if regime == "throttled":
            return q_out, q_out
        return q_in, q_out

    def _masses(self, dt: float, f1: float | None = None) -> tuple[float, float]:
        """Mass (into the volume, out of it) over the next dt in the present regime, no event inside.

        ``f1``: the frequency after dt where the caller has it (:meth:`_frequency_after`).
        """
        if dt <= 0.0:
            return 0.0, 0.0
        f0 = self.frequency_hz
        if f1 is None:
            f1 = self._frequency_after(dt)
        factor = self.config.consolidation.outlet_flow_factor if self.consolidated else 1.0
        if f0 == f1:
            q_in, q_out = self._available(f0)
            regime = self._regime(q_in, q_out)
            r_in, r_out = self._realised(regime, q_in, q_out)
            return r_in * dt, r_out * dt
        # FlowModel.ramp_integral is >= 0 (it clamps its tabulated antiderivative's round-off).
        m_gap = 0.0 if self.silo_kg <= 0.0 else self.flows.ramp_integral("gap", f0, f1, dt)
        m_out = factor * self.flows.ramp_integral("outlet", f0, f1, dt)
        # The regime at the start of the interval holds throughout (balance crossings are events).
        regime = self._regime(*self._available_just_after())
        if regime == "passing":
            return m_gap, m_gap
        if regime == "throttled":
            return m_out, m_out
        return m_gap, m_out

    def _advance(self, t: float) -> None:
        """Move the state along its closed-form trajectory to time t (no event may lie before t)."""
        dt = t - self.t_s
        if dt <= 0.0:
            return
        vibrating = self.frequency_hz > 0.0 or self.rate_hz_s > 0.0
        psi0 = self.hopper_kg / self.capacity_kg  # self.psi, inline: this runs at every frame of a CAN loop
        # The drive's frequency after dt, once: moving the masses leaves the drive alone.
        f1 = self._frequency_after(dt)
        m_in, m_out = self._masses(dt, f1)
        m_in = min(m_in, self.silo_kg)
        new_hopper = self.hopper_kg + m_in - m_out
        # Round-off at the bounds: keep Ψ in [0, 1] and the mass balance closed.
        if new_hopper < 0.0:
            # The outlet passes what there is. Not m_out + new_hopper: where m_in is below the
            # round-off of m_out (a crumb of a fill) that difference is 0 and the crumb is lost.
            m_out = self.hopper_kg + m_in
            new_hopper = 0.0
        elif new_hopper > self.capacity_kg:
            m_in -= new_hopper - self.capacity_kg
            new_hopper = self.capacity_kg
        self.silo_kg -= m_in
        if self.silo_kg < 1e-12 * self.initial_mass_kg:
            # The silo-empty event lands within round-off; move the crumb on.
            new_hopper += self.silo_kg
            self.silo_kg = 0.0
        self.hopper_kg = new_hopper
        self.discharged_kg += m_out
        psi1 = new_hopper / self.capacity_kg
        self._note_psi(psi1)
        # Integrals over the interval: Ψ is monotone within it, levels are events.
        above = min(psi0, psi1) >= self.config.psi_max - PSI_TOL and max(psi0, psi1) > self.config.psi_max
        if vibrating and above:
            self.time_above_psi_max_vibrating_s += dt
            if not self.consolidated and self.config.consolidation.model == "step":
                self.exposure_s += dt
        if vibrating and min(psi0, psi1) >= 1.0 - PSI_TOL:
            self.time_full_vibrating_s += dt
        # Openings are events, so the interval is bridged or not throughout: judge at its middle,
        # which round-off at the opening frequency cannot move to the wrong side. (At a constant
        # frequency the middle's is f1: f + 0 * dt either way.)
        if self._bridged_at(f1 if self.rate_hz_s == 0.0 else self._frequency_after(0.5 * dt)):
            self.gap_bridged_time_s += dt
        self.frequency_hz = f1
        if self.rate_hz_s != 0.0 and f1 == self.target_hz:
            self.rate_hz_s = 0.0
        self.t_s = t

    # -- events -----------------------------------------------------------------

    def _next_event(self) -> tuple[float, str, Any]:
        """Earliest coming event on the present trajectory: (time, kind, data)."""
        now = self.t_s
        best: list[tuple[float, str, Any]] = [(math.inf, "", None)]
        ramp = self._ramp_left_s()
        if math.isfinite(ramp):
            best.append((now + ramp, "ramp_end", None))
            for f_open, kind in ((self.flows.gap_open_hz, "gap"), (self.flows.outlet_open_hz, "outlet")):
                if not math.isfinite(f_open) or f_open <= 0.0:
                    continue
                tau = (f_open - self.frequency_hz) / self.rate_hz_s
                if 0.0 < tau < ramp:
                    opening = self.rate_hz_s > 0.0
                    best.append((now + tau, f"{kind}_{'opens' if opening else 'closes'}", f_open))
        horizon = min(ramp, min(t for t, _, _ in best) - now)
        q_in, q_out = self._available_just_after()
        regime = self._regime(q_in, q_out)
        # The silo emptying. First, because it bounds the searches below: once it is empty the
        # gap passes nothing, so Ψ may turn inside the interval and a level search on a ramp,
        # which assumes Ψ monotone up to its horizon, would step over a crossing (Ψ above 1).
        r_in = self._realised(regime, q_in, q_out)[0]
        if self.silo_kg > 0.0 and (r_in > 0.0 or math.isfinite(ramp)):
            tau = self._time_to_silo_empty(r_in, ramp)
            if tau is not None:
                best.append((now + tau, "silo_empty", None))
                horizon = min(horizon, tau)
        if math.isfinite(ramp):
            tau = self._balance_crossing(horizon)
            if tau is not None:
                best.append((now + tau, "balance", self._frequency_after(tau)))
                horizon = tau
        if regime in ("filling", "draining"):
            rising = regime == "filling"
            psi = self.psi
            targets = (
                [x for x in [*self._levels, 1.0] if x > psi + PSI_TOL]
                if rising
                else [x for x in [0.0, *self._levels] if x < psi - PSI_TOL]
            )
            if targets:
                level = min(targets) if rising else max(targets)
                tau = self._time_to_level(level, q_in, q_out, horizon, ramp)
                if tau is not None:
                    kind = "full" if level == 1.0 else "hopper_empty" if level == 0.0 else "level"
                    best.append((now + tau, kind, (level, rising)))
        # Consolidation setting in.
        c = self.config.consolidation
        vibrating = self.frequency_hz > 0.0 or self.rate_hz_s > 0.0
        psi, psi_max = self.psi, self.config.psi_max
        # Exposed: above Ψ_max, or at it and rising (just after the rising Ψ_max event).
        exposing = psi > psi_max + PSI_TOL or (psi >= psi_max - PSI_TOL and regime == "filling")
        if c.model == "step" and not self.consolidated and vibrating and exposing:
            best.append((now + max(c.exposure_time_s - self.exposure_s, 0.0), "consolidated", None))
        if self.faults:
            i = int(np.argmin(self._fault_edges))
            best.append((max(self._fault_edges[i], now), "fault_edge", i))
        return min(best, key=lambda e: e[0])

    def _psi_after(self, tau: float) -> float:
        m_in, m_out = self._masses(tau)
        return (self.hopper_kg + min(m_in, self.silo_kg) - m_out) / self.capacity_kg

    def _time_to_level(self, level, q_in, q_out, horizon, ramp) -> float | None:
        if not math.isfinite(ramp):
            rate = (q_in - q_out) / self.capacity_kg
            if rate == 0.0:
                return None
            return max((level - self.psi) / rate, 0.0)
        end = min(horizon, ramp)
        g0 = self.psi - level
        g1 = self._psi_after(end) - level
        if g0 * g1 > 0.0:
            return None
        if g1 == 0.0:
            return end
        return float(brentq(lambda tau: self._psi_after(tau) - level, 0.0, end, xtol=1e-12, rtol=1e-15))

    def _balance_crossing(self, horizon: float) -> float | None:
        """During a ramp, where ṁ_I(f) − ṁ_II(f) changes sign (a bound is left, or Ψ turns)."""
        if self.silo_kg <= 0.0 or not horizon > 0.0:
            return None
        factor = self.config.consolidation.outlet_flow_factor if self.consolidated else 1.0
        if not self.flows.outlet_follows_vibration:
            # ṁ_II is constant and ṁ_I(f) increasing: the balance is one frequency, found once.
            f_bal = self.flows.balance_frequency(factor)
            tau = (f_bal - self.frequency_hz) / self.rate_hz_s
            return tau if 1e-12 < tau < horizon else None

        def gap_minus_outlet(tau):
            f = (
                np.minimum(self.frequency_hz + self.rate_hz_s * np.asarray(tau), self.target_hz)
                if self.rate_hz_s > 0.0
                else np.maximum(self.frequency_hz + self.rate_hz_s * np.asarray(tau), self.target_hz)
            )
            return self.flows.gap_flow(f) - factor * self.flows.outlet_flow(f)

        taus = np.linspace(0.0, horizon, 17)
        taus[0] = min(1e-9, 0.5 * taus[1])
        values = gap_minus_outlet(taus)
        change = np.nonzero(values[:-1] * values[1:] < 0.0)[0]
        if change.size == 0:
            return None
        i = int(change[0])
        return float(
            brentq(lambda t: float(gap_minus_outlet(t)), taus[i], taus[i + 1], xtol=1e-12, rtol=1e-15)
        )

    def _time_to_silo_empty(self, r_in: float, ramp: float) -> float | None:
        if not math.isfinite(ramp):
            return self.silo_kg / r_in if r_in > 0.0 else None
        # ṁ_I(f) grows with f: its largest value on the ramp bounds what can leave the silo.
        q_max = self.flows.flows_at(max(self.frequency_hz, self.target_hz))[0]
        if q_max * ramp < self.silo_kg:
            return None
        m_in, _ = self._masses(ramp)
        if m_in < self.silo_kg:
            # It empties after the ramp; the event is planned once the ramp has ended.
            return None
        return float(
            brentq(lambda tau: self._masses(tau)[0] - self.silo_kg, 0.0, ramp, xtol=1e-12, rtol=1e-15)
        )

    def _apply(self, kind: str, data: Any) -> None:
        if kind == "ramp_end":
            self.frequency_hz, self.rate_hz_s = self.target_hz, 0.0
            self._emit(
                "drive_running" if self.frequency_hz > 0.0 else "drive_stopped",
                frequency_hz=self.frequency_hz,
            )
        elif kind in ("full", "hopper_empty", "level"):
            level, rising = data
            for i, x in enumerate(self.config.sensors.level_switches):
                if abs(x - level) <= PSI_TOL:
                    self._switches[i] = rising
            self._snap_hopper(level * self.capacity_kg, rising)
            self._note_psi(level)
            self._emit(kind, psi=level, rising=rising)
        elif kind == "silo_empty":
            self.hopper_kg += self.silo_kg
            self.silo_kg = 0.0
            if 0.0 < self.psi <= PSI_TOL and self._available(self.frequency_hz)[1] > 0.0:
                # Powder was passing straight through (Ψ = 0): what the volume holds is round-off,
                # which the passing regime would never drain (its outflow equals the now zero inflow).
                self.discharged_kg += self.hopper_kg
                self.hopper_kg = 0.0
            self.silo_empty_time_s = self.t_s
            self._emit("silo_empty")
        elif kind == "consolidated":
            self.consolidated = True
            self._emit("consolidated", exposure_s=self.exposure_s)
        elif kind in ("gap_opens", "gap_closes", "outlet_opens", "outlet_closes"):
            self.frequency_hz = data  # exactly at the opening, so it is not found again
            self._emit(kind, frequency_hz=self.frequency_hz)
        elif kind == "fault_edge":
            f = self.faults[data]
            t = self._fault_edges[data]
            phase = "start" if t == f.start_s else "end" if t >= f.end_s else "turn"
            self._fault_edges[data] = f.edges_after(t)
            if f.target == "drive":
                self._set_target(self._drive_target())
            self._emit("plant_fault", target=f.target, fault=f.kind, phase=phase)
        elif kind == "balance":
            # Exactly at the crossing, so it is not found again: late in a long run the clock's
            # resolution (3.6e-12 s at 9 h) may be coarser than the step to it, and time alone
            # would not move the frequency past it.
            self.frequency_hz = data
            self._emit(kind, frequency_hz=self.frequency_hz)
        if self.consolidated and self.hopper_kg <= 0.0:
            self.consolidated = False
            self.exposure_s = 0.0
            self._emit("consolidation_recovered")

    def _snap_hopper(self, snap_kg: float, rising: bool) -> None:
        """Set the hopper mass to a level's mass, moving the round-off so that nothing turns negative.

        A surplus goes out with the discharged powder. A deficit is made up from where the powder
        was coming from: the silo while filling, the discharged side while draining (which only
        gives back what the outlet passed in excess), then from the other; whatever neither can
        give stays a round-off short of the level, inside PSI_TOL.
        """
        deficit = snap_kg - self.hopper_kg
        if deficit <= 0.0:
            self.discharged_kg -= deficit
            self.hopper_kg = snap_kg
            return
        sources = ("silo_kg", "discharged_kg") if rising else ("discharged_kg", "silo_kg")
        for name in sources:
            take = min(deficit, getattr(self, name))
            if take > 0.0:
                setattr(self, name, getattr(self, name) - take)
                self.hopper_kg += take
                deficit -= take
        if deficit <= 0.0:
            self.hopper_kg = snap_kg

    def _available_just_after(self) -> tuple[float, float]:
        """Available flows just after now: on a ramp, those a moment into it."""
        if self.rate_hz_s == 0.0:
            return self._available(self.frequency_hz)
        return self._available(self._frequency_after(min(1e-9, 0.5 * self._ramp_left_s())))


#: What changes as a plant runs: :meth:`HopperPlant.snapshot` keeps these (and the sensors' random
#: streams); everything else of a plant follows from its config and environment (_REBUILT).
_SNAPSHOT_FIELDS = (
    "t_s",
    "silo_kg",
    "hopper_kg",
    "discharged_kg",
    "frequency_hz",
    "target_hz",
    "rate_hz_s",
    "run_requested",
    "commanded_hz",
    "fault",
    "exposure_s",
    "consolidated",
    "max_psi",
    "_peak_psi",
    "_run_peaks",
    "_run_peak",
    "_runs",
    "time_above_psi_max_vibrating_s",
    "time_full_vibrating_s",
    "gap_bridged_time_s",
    "silo_empty_time_s",
    "event_count",
    "_switches",
    "initial_mass_kg",
    "_fault_edges",
    "_held",
)
#: A plant's attributes that a new plant of the same config and environment has as they were:
#: its config and what follows from it, its sinks, SimPy's events and process, the random streams.
_REBUILT = (
    "env",
    "config",
    "flows",
    "capacity_kg",
    "record",
    "on_event",
    "max_events",
    "max_event_rate_hz",
    "_rng",
    "_hopper_rng",
    "_fault_rng",
    "faults",
    "_levels",
    "rows",
    "events",
    "_row_sink",
    "_event_sink",
    "changed",
    "done",
    "_wake",
    "_planned",
    "process",
)


def _plain(value: Any) -> Any:
    """A copy of a state value as JSON's types: dicts, lists, floats, ints, bools, strings, None."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (bool, int, float, str)) or value is None:
        return value
    if isinstance(value, np.generic):
        return value.item()
    raise ModelError(f"a plant state of type {type(value).__name__} is not a plain value: {value!r}")
