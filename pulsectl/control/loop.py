"""THE control loop: one process for every link, in-process, over the DBC's bus or as a CANopen master.

:func:`control_process` is the loop: it lets the link take what came in, lets the
:class:`~pulsectl.control.guard.Guard` and its controller decide, lets the link send what is due,
and waits as long as the link says (a plant's next change in-process, the next command cycle on a
bus, the controller's or the guard's next deadline). What differs between links is only how they
receive, send and wait (:class:`ControlLink`); the rules are the guard's, the decisions the
controller's. :class:`Loop` is how a run connects its controller and plant (the in-process loop of
:mod:`~pulsectl.control.link`, the simulated-time loop of each bus profile).
"""

from __future__ import annotations

from collections.abc import Generator
from typing import Any, Protocol

import simpy

from plant_model.plant import HopperPlant
from pulsectl.control.contract import Controller
from pulsectl.control.controller import DriveCommand
from pulsectl.control.guard import Guard, Watched


class ControlLink(Watched, Protocol):
    """A link as the loop drives it (besides what the guard reads of it, :class:`~.guard.Watched`)."""

    def started(self) -> Generator[simpy.Event, Any, None]:
        """What to wait for before the first decision (the first sensor sample, say)."""
        ...

    def receive(self) -> None:
        """Take what came in since the last wake."""
        ...

    def transmit(self, now: float, command: DriveCommand | None) -> None:
        """Send what is due now; ``command`` is the controller's new command, if any (tell the guard
        what went to the drive: :meth:`Guard.sent`)."""
        ...

    def wait(self, now: float) -> simpy.Event:
        """The event the loop waits on for its next wake."""
        ...


def control_process(
    env: simpy.Environment, guard: Guard, link: ControlLink
) -> Generator[simpy.Event, Any, None]:
    """The control loop of ``guard``'s controller on ``link``, as a SimPy process."""
    yield from link.started()
    while True:
        link.receive()
        now = env.now
        link.transmit(now, guard.decide(now, link))
        yield link.wait(now)


class Loop(Protocol):
    """How a run connects its controller and plant (:class:`~pulsectl.control.link.InProcessLoop`,
    and each bus profile's simulated-time loop, :data:`pulsectl.canbus.profiles.PROFILES`)."""

    #: The summary's ``bus``.
    name: str
    #: Where the controller started each cycle, in s, as the run goes.
    cycle_starts_s: list[float]

    def start(
        self, env: simpy.Environment, plant: HopperPlant, controller: Controller, scenario: Any
    ) -> None: ...

    def summary(self) -> dict[str, Any]: ...
