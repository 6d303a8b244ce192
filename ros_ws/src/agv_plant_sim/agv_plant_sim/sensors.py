"""Sensor models of the ATS/AGV (no ROS): what the real vehicle measures, with noise, bias and rate
(report section 8; docs/model.md, section 9). Seeded, so runs are reproducible; every noise source can
be switched off. Each device draws its noise from a stream of its own (spawned from the seed), so
one device's draws never shift another's: the magnet fixes, at their own rate, carry the same noise
whatever the control rate, and runs at different rates compare on the same fixes.

- joint encoders: wheel angle and speed, steer angle and rate (400 Hz)
- IMU: gyro yaw rate (with a constant bias) and planar accelerometers (gravity removed) (400 Hz)
- magnet grid: position fixes (x, y) and heading from the floor magnets at their own rate (100 Hz)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .plant import PlantOutputs, PlantState


@dataclass(frozen=True)
class SensorSettings:
    seed: int = 1
    noise: bool = True                 # False: every sensor is ideal (no noise, no bias)
    wheel_speed_noise: float = 0.05    # [rad/s]
    steer_angle_noise: float = 0.0005  # [rad]
    steer_rate_noise: float = 0.01     # [rad/s]
    gyro_noise: float = 0.005          # [rad/s]
    gyro_bias: float = 0.002           # [rad/s] constant
    accel_noise: float = 0.05          # [m/s^2]
    accel_bias: float = 0.0            # [m/s^2] constant, both axes
    magnet_rate: float = 100.0         # [Hz]
    magnet_noise: float = 0.005        # [m]
    magnet_yaw_noise: float = 0.002    # [rad]

    def __post_init__(self) -> None:
        for name in ("wheel_speed_noise", "steer_angle_noise", "steer_rate_noise", "gyro_noise",
                     "accel_noise", "magnet_noise", "magnet_yaw_noise"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"sensor setting {name} = {v} must be finite and >= 0")
        if not (math.isfinite(self.magnet_rate) and self.magnet_rate > 0.0):
            raise ValueError("magnet_rate must be > 0")


def sensor_settings_from(values: dict) -> SensorSettings:
    """The settings of a node's parameters named as the fields (the simulator's and the emulator's)."""
    return SensorSettings(**{name: values[name] for name in SensorSettings.__dataclass_fields__ if name in values}
                          | {"noise": values.get("sensor_noise", True)})


@dataclass(frozen=True)
class SensorSample:
    wheel_angle: np.ndarray
    omega: np.ndarray
    delta: np.ndarray
    delta_rate: np.ndarray
    gyro_z: float
    accel: np.ndarray            # (ax, ay) in body axes [m/s^2]
    magnet: np.ndarray | None    # (x, y, psi) fix, or None between fixes


class Sensors:
    def __init__(self, settings: SensorSettings, control_rate: float):
        self.settings = settings
        self.encoder_rng, self.imu_rng, self.magnet_rng = (
            np.random.default_rng(stream) for stream in np.random.SeedSequence(settings.seed).spawn(3))
        self.decimation = max(1, int(round(control_rate / settings.magnet_rate)))
        self.k = 0

    def snapshot(self) -> tuple:
        """What :meth:`sample` changes (the sample counter, the noise generators), to :meth:`restore`."""
        return self.k, tuple(rng.bit_generator.state for rng in (self.encoder_rng, self.imu_rng, self.magnet_rng))

    def restore(self, snapshot: tuple) -> None:
        self.k, states = snapshot
        for rng, state in zip((self.encoder_rng, self.imu_rng, self.magnet_rng), states):
            rng.bit_generator.state = state

    def _n(self, rng, sigma, size=None):
        if not self.settings.noise or sigma == 0.0:
            return np.zeros(size) if size else 0.0
        return rng.normal(0.0, sigma, size)

    def sample(self, state: PlantState, out: PlantOutputs) -> SensorSample:
        s = self.settings
        bias = s.gyro_bias if s.noise else 0.0
        abias = s.accel_bias if s.noise else 0.0
        magnet = None
        if self.k % self.decimation == 0:
            magnet = state.pose.copy() + np.concatenate([self._n(self.magnet_rng, s.magnet_noise, 2),
                                                         [self._n(self.magnet_rng, s.magnet_yaw_noise)]])
        self.k += 1
        return SensorSample(
            wheel_angle=state.wheel_angle.copy(),
            omega=state.omega + self._n(self.encoder_rng, s.wheel_speed_noise, 4),
            delta=state.delta + self._n(self.encoder_rng, s.steer_angle_noise, 4),
            delta_rate=state.delta_rate + self._n(self.encoder_rng, s.steer_rate_noise, 4),
            gyro_z=float(state.body_velocity[2] + bias + self._n(self.imu_rng, s.gyro_noise)),
            accel=out.body_acceleration[:2] + abias + self._n(self.imu_rng, s.accel_noise, 2),
            magnet=magnet)
