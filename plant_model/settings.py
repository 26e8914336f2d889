"""Settings of the discrete-event plant beyond the physics: outlet during idle, sensors, consolidation."""

from __future__ import annotations

import math
from dataclasses import dataclass

from plant_model.errors import ModelError

#: What the outlet does while the drive is off (docs/model.md §6.2).
#: ``keeps_flowing``: it discharges ṁ_II until the volume is empty, as Eq. 34 assumes.
#: ``bridges_below_b_min``: it stops while b_outlet <= b_min,cone at the present v_peak.
OUTLET_IDLE_BEHAVIOURS = ("keeps_flowing", "bridges_below_b_min")

#: Consolidation models: ``none`` (exposure is measured only) or ``step`` (after
#: ``exposure_time_s`` of vibration with Ψ > Ψ_max, the outlet flow falls to
#: ``outlet_flow_factor``·ṁ_II until the volume below the gap has emptied).
CONSOLIDATION_MODELS = ("none", "step")


@dataclass(frozen=True)
class SensorSettings:
    """The silo's load cells, the continuous level measurement, point level switches, a weighed hopper.

    Parameters
    ----------
    level_switches : tuple of float
        Ψ at which point level switches sit, each in (0, 1).
    mass_noise_kg, level_noise : float
        Standard deviation of Gaussian noise on the load cells (kg) and on the
        level Ψ; 0 turns it off.
    mass_resolution_kg, level_resolution : float
        Quantisation step of the load cells (kg) and of Ψ; 0 turns it off.
    seed : int
        Seed of the noise generator.
    level_probe : bool
        Whether a continuous measurement of Ψ exists; without one the observation's
        ``level_psi`` is None (the switches, the load cells and the drive remain).
    hopper_load_cells : bool
        Whether the vibrating hopper is weighed: the observation's ``hopper_mass_kg``
        is the powder in it (the volume below the gap, tared), else None.
    hopper_mass_noise_kg, hopper_mass_resolution_kg : float
        Noise (standard deviation) and quantisation step of the hopper's load cells, kg.
    """

    level_switches: tuple[float, ...] = ()
    mass_noise_kg: float = 0.0
    level_noise: float = 0.0
    mass_resolution_kg: float = 0.0
    level_resolution: float = 0.0
    seed: int = 0
    level_probe: bool = True
    hopper_load_cells: bool = False
    hopper_mass_noise_kg: float = 0.0
    hopper_mass_resolution_kg: float = 0.0

    def __post_init__(self) -> None:
        for psi in self.level_switches:
            if not 0.0 < psi < 1.0:
                raise ModelError(f"level switches must sit at Ψ in (0, 1), got {psi!r}")
        for name in (
            "mass_noise_kg",
            "level_noise",
            "mass_resolution_kg",
            "level_resolution",
            "hopper_mass_noise_kg",
            "hopper_mass_resolution_kg",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ModelError(f"{name} must be a finite number >= 0, got {value!r}")


@dataclass(frozen=True)
class ConsolidationSettings:
    """The documented optional model of consolidation below the gap (see :data:`CONSOLIDATION_MODELS`)."""

    model: str = "none"
    exposure_time_s: float = 10.0
    outlet_flow_factor: float = 0.5

    def __post_init__(self) -> None:
        if self.model not in CONSOLIDATION_MODELS:
            raise ModelError(f"consolidation model must be one of {CONSOLIDATION_MODELS}, got {self.model!r}")
        if not (math.isfinite(self.exposure_time_s) and self.exposure_time_s > 0.0):
            raise ModelError(f"exposure_time_s must be > 0, got {self.exposure_time_s!r}")
        if not 0.0 < self.outlet_flow_factor <= 1.0:
            raise ModelError(f"outlet_flow_factor must be in (0, 1], got {self.outlet_flow_factor!r}")
