"""The command against the drive's actual speed (issue 19, item 2), in simulated time, in every loop.

A controller that commands stop and sees the drive still running after its ramp-down, one status
period and the margin alarms ``drive_not_stopping`` and goes on commanding stop; one that commands
run and sees no speed after the ramp-up, a status period, the margin and (on the DBC's bus) one
start sequence sent again alarms ``drive_not_starting`` and stops. The bounds are the guard's own
(:attr:`GuardSettings.stop_bound_s`, :attr:`GuardSettings.start_bound_s`); the detection must come
no earlier than the bound allows and no later than the bound plus the one tick of the loop at which
it is judged (the DBC's DriveCommand cycle, the master's RPDO cycle) and the status on its way.
"""

from __future__ import annotations

import dataclasses
import struct

import can
import pytest
import simpy

from plant_model.plant import HopperPlant
from pulsectl.canbus.canopen.loop import DEFAULT_DRIVE_NODE_ID, Cia402Loop
from pulsectl.canbus.canopen.master import RPDO_CYCLE_S
from pulsectl.canbus.codec import MessageCodec
from pulsectl.canbus.loop import CanLoop
from pulsectl.canbus.simbus import SimulatedBus, simulated_bus_pair
from pulsectl.control.contract import Alarm
from pulsectl.control.guard import OBEY_MARGIN_S, GuardSettings
from pulsectl.control.link import InProcessLoop
from pulsectl.scenario.adapters import design_scenario, make_controller, plant_config

RAMP_S = 3.0
T_OP_S, T_IDLE_S = 10.0, 30.0
#: The loop judges at its ticks (20 ms on both buses) on a status at most one status period old.
TICK_S = 0.02
RPM = 1500


def scheduled(scenario, ramp_s=RAMP_S):
    drive = dataclasses.replace(scenario.drive, ramp_up_s=ramp_s, ramp_down_s=ramp_s)
    control = dataclasses.replace(scenario.control, mode="schedule", t_op_s=T_OP_S, t_idle_s=T_IDLE_S)
    return dataclasses.replace(scenario, drive=drive, control=control)


class RunsOn(HopperPlant):
    """A drive that does not obey a stop from ``runs_on_from_s`` on (it keeps its speed)."""

    runs_on_from_s = 0.0

    def command(self, run, frequency_hz=None):
        if not run and self.run_requested and self.env.now >= self.runs_on_from_s:
            return
        super().command(run, frequency_hz)


class NeverStarts(HopperPlant):
    """A drive that takes no run request (it stays at rest, with no fault)."""

    def command(self, run, frequency_hz=None):
        if not run:
            super().command(run, frequency_hz)


def run(scenario, loop, plant_class=HopperPlant, until_s=60.0, during=None):
    env = simpy.Environment()
    plant = plant_class(env, plant_config(scenario), record=False)
    controller = make_controller(scenario, design_scenario(scenario))
    loop.start(env, plant, controller, scenario)
    if during is not None:
        env.process(during(env))
    env.run(until=until_s)
    return plant, controller


def guard_of(loop):
    return loop.guard if isinstance(loop, InProcessLoop) else loop.controller_node.guard


def dbc_wire(frames):
    """(t, DC_RunRequest) of every DriveCommand sent."""
    codec = MessageCodec()
    out = []
    for m in frames:
        if m.arbitration_id == codec.message("DriveCommand").frame_id:
            out.append(
                (
                    m.timestamp,
                    bool(codec.decode_unchecked(m.arbitration_id, bytes(m.data)).signals["DC_RunRequest"]),
                )
            )
    return out


def cia402_wire(frames):
    """(t, target rpm > 0) of every RPDO1 the master sent."""
    return [
        (m.timestamp, struct.unpack_from("<Hh", m.data)[1] > 0)
        for m in frames
        if m.arbitration_id == 0x200 + DEFAULT_DRIVE_NODE_ID
    ]


def first_stop(wire):
    """When the wire first asked stop after asking run."""
    ran = False
    for t, run_ in wire:
        ran = ran or run_
        if ran and not run_:
            return t
    raise AssertionError("the wire never stopped")


def detection(guard, alarm):
    assert guard.alarm == alarm, (guard.alarm, guard.controller.reason)
    assert guard.stop_reason == "drive_disobeys" and guard.controller.phase == "stopped"
    return next(t for t, r in reversed(guard.decisions) if not r)


def test_the_bounds_are_ramp_plus_status_period_plus_margin():
    s = GuardSettings(ramp_up_s=2.0, ramp_down_s=3.0, status_period_s=0.02, start_allowance_s=0.4)
    assert s.stop_bound_s == pytest.approx(3.0 + 0.02 + OBEY_MARGIN_S + 0.05 * 3.0)
    assert s.start_bound_s == pytest.approx(2.0 + 0.02 + OBEY_MARGIN_S + 0.05 * 2.0 + 0.4)


