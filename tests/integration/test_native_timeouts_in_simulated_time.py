"""What the DBC's native 60 ms command and 100 ms status timeouts do, deterministically, in simulated time.

The two-process tests (test_two_processes.py) run in real time on timeouts that leave room
for a loaded scheduler; here the same scenario (rig A on its 2 s / 3 s schedule) runs with the
native timeouts through :class:`~pulsectl.canbus.loop.CanLoop`, the simulated-time loop of the
same :class:`~pulsectl.canbus.nodes.PlantNode` and :class:`~pulsectl.canbus.nodes.ControllerNode`
code. The controller going away is its DriveCommand frames dropped from 6 s on; the drive going
silent is its DriveStatus frames dropped from 3 s on. Bounds are the nodes' own ticks: the plant
polls every 5 ms, the controller ticks with its 20 ms command cycle. The CiA 402 pair's native
deadlines are held the same way in tests/pulsectl/test_canopen_master.py and
test_canopen_reactions.py (heartbeat loss, RPDO deadline).
"""

from __future__ import annotations

from pulsectl.canbus.faults import parse_fault
from pulsectl.canbus.loop import CanLoop
from pulsectl.canbus.nodes import FAULT_COMMAND_TIMEOUT
from pulsectl.canbus.simbus import simulated_bus_pair
from pulsectl.scenario.load import load_scenario
from pulsectl.simulation.run import Simulation

T_OP_S, T_IDLE_S = 2.0, 3.0
COMMAND_TIMEOUT_S, STATUS_TIMEOUT_S = 0.06, 0.1  # the DBC's defaults (scenarios/README.md)
T_CMD_S = 0.020  # DriveCommand cycle, the controller's tick
PLANT_POLL_S = 0.005  # the plant node's receive tick
DRIVE_COMMAND, DRIVE_STATUS = 0x101, 0x181
#: Event times in simulated time are sums of ticks: equal to ~1e-12 s, not exactly.
TICK_ROUNDOFF_S = 1e-9


def run(short_schedule, fault: str, until_s: float = 7.0):
    scenario = load_scenario(
        short_schedule(
            t_op_s=T_OP_S,
            t_idle_s=T_IDLE_S,
            command_timeout_s=COMMAND_TIMEOUT_S,
            status_timeout_s=STATUS_TIMEOUT_S,
        )
    )
    sent = []
    with simulated_bus_pair() as pair:
        loop = CanLoop(
            pair, faults=[parse_fault(fault)], on_frame=lambda m: sent.append((m.timestamp, m.arbitration_id))
        )
        sim = Simulation(scenario, until_s=until_s, loop=loop)
        result = sim.run()
    return sim, loop, result, sent


def test_the_drive_trips_60_ms_after_the_last_command_and_the_controller_stops_on_it(short_schedule):
    """Start sequence, a whole cycle, the next start; then silence: a trip 60 ms after the last
    valid command (to a plant poll tick), latched, and the controller stops on the drive's fault."""
    sim, loop, result, sent = run(short_schedule, "DriveCommand:drop@6")
    plant, controller = loop.plant_node, loop.controller_node
    # The decisions of the schedule, exact on the controller's clock, then the stop on the fault.
    got = controller.decisions
    assert [r for _, r in got] == [True, False, True, False]
    assert [round(t, 9) for t, _ in got[:3]] == [0.0, T_OP_S, T_OP_S + T_IDLE_S]
    # The start sequence holds RunRequest = 0 for at least the command timeout before the first run.
    assert controller.first_run_s >= COMMAND_TIMEOUT_S
    assert plant.stats()["drive_starts"] == 2 and plant.stats()["refused"] == {}
    # The trip: after the command timeout counted from the last valid command, within one poll tick.
    last_sent = max(t for t, i in sent if i == DRIVE_COMMAND and t < 6.0)
    assert 6.0 - T_CMD_S <= last_sent < 6.0
    assert [code for _, code in plant.fault_log] == [FAULT_COMMAND_TIMEOUT]
    t_trip = plant.fault_log[0][0]
    last = plant.last_command_s
    assert last_sent <= last <= last_sent + PLANT_POLL_S + TICK_ROUNDOFF_S  # received at the next poll
    assert last + COMMAND_TIMEOUT_S < t_trip <= last + COMMAND_TIMEOUT_S + PLANT_POLL_S + TICK_ROUNDOFF_S
    # A trip is a trip: the drive stopped, and stays in fault to the end.
    assert sim.plant.fault == FAULT_COMMAND_TIMEOUT and sim.plant.frequency_hz == 0.0
    after = result.trace["t_s"] > t_trip + 0.5  # its ramp-down is 0 s in this scenario
    assert after.any() and (result.trace["frequency_hz"][after] == 0.0).all()
    # The controller saw the fault in the next DriveStatus and stopped at its next tick.
    assert controller.stats()["stop_reason_name"] == "drive_fault"
    assert t_trip < got[3][0] <= t_trip + 2 * T_CMD_S + TICK_ROUNDOFF_S


def test_a_drive_silent_for_100_ms_stops_the_controller_at_its_next_tick(short_schedule):
    """No DriveStatus from 3 s on: the controller stops after the 100 ms status timeout (to its
    20 ms tick), and the drive, still commanded, stops and never starts again."""
    sim, loop, result, sent = run(short_schedule, "DriveStatus:drop@3")
    controller = loop.controller_node
    last_status = max(t for t, i in sent if i == DRIVE_STATUS and t < 3.0)
    assert 3.0 - T_CMD_S <= last_status < 3.0  # the DriveStatus cycle is 20 ms
    stops = [t for t, r in controller.decisions if not r]
    assert stops[-1] > last_status + STATUS_TIMEOUT_S
    assert stops[-1] <= last_status + STATUS_TIMEOUT_S + T_CMD_S + TICK_ROUNDOFF_S
    assert controller.stats()["stop_reason_name"] == "drive_silent"
    assert "drive silent" in sim.controller.reason
    # The drive got the stop: it does not run in the idle it never left, and was not tripped.
    assert loop.plant_node.fault_log == [] and loop.plant_node.stats()["drive_starts"] == 1
    late = result.trace["t_s"] > stops[-1] + 0.1
    assert late.any() and (result.trace["frequency_hz"][late] == 0.0).all()
