"""The loop between the controller and the drive and sensors it commands and reads.

The in-process link here goes straight to a :class:`plant_model.plant.HopperPlant`; over CAN the nodes
of :mod:`pulsectl.canbus.nodes` encode the same commands with the DBC and send
them on an injected bus. :class:`SampledLink` reads the sensors where the CAN plant
node samples them for ``HopperSensors`` (every :data:`SENSOR_PERIOD_S` from
:data:`SENSOR_OFFSET_S`), for a controller that times what it sees
(``sampled_sensors = True``: the adaptive one), so that in process and over CAN it
sees the same samples.

:func:`control_loop` runs the one control process (:func:`pulsectl.control.loop.control_process`)
on it: it asks the controller whenever the plant changes and at the controller's own next
deadline, and sends what it decides. :class:`InProcessLoop` runs it on an :class:`InProcessLink`; a
:class:`~pulsectl.simulation.run.Simulation` takes it, or the CAN loop of
:mod:`pulsectl.canbus.loop`, as its loop.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Generator
from typing import Any

import simpy

from plant_model.plant import HopperPlant, Observation
from pulsectl.control.contract import Controller
from pulsectl.control.controller import DriveCommand
from pulsectl.control.guard import Guard, GuardSettings
from pulsectl.control.loop import control_process

#: The sensors' sampling period: ``HopperSensors``' cycle time in the DBC (a test holds them equal).
SENSOR_PERIOD_S = 0.1
#: When the CAN plant node sends its first frames (its default ``offset_s``).
SENSOR_OFFSET_S = 0.001


class InProcessLink:
    """Commands and observations straight to and from a plant in the same SimPy environment.

    A :class:`~pulsectl.control.loop.ControlLink`: the drive and the sensors are always seen (there is
    no wire to fall silent), what the controller decides goes to the plant at once, and the loop wakes
    at every change of the plant, at the controller's deadline and at the guard's.
    """

    silent_what = "drive status"
    sensors_what = "sensor reading"

    def __init__(self, plant: HopperPlant) -> None:
        self.plant = plant
        self.env = plant.env
        self.guard: Guard | None = None

    def send(self, command: DriveCommand) -> None:
        if command.fault_reset:
            self.plant.reset()
        self.plant.command(command.run, command.frequency_hz)

    def observe(self) -> Observation:
        return self.plant.observe()

    def events(self) -> list[simpy.Event]:
        """What the control process wakes on besides its deadlines: every change of the plant."""
        return [self.plant.changed]

    # -- the loop's link (control.loop.ControlLink) ---------------------------------------

    def clock(self) -> float:
        return float(self.env.now)

    def status_seen_s(self) -> float | None:
        return float(self.env.now)

    def sensors_seen_s(self) -> float | None:
        return float(self.env.now)

    def observation(self) -> Observation | None:
        return self.observe()

    def fault_reason(self) -> str | None:
        return None

    def started(self) -> Generator[simpy.Event, Any, None]:
        return
        yield

    def receive(self) -> None:
        pass

    def transmit(self, now: float, command: DriveCommand | None) -> None:
        if command is not None:
            self.send(command)
            if self.guard is not None:
                self.guard.sent(now, command.run)

    def wait(self, now: float) -> simpy.Event:
        env = self.env
        waits = self.events()
        guard = self.guard
        deadline = None if guard is None else guard.controller.next_deadline_s
        if deadline is not None and deadline > now:  # one not after now was just decided on
            waits.append(env.timeout(max(deadline - now, 0.0)))
        # The guard's check, where the drive (as it reports itself, no sensor read) contradicts the command.
        check = None if guard is None else guard.next_check_s(self.plant.drive_status()[1])
        if check is not None:
            waits.append(env.timeout(max(check - now, 0.0)))
        return env.any_of(waits)


class SampledLink(InProcessLink):
    """The sensors as sampled every ``period_s`` from ``offset_s``; the drive's state as it is.

    A plant's controller sees its level switches and load cells when they are read, not when
    the level crosses a switch: this link reads :meth:`HopperPlant.observe` on the grid the CAN
    plant node sends ``HopperSensors`` on (summed as that node's SimPy timeouts sum it, so the
    sample times and the noise drawn are the node's) and hands out the last sample, with its
    time, under the drive's present state, frequency and fault. Its ``ready`` event fires at the
    first sample; nothing is observed before it (as the CAN controller waits for its first
    ``HopperSensors``).

    >>> import simpy
    >>> from plant_model.plant import HopperPlant
    >>> from pulsectl.scenario import load_scenario
    >>> from pulsectl.scenario.adapters import plant_config
    >>> env = simpy.Environment()
    >>> link = SampledLink(HopperPlant(env, plant_config(load_scenario("scenarios/rig_a_gap160.toml"))))
    >>> env.run(until=0.25)
    >>> link.observe().time_s  # the sample of 0.201 s (0.001 + 2 × 0.1), not 0.25
    0.201
    """

    def __init__(
        self, plant: HopperPlant, period_s: float = SENSOR_PERIOD_S, offset_s: float = SENSOR_OFFSET_S
    ) -> None:
        super().__init__(plant)
        self.sample: Observation | None = None
        self.sampled = self.env.event()
        self.ready = self.env.event()
        self.env.process(self._sampling(period_s, offset_s))

    def _sampling(self, period_s: float, offset_s: float) -> Generator[simpy.Event, Any, None]:
        yield self.env.timeout(offset_s)
        while True:
            self.sample = self.plant.observe()
            if not self.ready.triggered:
                self.ready.succeed()
            fired, self.sampled = self.sampled, self.env.event()
            fired.succeed()
            yield self.env.timeout(period_s)

    def observe(self) -> Observation:
        if self.sample is None:
            raise RuntimeError("SampledLink.observe before the first sample: wait for ready")
        state, frequency_hz, fault = self.plant.drive_status()
        return dataclasses.replace(
            self.sample, drive_state=state, frequency_hz=frequency_hz, drive_fault=fault
        )

    def events(self) -> list[simpy.Event]:
        """The next sample and every change of the drive (a crossing shows at the next sample)."""
        return [self.plant.changed, self.sampled]

    def started(self) -> Generator[simpy.Event, Any, None]:
        yield self.ready


def link_for(plant: HopperPlant, controller: Controller) -> InProcessLink:
    """The in-process link of ``controller``: the sampled sensors where it has ``sampled_sensors``.

    Only the adaptive controller has it; the others keep the exact crossings they were built
    and recorded on.
    """
    return SampledLink(plant) if controller.sampled_sensors else InProcessLink(plant)


def in_process_guard(controller: Controller, plant: HopperPlant) -> Guard:
    """The guard of a controller straight on ``plant``: nothing falls silent; the drive's own ramps."""
    drive = plant.config.drive
    settings = GuardSettings(ramp_up_s=drive.ramp_up_s, ramp_down_s=drive.ramp_down_s)
    return Guard(controller, settings, start_s=float(plant.env.now), reset_until_s=-math.inf)


def control_loop(
    env: simpy.Environment,
    controller: Controller,
    link: InProcessLink,
    plant: HopperPlant | None = None,
    *,
    on_cycle_start: Callable[[float], None] | None = None,
) -> Generator[simpy.Event, Any, None]:
    """The control process of ``controller`` straight on a plant:
    :func:`~pulsectl.control.loop.control_process` on ``link`` under :func:`in_process_guard`.

    ``on_cycle_start(now_s)`` is called where the controller starts a new cycle.
    """
    guard = in_process_guard(controller, plant or link.plant)
    guard.on_cycle_start = on_cycle_start
    link.guard = guard
    return control_process(env, guard, link)


class InProcessLoop:
    """The controller straight on the plant, in one SimPy environment: :func:`control_loop` on an
    :class:`InProcessLink`, or a :class:`SampledLink` for a controller with ``sampled_sensors``."""

    name = "inprocess"

    def __init__(self) -> None:
        self.cycle_starts_s: list[float] = []
        self.guard: Guard | None = None

    def start(
        self, env: simpy.Environment, plant: HopperPlant, controller: Controller, scenario: Any
    ) -> None:
        """Start the control process in ``env`` (``scenario`` is not needed in-process)."""
        link = link_for(plant, controller)
        env.process(control_loop(env, controller, link, plant))
        self.guard = link.guard
        self.cycle_starts_s = link.guard.cycle_starts_s  # type: ignore[union-attr]

    def summary(self) -> dict[str, Any]:
        """What the loop adds to a run's summary: nothing in-process."""
        return {}