@pytest.mark.parametrize("profile", ["inprocess", "dbc", "cia402"])
def test_a_drive_that_runs_on_after_stop_is_detected_within_the_bound_and_stop_goes_on(rig_a_160, profile):
    scenario = scheduled(rig_a_160)
    frames: list[can.Message] = []
    with simulated_bus_pair() as buses:
        loop = {
            "inprocess": InProcessLoop(),
            "dbc": CanLoop(buses, on_frame=frames.append),
            "cia402": Cia402Loop(buses, on_frame=frames.append),
        }[profile]
        plant, controller = run(scenario, loop, RunsOn)
    guard = guard_of(loop)
    t_alarm = detection(guard, Alarm.DRIVE_NOT_STOPPING)
    assert "drive not stopping" in controller.reason
    if profile == "inprocess":
        t_stop = guard.decisions[1][0]
    else:
        wire = dbc_wire(frames) if profile == "dbc" else cia402_wire(frames)
        t_stop = first_stop(wire)
        # It keeps commanding stop: nothing asks the drive to run after the alarm.
        late = [r for t, r in wire if t >= t_alarm]
        assert late and not any(late)
    bound = guard.settings.stop_bound_s
    assert t_stop + bound <= t_alarm + 1e-9 <= t_stop + bound + 2 * TICK_S + 1e-9
    assert plant.frequency_hz > 0.0  # the drive really ran on: the alarm is the only defence


@pytest.mark.parametrize("profile", ["inprocess", "dbc", "cia402"])
def test_a_drive_that_never_starts_is_detected_within_the_bound_and_stopped(rig_a_160, profile):
    scenario = scheduled(rig_a_160)
    frames: list[can.Message] = []
    with simulated_bus_pair() as buses:
        loop = {
            "inprocess": InProcessLoop(),
            "dbc": CanLoop(buses, on_frame=frames.append),
            "cia402": Cia402Loop(buses, on_frame=frames.append),
        }[profile]
        _plant, controller = run(scenario, loop, NeverStarts, until_s=20.0)
    guard = guard_of(loop)
    t_alarm = detection(guard, Alarm.DRIVE_NOT_STARTING)
    if profile == "inprocess":
        t_run = guard.decisions[0][0]
    else:
        wire = dbc_wire(frames) if profile == "dbc" else cia402_wire(frames)
        t_run = next(t for t, r in wire if r)
        assert not any(r for t, r in wire if t >= t_alarm)  # stopped
    bound = guard.settings.start_bound_s
    assert t_run + bound <= t_alarm + 1e-9 <= t_run + bound + 2 * TICK_S + 1e-9
    assert "drive not starting" in controller.reason and controller.command.run is False


def test_forged_rpdo1_frames_that_run_the_cia402_drive_during_idle_raise_the_alarm(rig_a_160):
    """A third bus end sends RPDO1 (enable operation, 1500 rpm) every 10 ms through an idle."""
    scenario = scheduled(rig_a_160)
    frames: list[can.Message] = []
    forged_from = {}

    def forger(end):
        def process(env):
            loop_ = forged_from["loop"]
            while loop_.controller_node.controller.phase != "idle":
                yield env.timeout(0.01)
            yield env.timeout(10.0)  # well into the idle, past the stop bound
            forged_from["t"] = env.now
            while env.now < forged_from["t"] + 10.0:
                data = struct.pack("<Hh", 0x0F, RPM)
                end.send(
                    can.Message(arbitration_id=0x205, data=data, is_extended_id=False, timestamp=env.now)
                )
                yield env.timeout(0.01)

        return process

    with simulated_bus_pair() as buses:
        third = SimulatedBus()
        third._peers.extend(buses)
        loop = Cia402Loop(buses, on_frame=frames.append)
        forged_from["loop"] = loop
        _plant, _controller = run(scenario, loop, until_s=40.0, during=forger(third))
    guard = loop.controller_node.guard
    t_alarm = detection(guard, Alarm.DRIVE_NOT_STOPPING)
    t_forged = forged_from["t"]
    # The drive shows speed in its next TPDO1; the master judges it at its next RPDO tick.
    assert t_forged < t_alarm <= t_forged + 2 * RPDO_CYCLE_S + 2 * TICK_S + 1e-9
    assert not any(r for t, r in cia402_wire(frames) if t >= t_alarm)


@pytest.mark.parametrize("ramp_s", [0.0, RAMP_S])
@pytest.mark.parametrize("profile", ["inprocess", "dbc", "cia402"])
def test_a_healthy_run_raises_no_alarm(rig_a_160, profile, ramp_s):
    """The check does not fire on a drive that obeys, with ramps and without (no false alarm)."""
    scenario = scheduled(rig_a_160, ramp_s)
    with simulated_bus_pair() as buses:
        loop = {"inprocess": InProcessLoop, "dbc": CanLoop, "cia402": Cia402Loop}[profile]
        loop = loop() if profile == "inprocess" else loop(buses)
        _plant, controller = run(scenario, loop, until_s=2 * (T_OP_S + T_IDLE_S) + 5.0)
    guard = guard_of(loop)
    assert guard.alarm == "none" and guard.stop_reason == "none", controller.reason
    assert controller.cycles == 3 and controller.phase == "operation"
