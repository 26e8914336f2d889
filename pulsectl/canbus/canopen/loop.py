"""The loop over CANopen in simulated time: the CiA 402 drive and its master as bus nodes of one run.

:class:`Cia402Loop` is what :class:`~pulsectl.simulation.run.Simulation` takes as its ``loop`` to
run the plant as the CiA 402 drive (:class:`~.drive.Cia402Drive`) and the controller as its CANopen
master (:class:`~.master.Cia402Master`) on two ends of one simulated-time bus, as
:class:`pulsectl.canbus.loop.CanLoop` does with the DBC's nodes. Neither the simulation nor the
plant nor the controller knows which profile carries their messages.

>>> from pulsectl.canbus.simbus import simulated_bus_pair
>>> from pulsectl.scenario import load_scenario
>>> from pulsectl.simulation import Simulation
>>> with simulated_bus_pair() as buses:
...     loop = Cia402Loop(buses, drive_node_id=5)
...     result = Simulation(load_scenario("scenarios/rig_a_gap160.toml"), until_s=2.0, loop=loop).run()
>>> result.summary["can"]["controller"]["drive_power_state"], result.summary["can"]["plant"]["nmt_state"]
('operation enabled', 'OPERATIONAL')
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import can
import simpy

from plant_model.plant import HopperPlant
from pulsectl.canbus.canopen import refuse_dbc_faults
from pulsectl.canbus.canopen.drive import Cia402Drive
from pulsectl.canbus.canopen.master import Cia402Master, make_master
from pulsectl.canbus.loop import can_summary
from pulsectl.control.contract import Controller
from pulsectl.scenario.settings import Scenario

#: The drive's node id where none is given (the README's walk-through uses it too).
DEFAULT_DRIVE_NODE_ID = 5


class Cia402Loop:
    """The drive on ``buses[0]``, the master on ``buses[1]``; the buses are the caller's to shut.

    Parameters
    ----------
    buses : (can.BusABC, can.BusABC)
        Two ends of one channel.
    drive_node_id : int
    on_frame : callable, optional
        Called with every frame sent (a :class:`can.Logger`, say).
    name : str
        The summary's ``bus``.
    """

    def __init__(
        self,
        buses: Sequence[can.BusABC],
        *,
        drive_node_id: int = DEFAULT_DRIVE_NODE_ID,
        on_frame: Callable[[can.Message], None] | None = None,
        name: str = "virtual",
    ) -> None:
        self.buses = tuple(buses)
        self.drive_node_id = drive_node_id
        self.on_frame = on_frame
        self.name = name
        self.profile = "cia402"
        self.cycle_starts_s: list[float] = []
        self.plant_node: Cia402Drive | None = None
        self.controller_node: Cia402Master | None = None
        self._controller: Controller | None = None

    def start(
        self, env: simpy.Environment, plant: HopperPlant, controller: Controller, scenario: Scenario
    ) -> None:
        """Make both nodes in ``env``; the drive boots at once, their processes start with ``env``."""
        refuse_dbc_faults(scenario)
        self.plant_node = Cia402Drive(
            env, plant, self.buses[0], self.drive_node_id, on_frame=self.on_frame, realtime=False
        )
        self.plant_node.start()
        self.controller_node = make_master(scenario, self.drive_node_id)(
            env, controller, self.buses[1], realtime=False, on_frame=self.on_frame
        )
        self._controller = controller
        self.cycle_starts_s = self.controller_node.cycle_starts_s

    def summary(self) -> dict[str, Any]:
        """The summary's ``can``: both nodes' counts, the drive's faults and the master's reason."""
        if self.plant_node is None or self.controller_node is None or self._controller is None:
            return {}
        return can_summary(
            self.plant_node, self.controller_node, self.controller_node.reason, profile=self.profile
        )
