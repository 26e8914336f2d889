"""Fit scenario keys to a rig's own measurements: weighted least squares, standard errors, identifiability.

``pulsectl calibrate SCENARIO --data FILE ... --fit KEY[,KEY...]`` reads CSV files whose kind
their columns tell, evaluates the model for every measured row through the code ``design`` and
``simulate`` use, and fits the keys with :func:`scipy.optimize.least_squares`. The parts:

- :mod:`.keys`: ``--fit KEY[=LOW:HIGH]`` and the scenario with new values;
- :mod:`.kinds`: one class per kind of data (columns, checks, model, residuals, plot) and :data:`KINDS`;
- :mod:`.data`: a CSV file (or a CAN log's columns) read and checked into a :class:`DataSet`;
- :mod:`.model`: the closed form at every row (:mod:`plant_model.bottleneck`) and the plant for a trace;
- :mod:`.fit`: the weighted least squares, standard errors, identifiability and bounds;
- :mod:`.result` and :mod:`.output`: the result object, the calibrated TOML and the figure.
"""

from pulsectl.analysis.calibration.data import DataSet, read_data, trace_data
from pulsectl.analysis.calibration.errors import CalibrationError
from pulsectl.analysis.calibration.fit import (
    BOUND_RTOL,
    LOSSES,
    MAX_CONDITION,
    MAX_CORRELATION,
    calibrate,
    model_of,
)
from pulsectl.analysis.calibration.keys import FitKey, key_value, parse_fit, with_values
from pulsectl.analysis.calibration.kinds import BRIDGING_SCALE_M, KINDS, STEADY_MEASURED, DataKind
from pulsectl.analysis.calibration.model import ReplayLoop, row_model, trace_model
from pulsectl.analysis.calibration.output import calibrated_toml, calibration_figure, plot_calibration
from pulsectl.analysis.calibration.result import CalibrationResult

__all__ = [
    "BOUND_RTOL",
    "BRIDGING_SCALE_M",
    "KINDS",
    "LOSSES",
    "MAX_CONDITION",
    "MAX_CORRELATION",
    "STEADY_MEASURED",
    "CalibrationError",
    "CalibrationResult",
    "DataKind",
    "DataSet",
    "FitKey",
    "ReplayLoop",
    "calibrate",
    "calibrated_toml",
    "calibration_figure",
    "key_value",
    "model_of",
    "parse_fit",
    "plot_calibration",
    "read_data",
    "row_model",
    "trace_data",
    "trace_model",
    "with_values",
]
