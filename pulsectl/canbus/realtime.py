"""The plant or the controller as a real-time CAN node (``pulsectl plant``, ``pulsectl controller``).

Each runs the same SimPy plant or controller code as ``pulsectl simulate``, in a
:class:`simpy.rt.RealtimeEnvironment` (wall-clock seconds, not strict: a node
that falls behind keeps going, says so, and counts it).
"""

from __future__ import annotations

import gc
import logging
import time
from collections.abc import Callable
from typing import Any

import can
import simpy.rt

from plant_model.plant import HopperPlant
from pulsectl.canbus.faults import Fault, FaultInjector, scenario_faults
from pulsectl.canbus.nodes import CanNode, ControllerNode, GuardedNode, PlantNode
from pulsectl.scenario.adapters import design_scenario, make_controller, plant_config
from pulsectl.scenario.settings import Scenario

log = logging.getLogger(__name__)


def _injector(scenario: Scenario, extra: list[Fault]) -> FaultInjector:
    return FaultInjector([*scenario_faults(scenario), *extra], seed=scenario.can.fault_seed)


def run_node(
    env: simpy.rt.RealtimeEnvironment,
    node: CanNode,
    duration_s: float | None,
    report: Callable[[], None],
    report_every_s: float,
) -> dict[str, Any]:
    """Run a node until ``duration_s`` or Ctrl-C/SIGTERM, close it; its common statistics.

    ``node`` is anything with ``name``, ``close()`` and ``stats()``: a :class:`CanNode`, or the
    CiA 402 drive of :mod:`pulsectl.canbus.canopen.drive`.
    """

    def reporter():
        while True:
            yield env.timeout(report_every_s)
            report()

    if report_every_s > 0:
        env.process(reporter())
    # What start-up made (modules, the DBC, the scenario: some 90,000 objects) lives as long as the
    # node: frozen out of the collector's reach, a full collection during the run scans only what
    # the run made. Unfrozen, one took 40-50 ms on a loaded machine, and a controller that stalls
    # that long misses the drive's 60 ms command timeout.
    gc.collect()
    gc.freeze()
    t0 = time.monotonic()
    env.sync()
    try:
        env.run(until=duration_s)
        status = "until"
    except KeyboardInterrupt:
        status = "interrupted"
    finally:
        node.close()
    return {
        "node": node.name,
        "status": status,
        "duration_s": env.now,
        "wall_s": time.monotonic() - t0,
        **node.stats(),
    }


def run_plant_node(
    scenario: Scenario,
    bus: can.BusABC,
    *,
    duration_s: float | None = None,
    faults: list[Fault] | None = None,
    on_frame: Callable[[can.Message], None] | None = None,
    report_every_s: float = 5.0,
) -> dict[str, Any]:
    """Run the simulated drive and hopper in real time on ``bus``; returns its statistics."""
    env = simpy.rt.RealtimeEnvironment(factor=1.0, strict=False)
    plant = HopperPlant(env, plant_config(scenario), record=False)
    node = PlantNode(
        env,
        plant,
        bus,
        realtime=True,
        command_timeout_s=scenario.can.command_timeout_s,
        faults=_injector(scenario, faults or []),
        on_frame=on_frame,
    )

    def report() -> None:
        log.info(
            "plant t=%.1f s psi=%.3f f=%.2f Hz drive=%s silo=%.1f kg discharged=%.1f kg",
            env.now,
            plant.psi,
            plant.frequency_hz,
            plant.drive_state,
            plant.silo_kg,
            plant.discharged_kg,
        )

    return run_node(env, node, duration_s, report, report_every_s) | {
        "psi": plant.psi,
        "max_psi": plant.max_psi,
        # Peak Ψ of each of the drive's runs (from a run request after a stop to the next).
        "cycle_peak_psi": plant.run_peaks_psi(),
        "frequency_hz": plant.frequency_hz,
        "drive_state": plant.drive_state,
        "drive_fault": plant.fault,
        "discharged_kg": plant.discharged_kg,
        "drive_faults": [{"t_s": t, "code": c} for t, c in node.fault_log],
    }


def run_controller_node(
    scenario: Scenario,
    bus: can.BusABC,
    *,
    duration_s: float | None = None,
    faults: list[Fault] | None = None,
    on_frame: Callable[[can.Message], None] | None = None,
    report_every_s: float = 5.0,
    make_node: Callable[..., GuardedNode] | None = None,
) -> dict[str, Any]:
    """Run the pulse controller in real time on ``bus``; returns its statistics and decisions.

    ``make_node(env, controller, bus, realtime=True, on_frame=...)`` makes the node of another
    profile (the CiA 402 master); default the DBC's :class:`ControllerNode`.
    """
    env = simpy.rt.RealtimeEnvironment(factor=1.0, strict=False)
    controller = make_controller(scenario, design_scenario(scenario))
    if make_node is not None:
        node = make_node(env, controller, bus, realtime=True, on_frame=on_frame)
    else:
        node = ControllerNode(
            env,
            controller,
            bus,
            realtime=True,
            status_timeout_s=scenario.can.status_timeout_s,
            startup_timeout_s=scenario.can.startup_timeout_s,
            command_timeout_s=scenario.can.command_timeout_s,
            sensor_timeout_s=scenario.can.sensor_timeout_s,
            ramp_up_s=scenario.drive.ramp_up_s,
            ramp_down_s=scenario.drive.ramp_down_s,
            faults=_injector(scenario, faults or []),
            on_frame=on_frame,
        )

    def report() -> None:
        obs = node.observation()
        log.info(
            "controller t=%.1f s phase=%s cycles=%d level=%s drive=%s (%s)",
            env.now,
            controller.phase,
            controller.cycles,
            "?" if obs is None or obs.level_psi is None else f"{obs.level_psi:.3f}",
            "?" if obs is None else obs.drive_state,
            node.reason,
        )

    return run_node(env, node, duration_s, report, report_every_s) | {
        "phase": controller.phase,
        "cycles": controller.cycles,
        "reason": node.reason,
        "decisions": [{"t_s": t, "run": r} for t, r in node.decisions],
    }
