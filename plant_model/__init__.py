"""The physics of pulsed discharge from a vibrating hopper (Tomas & Kache 2012).

Closed-form model (Eqs. 6-34) as pure numpy functions that broadcast, SI units
inside, and the discrete-event plant built on it. This package imports neither
python-can, cantools nor :mod:`pulsectl`.
"""

from plant_model.bridge import CONE, WEDGE, G, minimum_outlet_width, powder_minimum_outlet_width
from plant_model.design import Bottleneck, HopperDesign, design_hopper
from plant_model.discharge import (
    discharge_time,
    height_at_time,
    incipient_time,
    integrate_incipient_flow,
    residence_time,
    steady_discharge_velocity,
    time_to_height,
    velocity_at_height,
    velocity_at_time,
)
from plant_model.errors import ModelError, NoArchFreeOutletError
from plant_model.hopper import (
    HopperGeometry,
    annular_gap_area,
    frustum_volume,
    idle_time,
    mass_flow,
    operation_time,
    outlet_area,
)
from plant_model.materials import AIR, REFERENCE_LIMESTONE, Fluid, Powder
from plant_model.permeation import (
    bed_euler_number,
    drag_coefficient,
    pressure_gradient,
    reynolds_number,
    separation_ratio,
)
from plant_model.vibration import Drive, VibrationCurve, peak_velocity, unbalance_amplitude

__all__ = [
    "AIR",
    "CONE",
    "REFERENCE_LIMESTONE",
    "WEDGE",
    "Bottleneck",
    "Drive",
    "Fluid",
    "G",
    "HopperDesign",
    "HopperGeometry",
    "ModelError",
    "NoArchFreeOutletError",
    "Powder",
    "VibrationCurve",
    "annular_gap_area",
    "bed_euler_number",
    "design_hopper",
    "discharge_time",
    "drag_coefficient",
    "frustum_volume",
    "height_at_time",
    "idle_time",
    "incipient_time",
    "integrate_incipient_flow",
    "mass_flow",
    "minimum_outlet_width",
    "operation_time",
    "outlet_area",
    "peak_velocity",
    "powder_minimum_outlet_width",
    "pressure_gradient",
    "residence_time",
    "reynolds_number",
    "separation_ratio",
    "steady_discharge_velocity",
    "time_to_height",
    "unbalance_amplitude",
    "velocity_at_height",
    "velocity_at_time",
]
