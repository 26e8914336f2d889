"""The loop over CAN in simulated time: the plant and the controller as bus nodes of one run.

A :class:`CanLoop` is what :class:`~pulsectl.simulation.run.Simulation` takes as its
``loop`` to run the controller and plant as :class:`~pulsectl.canbus.nodes.PlantNode`
and :class:`~pulsectl.canbus.nodes.ControllerNode`, exchanging the DBC's frames on two
ends of one channel (a :func:`~pulsectl.canbus.simbus.simulated_bus_pair`, or two ``virtual``
buses) instead of calling each other. The
simulation does not know which loop it runs: this module is the CAN package's, and
the simulation imports nothing of it.

>>> from pulsectl.canbus.simbus import simulated_bus_pair
>>> from pulsectl.scenario import load_scenario
>>> from pulsectl.simulation import Simulation
>>> with simulated_bus_pair() as buses:
...     loop = CanLoop(buses)
...     result = Simulation(load_scenario("scenarios/rig_a_gap160.toml"), until_s=1.0, loop=loop).run()
>>> result.summary["bus"], result.summary["can"]["plant"]["rejected"]["bad_crc"]
('virtual', 0)
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import can
import simpy

from plant_model.plant import HopperPlant
from pulsectl.canbus.faults import Fault, FaultInjector, scenario_faults
from pulsectl.canbus.nodes import ControllerNode, DbcLimitError, PlantNode
from pulsectl.control.contract import Controller
from pulsectl.control.link import SENSOR_OFFSET_S
from pulsectl.scenario.settings import Scenario


class CanLoop:
    """Plant node on ``buses[0]``, controller node on ``buses[1]``; the buses are the caller's to shut.

    Parameters
    ----------
    buses : (can.BusABC, can.BusABC)
        Two ends of one channel.
    on_frame : callable, optional
        Called with every frame sent (a :class:`can.Logger`, say).
    faults : sequence of Fault
        Injected besides the scenario's ``[can] faults``; each node applies the
        faults of the messages it sends.
    command_timeout_s, status_timeout_s, sensor_timeout_s, startup_timeout_s : float, optional
        Default the scenario's ``[can]``.
    plant_offset_s : float
        When the plant node sends its first periodic frames (its sensor grid's phase against
        the controller's start, which a run of separate processes measures).
    name : str
        The summary's ``bus``.
    """

    def __init__(
        self,
        buses: Sequence[can.BusABC],
        *,
        on_frame: Callable[[can.Message], None] | None = None,
        faults: Sequence[Fault] = (),
        command_timeout_s: float | None = None,
        status_timeout_s: float | None = None,
        sensor_timeout_s: float | None = None,
        startup_timeout_s: float | None = None,
        name: str = "virtual",
        plant_offset_s: float = SENSOR_OFFSET_S,
    ) -> None:
        self.buses = tuple(buses)
        self.on_frame = on_frame
        self.faults = tuple(faults)
        self.timeouts = {
            "command_timeout_s": command_timeout_s,
            "status_timeout_s": status_timeout_s,
            "sensor_timeout_s": sensor_timeout_s,
            "startup_timeout_s": startup_timeout_s,
        }
        self.name = name
        self.plant_offset_s = plant_offset_s
        self.cycle_starts_s: list[float] = []
        self.plant_node: PlantNode | None = None
        self.controller_node: ControllerNode | None = None
        self._controller: Controller | None = None

    def start(
        self, env: simpy.Environment, plant: HopperPlant, controller: Controller, scenario: Scenario
    ) -> None:
        """Make both nodes in ``env``; their processes start with it."""
        cfg = scenario.can
        faults = scenario_faults(scenario)
        common = {
            "on_frame": self.on_frame,
            # One injector for both: each node applies the faults of the messages it sends.
            "faults": FaultInjector([*faults, *self.faults], seed=cfg.fault_seed),
        }
        t = {k: (v if v is not None else getattr(cfg, k)) for k, v in self.timeouts.items()}
        try:
            self.plant_node = PlantNode(
                env,
                plant,
                self.buses[0],
                command_timeout_s=t["command_timeout_s"],
                offset_s=self.plant_offset_s,
                **common,
            )
        except DbcLimitError as exc:  # a scenario the message set cannot carry: name its file
            raise DbcLimitError(f"{scenario.source}: {exc}") from None
        drive = scenario.drive
        self.controller_node = ControllerNode(
            env,
            controller,
            self.buses[1],
            ramp_up_s=drive.ramp_up_s,
            ramp_down_s=drive.ramp_down_s,
            **t,
            **common,
        )
        self._controller = controller
        self.cycle_starts_s = self.controller_node.cycle_starts_s

    def summary(self) -> dict[str, Any]:
        """The summary's ``can``: both nodes' counts, the drive's faults and the controller's reason."""
        if self.plant_node is None or self.controller_node is None or self._controller is None:
            return {}
        return can_summary(self.plant_node, self.controller_node, self._controller.reason)


def can_summary(plant_node, controller_node, reason: str, **extra: Any) -> dict[str, Any]:
    """The summary's ``can`` of a simulated-time pair of nodes, either profile: ``extra`` first,
    then both nodes' statistics, the drive's faults and the controller's reason."""
    return {
        "can": {
            **extra,
            "plant": plant_node.stats(),
            "controller": controller_node.stats(),
            "drive_faults": [{"t_s": t, "code": c} for t, c in plant_node.fault_log],
            "controller_reason": reason,
        }
    }
