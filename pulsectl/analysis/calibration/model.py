"""The model of a data set: the closed form at every row, or the event-driven plant for a trace."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np
import simpy

from plant_model.bottleneck import bottleneck_b_min, bottleneck_flow
from plant_model.bridge import CONE, WEDGE
from plant_model.hopper import annular_gap_area, frustum_volume, idle_time, operation_time, outlet_area
from plant_model.plant import HopperPlant
from plant_model.vibration import peak_velocity
from pulsectl.scenario.settings import Scenario
from pulsectl.simulation.run import Simulation

#: The finest grid the plant is sampled on for a trace (events are exact whatever the grid).
MODEL_GRID_S = 1.0


def row_model(scenario: Scenario, columns: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The closed form of ``design_hopper`` at every row, broadcast (:mod:`plant_model.bottleneck`).

    ``columns`` has ``gap_width_m`` and optionally ``outlet_width_m``, ``frequency_hz`` and
    ``amplitude_m`` per row (else the scenario's). Returns ṁ_I and ṁ_II (kg/s), the realised gap
    velocity min(ṁ_I, ṁ_II)/(ρ_b·A_gap) (m/s), the throughput, the gap's b_min (m), t_op and
    t_idle (s, Eqs. 33-34 at the scenario's Ψ_max; finite where the model says "continuous").
    """
    h, p = scenario.hopper, scenario.powder
    gap = np.asarray(columns["gap_width_m"], dtype=float)
    n = gap.size
    outlet = columns.get("outlet_width_m", np.full(n, h.outlet_width_m))
    f = columns.get("frequency_hz", np.full(n, scenario.drive.frequency_hz))
    a = columns.get("amplitude_m", np.full(n, scenario.drive.amplitude_m))
    v_peak = peak_velocity(f, a)
    shapes = np.concatenate([np.full(n, WEDGE), np.full(n, CONE)])
    b_min = bottleneck_b_min(
        np.concatenate([v_peak, v_peak]),
        shape=shapes,
        half_angle_rad=h.half_angle_rad,
        powder=p,
        vibration=scenario.vibration,
    )
    a_gap = annular_gap_area(h.diameter_m, gap)
    flow = bottleneck_flow(
        np.concatenate([gap, outlet]),
        b_min,
        shape=shapes,
        area_m2=np.concatenate([a_gap, outlet_area(outlet)]),
        half_angle_rad=h.half_angle_rad,
        powder=p,
        air=scenario.air,
    )
    m1, m2 = flow.mass_flow_kg_s[:n], flow.mass_flow_kg_s[n:]
    rho, psi = p.bulk_density_kg_m3, scenario.control.psi_max
    volume = (
        np.full(n, h.volume_below_gap_m3)
        if h.volume_below_gap_m3 is not None
        else frustum_volume(h.diameter_m, outlet, h.half_angle_rad)
    )
    # Finite where the model says "continuous" or "never": the fit needs finite residuals.
    excess = np.maximum(m1 - m2, 1e-9 * np.maximum(m2, 1e-12))
    return {
        "gap_mass_flow_kg_s": m1,
        "outlet_mass_flow_kg_s": m2,
        "throughput_kg_s": np.minimum(m1, m2),
        "gap_velocity_m_s": np.minimum(m1, m2) / (rho * a_gap),
        "gap_b_min_m": b_min[:n],
        "t_op_s": operation_time(psi, rho, volume, m2 + excess, m2),
        "t_idle_s": idle_time(psi, rho, volume, np.maximum(m2, 1e-12)),
    }


