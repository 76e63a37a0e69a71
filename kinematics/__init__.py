"""Pure kinematics library of the calibration cockpit: flexible model, simulator, measurement files.

No web imports here: ``app/`` builds the server and the 3D scene on top of this package.
"""

from .errors import CockpitError, DataFileError, ParamsFileError, RobotError, SpecError
from .model import Context, FlexibleModel, Prediction
from .robot import BUILTIN, Robot, load_robot
from .spec import EFFECTS, PRESETS, EffectInstance, parse_spec

__all__ = [
    "BUILTIN", "EFFECTS", "PRESETS", "CockpitError", "Context", "DataFileError", "EffectInstance",
    "FlexibleModel", "ParamsFileError", "Prediction", "Robot", "RobotError", "SpecError", "load_robot",
    "parse_spec",
]
