"""The run summary's DIA model error: a share of each axis's reference peak, and the absolute error
for an axis that had no reference to follow (a run stopped in the J-turn's straight start)."""

import math

import numpy as np

from agv_bringup import metrics


def run_log(model_error, accel_reference):
    n = len(model_error)
    pose = np.zeros((n, 3))
    return {"t": np.arange(n) * 0.0025, "ref_pose": pose, "truth_pose": pose, "truth_twist": np.zeros((n, 3)),
            "model_error": np.asarray(model_error, float), "accel_reference": np.asarray(accel_reference, float),
            "solve_us": np.full(n, 90.0), "fallback": np.zeros(n, bool), "saturated": np.zeros(n, bool)}


def test_model_error_is_a_share_of_each_axis_reference_peak():
    log = run_log([[0.04, -0.01, 0.0], [-0.02, 0.003, 0.05]], [[4.0, 0.5, 0.0], [-2.0, -1.0, 2.5]])
    figures = metrics.summary(log)
    assert figures["dia_model_error_max"] == [0.04, 0.01, 0.05]
    assert np.allclose(figures["dia_model_error_pct"], [100 * 0.04 / 4.0, 100 * 0.01 / 1.0, 100 * 0.05 / 2.5])
    assert metrics.model_error_text(figures["dia_model_error_max"], figures["dia_model_error_pct"]) == \
        "1.00 % / 1.00 % / 2.00 % of the reference"


def test_an_axis_without_a_reference_gives_its_absolute_error_not_a_share_of_zero():
    # the J-turn stopped in its straight start: p2 and yaw references 0 throughout
    log = run_log([[0.1, 0.0012, 3e-4], [0.2, -0.002, 0.0]], [[4.0, 0.0, 0.0], [4.0, 0.0, 0.0]])
    figures = metrics.summary(log)
    pct = figures["dia_model_error_pct"]
    assert math.isclose(pct[0], 5.0) and math.isnan(pct[1]) and math.isnan(pct[2])
    text = metrics.model_error_text(figures["dia_model_error_max"], pct)
    assert text == "5.00 % / 0.002 m/s^2 (no reference) / 0.0003 rad/s^2 (no reference) of the reference"
    # just above the floor it is a share again
    _, pct = metrics.model_error_of([[0.0, 0.001, 0.0]], [1.0, metrics.REFERENCE_PEAK_FLOOR, 1.0])
    assert math.isclose(pct[1], 10.0)


def test_a_run_with_a_latched_stop_has_its_tracking_error_until_the_stop():
    """The reference goes on at 6 m/s along x; the vehicle, 2 cm behind it, is stopped at t = 1 s
    with a constant deceleration of 5 m/s^2 (at rest after 1.2 s, 3.6 m on): the tracking figures
    are those before the stop (2 cm), the gap after it (8.405 m at the end) is the stop's, and the
    cross-track error is the 2 cm the vehicle starts behind the path's first point, over the
    whole run (it stops on its path)."""
    dt, v, decel, t_stop = 0.0025, 6.0, 5.0, 1.0
    t = np.arange(0, 3.0, dt)
    ref = np.zeros((len(t), 3))
    ref[:, 0] = v * t
    after = np.clip(t - t_stop, 0.0, v / decel)
    x = np.where(t < t_stop, v * t - 0.02, v * t_stop - 0.02 + v * after - 0.5 * decel * after ** 2)
    truth = np.zeros_like(ref)
    truth[:, 0] = x
    log = {"t": t, "ref_pose": ref, "truth_pose": truth, "truth_twist": np.zeros((len(t), 3))}
    whole = metrics.summary(log)
    stopped = metrics.summary(log, stopped_at_s=t_stop)
    end_gap = v * t[-1] - (v * t_stop - 0.02 + v * v / decel - 0.5 * v * v / decel)
    assert math.isclose(whole["max_position_error_m"], end_gap, rel_tol=1e-9)          # 8.405 m: not tracking
    assert math.isclose(stopped["max_position_error_m"], 0.02, rel_tol=1e-9)
    assert math.isclose(stopped["rms_position_error_m"], 0.02, rel_tol=1e-9)
    assert math.isclose(stopped["max_position_error_after_stop_m"], end_gap, rel_tol=1e-9)
    assert stopped["tracked_until_s"] == t_stop
    assert math.isclose(stopped["max_cross_track_error_m"], 0.02, rel_tol=1e-9)
    assert whole["max_cross_track_error_m"] == stopped["max_cross_track_error_m"]
    assert metrics.summary(log, stopped_at_s=0.0)["max_position_error_m"] == 0.02     # a stop at the start
