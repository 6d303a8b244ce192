import pytest

from agv_dia.allocation import AllocationSettings, DynamicInverse
from agv_dia.objective import ObjectiveWeights
from agv_dia.solver import SolverSettings
from agv_vehicle import VehicleModel, load_vehicle_params

from dia_helpers import TS


@pytest.fixture(scope="session")
def model():
    return VehicleModel(load_vehicle_params())


@pytest.fixture
def make_dia(model):
    def make(solver=None, weights=None, settings=None, vehicle=None):
        return DynamicInverse(vehicle or model, weights or ObjectiveWeights(), solver or SolverSettings(),
                              settings or AllocationSettings(), TS)
    return make

