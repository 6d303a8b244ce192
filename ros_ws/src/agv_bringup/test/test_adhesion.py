"""At and past the adhesion limit, in process (the cores of the node graph): a floor the controller
is told nothing about, and drives asked for more power than they have."""

import numpy as np
import pytest

from agv_bringup.evaluate import run_adhesion_case


@pytest.mark.parametrize("name", ["j_turn", "eight_track_25"])
def test_a_slick_floor_keeps_the_path_and_the_heading_and_costs_time(name):
    """Plant mu 0.7: the friction estimate finds the floor, the governor slows the manoeuvre down
    along its path, the envelope keeps the yaw first. Without them the vehicle spins out."""
    _, protected, trace = run_adhesion_case((name, "0.7", True))
    assert protected["max_cross_track_error_m"] < 0.5
    assert protected["max_yaw_error_deg"] < 5.0 and protected["max_side_slip_deg"] < 6.0
    assert protected["reference_lag_s"] > 0.1                   # it slowed down, late on the timing
    assert protected["friction_settle_s"] < 1.0
    # one second after the estimate first moved it reads the floor within 10 % (the acceptance)
    fe = trace["friction_estimate"]
    moved = int(np.flatnonzero(fe != fe[0])[0])
    later = moved + int(round(1.0 / (trace["t"][1] - trace["t"][0])))
    assert abs(fe[later] - 0.7) < 0.07, (fe[later], trace["t"][moved])
    _, unprotected, _ = run_adhesion_case((name, "0.7", False))
    assert unprotected["max_yaw_error_deg"] > 30.0              # (what it protects against)


def test_launch_and_braking_beyond_the_drives_keep_the_path_and_the_slip():
    """The 45 km/h double lane change asks 36.5 kW of 30 kW: the envelope holds the along-track
    command to the drives' power, so no wheel spins or locks."""
    _, r, _ = run_adhesion_case(("double_lane_change_45", "1.0", True))
    assert r["max_cross_track_error_m"] < 0.5 and r["max_yaw_error_deg"] < 5.0
    assert r["max_kappa_abs"] < 2 * 0.06


def test_a_slick_rear_axle_is_found_and_kept_from_spinning_the_vehicle():
    """The rear axle on mu 0.7, the front on the nominal floor (the oversteering case): the
    estimate tells the axles apart, the DIA then asks the rear tyres for less, and the J-turn
    keeps its heading."""
    _, r, trace = run_adhesion_case(("j_turn", "rear 0.7", True))
    assert r["max_cross_track_error_m"] < 0.5
    assert r["max_yaw_error_deg"] < 5.0 and r["max_side_slip_deg"] < 6.0
    assert r["friction_settle_s"] < 1.0 and r["friction_error_after"] < 0.1, r
    front, rear = trace["axle_friction_estimate"][-1]
    assert abs(front - 1.0) < 0.1 and abs(rear - 0.7) < 0.07, (front, rear)