class ReplayLoop:
    """A run's loop that replays measured drive edges instead of a controller (``drive_on`` column)."""

    name = "replay"

    def __init__(
        self, t_s: np.ndarray, drive_on: np.ndarray, shift_s: tuple[float, float] = (0.0, 0.0)
    ) -> None:
        """Edges from a drive state sampled at ``t_s``: each mid-way between the samples that straddle it.

        A logger that samples the drive's state sees an edge only at the first sample after it, so
        the edge lies in (t_{i−1}, t_i]; the midpoint is unbiased for a phase the logger does not
        know. ``shift_s`` moves every rising and every falling edge by that much (the fit's
        propagation of the logger's resolution, :func:`.uncertainty.edge_covariance`).
        """
        on = drive_on.astype(bool)
        change = np.flatnonzero(on[1:] != on[:-1]) + 1
        self.edges = [(float(t_s[0]), bool(on[0]))]
        for i in change:
            mid = 0.5 * (float(t_s[i - 1]) + float(t_s[i]))
            self.edges.append((max(mid + shift_s[0 if on[i] else 1], float(t_s[0])), bool(on[i])))
        self.edges.sort(key=lambda e: e[0])
        self.cycle_starts_s: list[float] = []

    @classmethod
    def from_edges(cls, edges: Sequence[tuple[float, bool]]) -> ReplayLoop:
        """The loop of known drive edges (t_s, on), in time order."""
        loop = cls.__new__(cls)
        loop.edges = [(float(t), bool(on)) for t, on in edges]
        loop.cycle_starts_s = []
        return loop

    def start(self, env: simpy.Environment, plant: HopperPlant, controller: Any, scenario: Scenario) -> None:
        frequency = scenario.drive.frequency_hz

        def replay():
            for t, run in self.edges:
                yield env.timeout(max(t - env.now, 0.0))
                if run:
                    self.cycle_starts_s.append(env.now)
                plant.command(run, frequency)

        env.process(replay())

    def summary(self) -> dict[str, Any]:
        return {}


def trace_model(scenario: Scenario, ds) -> dict[str, np.ndarray]:
    """The load cells (silo + volume below the gap, kg) and Ψ at the measured instants, by the plant.

    The plant of the model is the nominal scenario, the one whose keys are fitted: a ``[truth]``
    (the simulated plant's own values) takes no part in a fit. With a ``drive_on`` column (or
    edges from a CAN log) the measured drive edges are replayed, else the scenario's controller runs.
    """
    scenario = dataclasses.replace(scenario, truth=None)
    t = ds.columns["t_s"]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else max(float(t[0]), 1.0)
    # The plant's trace is exact at its events; between them the flows are constant, so a grid of
    # MODEL_GRID_S, interpolated, gives every sample of a faster logger exactly. Where the drive
    # ramps, the flows curve: a tenth of the ramp keeps the interpolation error below 1e-3 of it.
    ramps = [r for r in (scenario.drive.ramp_up_s, scenario.drive.ramp_down_s) if r > 0]
    dt = max(dt, min([MODEL_GRID_S, *(r / 10 for r in ramps)]))
    if ds.drive_edges is not None:
        shift = ds.edge_shift_s
        loop = ReplayLoop.from_edges(
            sorted(
                ((t0 + shift[0 if on else 1] if i else t0), on) for i, (t0, on) in enumerate(ds.drive_edges)
            )
        )
    elif "drive_on" in ds.columns:
        loop = ReplayLoop(t, ds.columns["drive_on"], ds.edge_shift_s)
    else:
        loop = None
    result = Simulation(scenario, until_s=max(float(t[-1]), dt), sample_interval_s=dt, loop=loop).run()
    if result.status == "interrupted":
        # A Ctrl-C inside the plant's run ends it short of the trace: that is no evaluation of the
        # model, so the fit stops and keeps its best point, as on a Ctrl-C anywhere else in it.
        raise KeyboardInterrupt
    tr = result.trace
    assert tr is not None  # the in-memory recorder keeps the trace
    ts = tr["t_s"]
    keep = np.r_[ts[1:] > ts[:-1], True]  # the last row of each instant
    load = tr["silo_mass_kg"][keep] + tr["hopper_mass_kg"][keep]
    return {
        "load_cell_mass_kg": np.interp(t, ts[keep], load),
        "level_psi": np.interp(t, ts[keep], tr["psi"][keep]),
    }


__all__ = ["ReplayLoop", "row_model", "trace_model"]
