import pytest

from agv_vehicle import VehicleModel, load_vehicle_params


@pytest.fixture(scope="session")
def params():
    return load_vehicle_params()


@pytest.fixture(scope="session")
def model(params):
    return VehicleModel(params)
