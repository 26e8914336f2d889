"""The physics of pulsed discharge from a vibrating hopper (Tomas & Kache 2012).

Closed-form model (Eqs. 6-34) as pure numpy functions that broadcast, SI units
inside, and the discrete-event plant built on it. This package imports neither
python-can, cantools nor :mod:`pulsectl`.
"""

from __future__ import annotations

import importlib

#: Where each public name lives: imported on first use (PEP 562), so that importing one
#: submodule (``plant_model.design``, what ``pulsectl design`` needs) does not import the others
#: and scipy with them.
_WHERE: dict[str, str] = {
    "CONE": "bridge",
    "G": "bridge",
    "WEDGE": "bridge",
    "minimum_outlet_width": "bridge",
    "powder_minimum_outlet_width": "bridge",
    "Bottleneck": "design",
    "HopperDesign": "design",
    "design_hopper": "design",
    "discharge_time": "discharge",
    "height_at_time": "discharge",
    "incipient_time": "discharge",
    "integrate_incipient_flow": "discharge",
    "residence_time": "discharge",
    "steady_discharge_velocity": "discharge",
    "time_to_height": "discharge",
    "velocity_at_height": "discharge",
    "velocity_at_time": "discharge",
    "ModelError": "errors",
    "NoArchFreeOutletError": "errors",
    "HopperGeometry": "hopper",
    "annular_gap_area": "hopper",
    "frustum_volume": "hopper",
    "idle_time": "hopper",
    "mass_flow": "hopper",
    "operation_time": "hopper",
    "outlet_area": "hopper",
    "AIR": "materials",
    "Fluid": "materials",
    "Powder": "materials",
    "REFERENCE_LIMESTONE": "materials",
    "bed_euler_number": "permeation",
    "drag_coefficient": "permeation",
    "pressure_gradient": "permeation",
    "reynolds_number": "permeation",
    "separation_ratio": "permeation",
    "Drive": "vibration",
    "VibrationCurve": "vibration",
    "peak_velocity": "vibration",
    "unbalance_amplitude": "vibration",
}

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


# ``mass_flow`` names both a submodule (Jenike's mass-flow limit) and hopper's Eq. 27-28; the
# package's name is the function, as when __init__ imported everything. The submodule is loaded
# first, so that its loading (which binds its name on the package) cannot later replace the function.
importlib.import_module(f"{__name__}.mass_flow")
from plant_model.hopper import mass_flow  # noqa: E402  (after the submodule, on purpose)


def __getattr__(name: str) -> object:
    try:
        module = _WHERE[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value  # the next look-up is a plain one
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
