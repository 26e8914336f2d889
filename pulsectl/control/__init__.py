"""The pulse controller: a pure decision step, the loop that runs it, the link to the plant.

Every controller has the :class:`~pulsectl.control.contract.Controller` surface
(``update(now_s, observation) -> command | None``, with no clock, sleep or bus inside) and is made
by its mode's entry in :data:`~pulsectl.control.modes.MODES`. THE control loop
(:func:`~pulsectl.control.loop.control_process`) runs it under its
:class:`~pulsectl.control.guard.Guard` (drive silent, sensors stale, start-up reset, the command
against the drive's actual speed) on any link: in-process (:mod:`~pulsectl.control.link`), over
CAN (:mod:`pulsectl.canbus`) and in real time. Nothing here imports a bus library.
"""
