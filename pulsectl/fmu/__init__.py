"""The plant as an FMI 2.0 co-simulation FMU (``pulsectl fmu SCENARIO -o FILE.fmu``).

- :mod:`~pulsectl.fmu.interface`: the FMU's variables (inputs, outputs, parameters, their units),
  from a scenario; no FMI library needed;
- :mod:`~pulsectl.fmu.stepper`: :class:`PlantStepper`, the event-driven plant stepped from one
  communication point to the next, with its state as plain values (get/set FMU state);
- :mod:`~pulsectl.fmu.slave`: the pythonfmu ``Fmi2Slave`` that the FMU runs;
- :mod:`~pulsectl.fmu.build`: :func:`~pulsectl.fmu.build.build_fmu`, the FMU file with the scenario inside;
- :mod:`~pulsectl.fmu.signals`: a run's drive commands as an input signal for FMPy.

pythonfmu is needed to build an FMU (the ``fmu`` extra); running one needs a Python with
pulsectl installed (the FMU carries its own copy of pythonfmu's Python part).
"""

from pulsectl.fmu.interface import DRIVE_STATE_CODES, FmuInterface, interface_of
from pulsectl.fmu.stepper import DriveInputs, PlantStepper

__all__ = ["DRIVE_STATE_CODES", "DriveInputs", "FmuInterface", "PlantStepper", "interface_of"]
