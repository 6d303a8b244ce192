"""Parameter file loader: values, ranges, missing and unknown keys, non-finite values."""

import math

import pytest
import yaml

from agv_vehicle import DEFAULT_PARAMS_FILE, ParameterError, load_vehicle_params, params_from_dict


def _write(tmp_path, mutate):
    data = yaml.safe_load(DEFAULT_PARAMS_FILE.read_text())
    mutate(data)
    path = tmp_path / "vehicle.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_default_file_has_report_values(params):
    assert params.chassis.mass == 487.0
    assert params.chassis.yaw_inertia == 305.0
    assert params.wheelbase == pytest.approx(1.4)
    assert params.steer.travel_limit == pytest.approx(math.radians(350.0), rel=1e-6)
    assert params.tyre.lateral.slip_peak == pytest.approx(math.tan(math.radians(7.0)), rel=1e-6)
    assert params.control.sample_time == pytest.approx(1 / 400)
    # Nominal load consistent with the mass: m g / 4.
    assert params.tyre.nominal_load == pytest.approx(params.chassis.mass * params.chassis.gravity / 4,
                                                     rel=1e-3)


def test_negative_mass_names_key_and_file(tmp_path):
    path = _write(tmp_path, lambda d: d["chassis"].__setitem__("mass", -1.0))
    with pytest.raises(ParameterError, match=r"mass") as err:
        load_vehicle_params(path)
    assert str(path) in str(err.value)


def test_missing_key_names_key_and_file(tmp_path):
    path = _write(tmp_path, lambda d: d["tyre"]["lateral"].pop("shape"))
    with pytest.raises(ParameterError, match=r"missing key 'tyre\.lateral\.shape'") as err:
        load_vehicle_params(path)
    assert str(path) in str(err.value)


def test_unknown_key_names_key_and_file(tmp_path):
    path = _write(tmp_path, lambda d: d["wheel"].__setitem__("radius_typo", 0.3))
    with pytest.raises(ParameterError, match=r"unknown key 'wheel\.radius_typo'") as err:
        load_vehicle_params(path)
    assert str(path) in str(err.value)
    path = _write(tmp_path, lambda d: d.__setitem__("extra_section", {}))
    with pytest.raises(ParameterError, match=r"unknown key 'extra_section'"):
        load_vehicle_params(path)


def test_nan_and_wrong_type_rejected(tmp_path):
    path = _write(tmp_path, lambda d: d["chassis"].__setitem__("cog_height", float("nan")))
    with pytest.raises(ParameterError, match="cog_height"):
        load_vehicle_params(path)
    path = _write(tmp_path, lambda d: d["chassis"].__setitem__("mass", "heavy"))
    with pytest.raises(ParameterError, match="mass"):
        load_vehicle_params(path)


def test_unreadable_file_is_named(tmp_path):
    with pytest.raises(ParameterError, match="does_not_exist.yaml"):
        load_vehicle_params(tmp_path / "does_not_exist.yaml")


def test_round_trip_through_dict(params):
    from agv_vehicle import params_to_dict
    assert params_from_dict(params_to_dict(params)) == params
