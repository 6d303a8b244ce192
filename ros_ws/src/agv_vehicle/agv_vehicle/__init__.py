"""agv_vehicle: the shared physics of the ATS/AGV (parameters, tyre, kinematics, two-track body).

Pure Python + numpy/scipy; imports no ROS. The DIA, the servos, the simulator and the estimator all
build their models from here, so there is one tyre model and one parameter file.
"""

from .body import AllocationForces, LoadTransferFilter, VehicleModel, require_finite
from .kinematics import AXLE_NAMES, AXLE_OF_WHEEL, WHEEL_NAMES, wheel_friction
from .limits import FRICTION_SCALE_BOUNDS, PlausibilityLimits
from .params import (DEFAULT_PARAMS_FILE, ParameterError, VehicleParams, load_vehicle_params,
                     params_from_dict, params_to_dict, write_at_rate)
from .tyre import TyreForces, TyreModel, TyreModelError

__all__ = [
    "AXLE_NAMES", "AXLE_OF_WHEEL", "AllocationForces", "DEFAULT_PARAMS_FILE", "FRICTION_SCALE_BOUNDS", "LoadTransferFilter", "ParameterError", "PlausibilityLimits", "TyreForces",
    "TyreModel", "TyreModelError", "VehicleModel", "VehicleParams", "WHEEL_NAMES",
    "load_vehicle_params", "wheel_friction", "params_from_dict", "params_to_dict", "require_finite", "write_at_rate",
]
