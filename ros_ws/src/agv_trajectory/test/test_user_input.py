"""CSV trajectories and streamed samples: spline fit accuracy and specific errors."""

import math

import numpy as np
import pytest

from agv_trajectory.user_input import StreamValidator, TrajectoryInputError, load_csv


def write(tmp_path, text, name="traj.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_circle_at_10hz_has_curvature_one_over_r(tmp_path):
    radius, speed = 6.0, 3.0
    t = np.arange(0.0, 12.0 + 1e-9, 0.1)
    th = speed / radius * t
    lines = ["t,x,y,psi"] + [f"{a:.3f},{radius * math.sin(b):.9f},{radius * (1 - math.cos(b)):.9f},"
                             f"{math.atan2(math.sin(b + 0.0), math.cos(b)):.9f}"
                             for a, b in zip(t, th)]
    tr = load_csv(write(tmp_path, "\n".join(lines)))
    assert tr.dt == pytest.approx(1 / 400)
    v, a = tr.velocity[:, :2], tr.acceleration[:, :2]
    curvature = (v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0]) / np.hypot(v[:, 0], v[:, 1]) ** 3
    inner = slice(len(tr) // 6, -len(tr) // 6)  # natural-spline end effects excluded
    np.testing.assert_allclose(curvature[inner], 1.0 / radius, rtol=0.01)
    # psi was wrapped in the file; the loader unwraps it.
    assert np.all(np.diff(tr.pose[:, 2]) > 0.0)


def test_explicit_derivatives_used_as_given(tmp_path):
    dt = 1 / 400
    rows = ["t,x,y,psi,x_dot,y_dot,psi_dot,x_ddot,y_ddot,psi_ddot"]
    for k in range(10):
        t = k * dt
        rows.append(f"{t},{t},{0.0},{0.0},1.0,0.0,0.0,0.0,0.0,0.0")
    tr = load_csv(write(tmp_path, "\n".join(rows)))
    np.testing.assert_allclose(tr.velocity[:, 0], 1.0)
    assert len(tr) == 10


@pytest.mark.parametrize("text, pattern", [
    ("", "empty file"),
    ("time,x,y\n0,0,0\n", "header"),
    ("t,x,y,psi\n0,0,0,0\n1,1,0,0\n", "at least 4"),
    ("t,x,y,psi\n0,0,0,0\n1,1,0,0\n1,2,0,0\n2,3,0,0\n", r"traj.csv:4: time 1.0 does not increase"),
    ("t,x,y,psi\n0,0,0,0\n1,nan,0,0\n2,2,0,0\n3,3,0,0\n", r"traj.csv:3: NaN"),
    ("t,x,y,psi\n0,0,0,0\n1,abc,0,0\n2,2,0,0\n3,3,0,0\n", r"traj.csv:3: not a number"),
    ("t,x,y,psi\n0,0,0,0\n1,1,0\n2,2,0,0\n3,3,0,0\n", r"traj.csv:3: 3 values"),
])
def test_malformed_files_give_specific_errors(tmp_path, text, pattern):
    with pytest.raises(TrajectoryInputError, match=pattern):
        load_csv(write(tmp_path, text))


def test_acceleration_limit_warns_or_refuses(tmp_path):
    text = "t,x,y,psi\n0,0,0,0\n0.5,0,0,0\n1.0,10,0,0\n1.5,10,0,0\n2.0,10,0,0\n"
    warnings = []
    load_csv(write(tmp_path, text), accel_limit=5.0, warnings=warnings)
    assert warnings and "exceeds the limit" in warnings[0]
    with pytest.raises(TrajectoryInputError, match="exceeds the limit"):
        load_csv(write(tmp_path, text), accel_limit=5.0, strict=True)


def test_missing_file_is_named(tmp_path):
    with pytest.raises(TrajectoryInputError, match="nope.csv"):
        load_csv(tmp_path / "nope.csv")


def test_stream_validator_rejects_and_names_samples():
    v = StreamValidator(accel_limit=15.0, max_jump=0.05)
    z = np.zeros(3)
    v.check(0, 0.0, [0, 0, 0], [1, 0, 0], z)
    v.check(1, 0.01, [0.01, 0, 0], [1, 0, 0], z)
    with pytest.raises(TrajectoryInputError, match="sample 2: NaN"):
        v.check(2, 0.02, [np.nan, 0, 0], [1, 0, 0], z)
    with pytest.raises(TrajectoryInputError, match="sample 3: time"):
        v.check(3, 0.005, [0.02, 0, 0], [1, 0, 0], z)
    with pytest.raises(TrajectoryInputError, match="sample 4: position jumps"):
        v.check(4, 0.02, [1.0, 0, 0], [1, 0, 0], z)
    with pytest.raises(TrajectoryInputError, match="sample 5: acceleration"):
        v.check(5, 0.02, [0.02, 0, 0], [1, 0, 0], [20.0, 0, 0])
    s = v.check(6, 0.02, [0.02, 0, 2 * math.pi], [1, 0, 0], z)   # yaw wrapped by 2 pi is no jump
    assert s.pose[2] == pytest.approx(0.0)
    assert v.accepted == 3 and v.rejected == 4
