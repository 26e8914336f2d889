"""The loop between the controller and the drive and sensors it commands and reads.

A link has two methods: ``send(command)`` and ``observe()``. The in-process link
here goes straight to a :class:`plant_model.plant.HopperPlant`; over CAN the nodes
of :mod:`pulsectl.canbus.nodes` encode the same commands with the DBC and send
them on an injected bus.

:func:`control_loop` is the one control process: it asks the controller whenever
the plant changes and at the controller's own next deadline, and sends what it
decides. :class:`InProcessLoop` runs it on an :class:`InProcessLink`; a
:class:`~pulsectl.simulation.run.Simulation` takes it, or the CAN loop of
:mod:`pulsectl.canbus.loop`, as its loop.
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from typing import Any, Protocol

import simpy

from plant_model.plant import HopperPlant, Observation
from pulsectl.control.controller import DriveCommand, PulseController


class Link(Protocol):
    def send(self, command: DriveCommand) -> None: ...

    def observe(self) -> Observation: ...


class InProcessLink:
    """Commands and observations straight to and from a plant in the same SimPy environment."""

    def __init__(self, plant: HopperPlant) -> None:
        self.plant = plant

    def send(self, command: DriveCommand) -> None:
        if command.fault_reset:
            self.plant.reset()
        self.plant.command(command.run, command.frequency_hz)

    def observe(self) -> Observation:
        return self.plant.observe()


def control_loop(
    env: simpy.Environment,
    controller: PulseController,
    link: Link,
    plant: HopperPlant,
    *,
    on_cycle_start: Callable[[float], None] | None = None,
) -> Generator[simpy.Event, Any, None]:
    """The control process: ``controller.update`` at every plant change and deadline, commands to ``link``.

    ``on_cycle_start(now_s)`` is called where the controller starts a new cycle.
    """
    while True:
        cycles = controller.cycles
        command = controller.update(env.now, link.observe())
        if on_cycle_start is not None and controller.cycles != cycles:
            on_cycle_start(env.now)
        if command is not None:
            link.send(command)
        waits = [plant.changed]
        deadline = controller.next_deadline_s
        if deadline is not None and deadline > env.now:  # one not after now was just decided on
            waits.append(env.timeout(max(deadline - env.now, 0.0)))
        yield env.any_of(waits)


class InProcessLoop:
    """The controller straight on the plant, in one SimPy environment: :func:`control_loop` on an
    :class:`InProcessLink`."""

    name = "inprocess"

    def __init__(self) -> None:
        self.cycle_starts_s: list[float] = []

    def start(
        self, env: simpy.Environment, plant: HopperPlant, controller: PulseController, scenario: Any
    ) -> None:
        """Start the control process in ``env`` (``scenario`` is not needed in-process)."""
        env.process(
            control_loop(
                env, controller, InProcessLink(plant), plant, on_cycle_start=self.cycle_starts_s.append
            )
        )

    def summary(self) -> dict[str, Any]:
        """What the loop adds to a run's summary: nothing in-process."""
        return {}
