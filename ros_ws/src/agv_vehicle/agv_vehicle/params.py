"""Vehicle and tyre parameters: typed, range-checked, loaded from one YAML file.

This module owns the parameter schema of the ATS/AGV (docs/model.md, section 1). Each field carries
its unit and allowed range; constructing a dataclass validates it (finite, in range), and
:func:`load_vehicle_params` refuses missing and unknown keys, naming the key and the file.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import yaml

DEFAULT_PARAMS_FILE = Path(__file__).resolve().parent / "data" / "ats_agv.yaml"


class ParameterError(ValueError):
    """A parameter file or value is invalid; the message names the key (and the file)."""


def _p(lo: float, hi: float, unit: str, doc: str):
    """A float field with an inclusive range ``[lo, hi]`` and a unit."""
    return field(metadata={"lo": lo, "hi": hi, "unit": unit, "doc": doc})


class _Validated:
    """Range/finiteness check of every float field, run on construction."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if "lo" not in f.metadata:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParameterError(f"{type(self).__name__}.{f.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ParameterError(f"{type(self).__name__}.{f.name} is not finite ({value})")
            lo, hi = f.metadata["lo"], f.metadata["hi"]
            if not lo <= value <= hi:
                raise ParameterError(
                    f"{type(self).__name__}.{f.name} = {value} {f.metadata['unit']} is outside "
                    f"[{lo}, {hi}] ({f.metadata['doc']})")
            object.__setattr__(self, f.name, float(value))


@dataclass(frozen=True)
class ChassisParams(_Validated):
    mass: float = _p(1.0, 1.0e5, "kg", "vehicle mass")
    yaw_inertia: float = _p(1.0e-3, 1.0e6, "kg m^2", "yaw inertia about the CoG")
    cog_to_front_axle: float = _p(0.01, 10.0, "m", "LF")
    cog_to_rear_axle: float = _p(0.01, 10.0, "m", "LR")
    half_track_front: float = _p(0.01, 5.0, "m", "SF")
    half_track_rear: float = _p(0.01, 5.0, "m", "SR")
    cog_height: float = _p(0.0, 5.0, "m", "CoG height h")
    gravity: float = _p(9.0, 10.0, "m/s^2", "gravitational acceleration")
    rolling_resistance: float = _p(0.0, 0.2, "-", "rolling-resistance coefficient")
    top_speed: float = _p(0.1, 100.0, "m/s", "top speed")


@dataclass(frozen=True)
class WheelParams(_Validated):
    effective_radius: float = _p(0.05, 2.0, "m", "effective rolling radius Re")
    inertia: float = _p(1.0e-4, 100.0, "kg m^2", "wheel spin inertia Jw at the wheel")
    viscous_friction: float = _p(0.0, 100.0, "N m s/rad", "wheel viscous friction Bw")


@dataclass(frozen=True)
class DriveParams(_Validated):
    gear_ratio: float = _p(0.1, 1000.0, "-", "drive gear ratio i_d")
    motor_time_constant: float = _p(1.0e-5, 1.0, "s", "drive motor lag tau_d")
    wheel_torque_limit: float = _p(0.0, 1.0e5, "N m", "drive torque limit at the wheel")
    power_limit: float = _p(0.0, 1.0e6, "W", "drive power limit per wheel")

    @property
    def motor_torque_limit(self) -> float:
        """The drive motor's torque limit [N m]: the wheel's over the gear ratio."""
        return self.wheel_torque_limit / self.gear_ratio


@dataclass(frozen=True)
class SteerParams(_Validated):
    gear_ratio: float = _p(0.1, 1000.0, "-", "steer gear ratio i_st")
    motor_time_constant: float = _p(1.0e-5, 1.0, "s", "steer motor lag tau_s")
    inertia: float = _p(1.0e-4, 100.0, "kg m^2", "steer inertia Js about the steer axis")
    viscous_friction: float = _p(0.0, 1000.0, "N m s/rad", "steer-axis viscous friction")
    torque_limit: float = _p(0.0, 1.0e5, "N m", "steer torque limit at the steer axis")
    travel_limit: float = _p(0.1, 20.0, "rad", "steer travel limit (+-)")
    rate_limit: float = _p(0.01, 100.0, "rad/s", "steer rate limit")
    pneumatic_trail: float = _p(0.0, 0.2, "m", "self-aligning moment arm (plant only)")

    @property
    def motor_torque_limit(self) -> float:
        """The steer motor's torque limit [N m]: the steer axis' over the gear ratio."""
        return self.torque_limit / self.gear_ratio


@dataclass(frozen=True)
class MagicFormulaParams(_Validated):
    mu_peak: float = _p(0.01, 5.0, "-", "peak friction D")
    slip_peak: float = _p(1.0e-3, 1.0, "-", "slip at the force peak")
    shape: float = _p(1.0001, 1.99, "-", "shape factor C (1 < C < 2 keeps a single peak)")

    @property
    def stiffness_factor(self) -> float:
        """B = tan(pi / (2 C)) / x_peak, so the peak of sin(C atan(B x)) lies at x_peak."""
        return math.tan(math.pi / (2.0 * self.shape)) / self.slip_peak

    @property
    def slip_stiffness(self) -> float:
        """Normalised slip stiffness c = B C D = d(F/Fz)/dx at x = 0 [-]."""
        return self.stiffness_factor * self.shape * self.mu_peak

    @property
    def sliding_friction(self) -> float:
        """Normalised force at large slip D sin(C pi / 2) [-]."""
        return self.mu_peak * math.sin(self.shape * math.pi / 2.0)


@dataclass(frozen=True)
class CombinedSlipParams(_Validated):
    rx1: float = _p(0.0, 1000.0, "-", "Gx: B_x,alpha = rx1 cos(atan(rx2 kappa))")
    rx2: float = _p(0.0, 1000.0, "-", "Gx: B_x,alpha = rx1 cos(atan(rx2 kappa))")
    ry1: float = _p(0.0, 1000.0, "-", "Gy: B_y,kappa = ry1 cos(atan(ry2 alpha))")
    ry2: float = _p(0.0, 1000.0, "-", "Gy: B_y,kappa = ry1 cos(atan(ry2 alpha))")


@dataclass(frozen=True)
class TyreParams(_Validated):
    longitudinal: MagicFormulaParams
    lateral: MagicFormulaParams
    combined: CombinedSlipParams
    nominal_load: float = _p(1.0, 1.0e6, "N", "nominal vertical load Fz0")
    load_sensitivity: float = _p(-0.5, 0.5, "-", "d(mu)/d(dFz/Fz0)")
    relaxation_length: float = _p(1.0e-3, 2.0, "m", "tyre relaxation length sigma")


@dataclass(frozen=True)
class LoadTransferParams(_Validated):
    pitch_frequency: float = _p(0.05, 100.0, "Hz", "ax filter natural frequency")
    pitch_damping: float = _p(0.05, 5.0, "-", "ax filter damping ratio")
    roll_frequency: float = _p(0.05, 100.0, "Hz", "ay filter natural frequency")
    roll_damping: float = _p(0.05, 5.0, "-", "ay filter damping ratio")


@dataclass(frozen=True)
class KinematicsParams(_Validated):
    slip_speed_floor: float = _p(1.0e-3, 5.0, "m/s", "slip denominator floor v_min")


@dataclass(frozen=True)
class ControlParams(_Validated):
    sample_rate: float = _p(1.0, 10000.0, "Hz", "control sample rate")

    @property
    def sample_time(self) -> float:
        return 1.0 / self.sample_rate


@dataclass(frozen=True)
class VehicleParams:
    """All parameters of the ATS/AGV (one instance per stack, read from one file)."""

    chassis: ChassisParams
    wheel: WheelParams
    drive: DriveParams
    steer: SteerParams
    tyre: TyreParams
    load_transfer: LoadTransferParams
    kinematics: KinematicsParams
    control: ControlParams

    @property
    def wheelbase(self) -> float:
        return self.chassis.cog_to_front_axle + self.chassis.cog_to_rear_axle

    def replace(self, **sections: Any) -> "VehicleParams":
        """Copy with whole sections replaced, e.g. ``p.replace(tyre=new_tyre)``."""
        return dataclasses.replace(self, **sections)


def _build(cls: type, data: Any, where: str, source: str):
    """Build dataclass ``cls`` from mapping ``data``, refusing unknown and missing keys; ``where`` is
    the key path so far ('' at the top level), used in the messages."""
    if not isinstance(data, Mapping):
        what = f"'{where}'" if where else "the top level"
        raise ParameterError(f"{source}: {what} must be a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = [f.name for f in dataclasses.fields(cls)]

    def key(name: str) -> str:
        return f"{where}.{name}" if where else name

    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ParameterError(f"{source}: unknown key '{key(unknown[0])}' (known: {', '.join(sorted(fields))})")
    missing = sorted(set(fields) - set(data))
    if missing:
        raise ParameterError(f"{source}: missing key '{key(missing[0])}'")
    kwargs = {name: _build(hints[name], data[name], key(name), source)
              if dataclasses.is_dataclass(hints[name]) else data[name] for name in fields}
    try:
        return cls(**kwargs)
    except ParameterError as exc:
        raise ParameterError(f"{source}: '{where}': {exc}") from None


def params_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> VehicleParams:
    """Build and validate :class:`VehicleParams` from a nested mapping (the YAML layout)."""
    return _build(VehicleParams, data, "", source)


def params_to_dict(params: VehicleParams) -> dict:
    """The nested-mapping form of ``params`` (inverse of :func:`params_from_dict`)."""
    return dataclasses.asdict(params)


def load_vehicle_params(path: str | Path | None = None) -> VehicleParams:
    """Load the vehicle parameter file (default: the packaged ``ats_agv.yaml``).

    Raises ParameterError naming the file and the offending key on a missing, unknown, non-finite
    or out-of-range value.
    """
    path = Path(path) if path else DEFAULT_PARAMS_FILE
    try:
        text = path.read_text()
    except OSError as exc:
        raise ParameterError(f"{path}: cannot read vehicle parameter file ({exc.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ParameterError(f"{path}: not valid YAML ({exc})") from None
    return params_from_dict(data, source=str(path))


def write_at_rate(source: str | Path | None, sample_rate: float, out: str | Path) -> Path:
    """Write the vehicle parameter file ``source`` (None or '': the packaged one) to ``out`` with
    the control rate ``sample_rate`` [Hz] instead of its own; every other value as it was. The
    rate is the one parameter of the whole loop (DIA, servos, estimator, simulator, trajectory,
    recorder), so a run at another rate hands every node this file. ParameterError when the rate
    is out of its range or ``source`` is not a valid parameter file."""
    params = load_vehicle_params(source)
    data = params_to_dict(params)
    data["control"]["sample_rate"] = float(sample_rate)
    params_from_dict(data, source=f"{source or DEFAULT_PARAMS_FILE} at {sample_rate} Hz")   # validates
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    def plain(v):           # YAML's safe dumper takes lists, not tuples
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return [plain(x) for x in v] if isinstance(v, (list, tuple)) else v
    out.write_text(f"# {source or DEFAULT_PARAMS_FILE}, with the control rate set to {sample_rate} Hz\n"
                   + yaml.safe_dump(plain(data), sort_keys=False))
    return out
