"""Reference governor: plays the manoeuvre on its own path, slower where the floor cannot give what
its timing asks, and unchanged where it can."""

import numpy as np
import pytest

from agv_trajectory.governor import GovernedPlayer, GovernorSettings
from agv_trajectory.manoeuvres import generate
from agv_trajectory.player import ReferencePlayer
from agv_vehicle import VehicleModel, load_vehicle_params
from agv_vehicle.envelope import ForceEnvelope

ENV = ForceEnvelope(VehicleModel(load_vehicle_params()))


def play(player, n, dt):
    return [player.sample(k * dt) for k in range(n)]


def test_a_feasible_manoeuvre_and_a_disabled_governor_play_the_plain_trajectory_bit_for_bit():
    tr = generate("j_turn")
    plain = play(ReferencePlayer(tr), len(tr) + 50, tr.dt)
    for settings in (GovernorSettings(), GovernorSettings(enabled=False)):
        governed = play(GovernedPlayer(tr, ENV, settings, 1.0), len(tr) + 50, tr.dt)
        for a, b in zip(plain, governed):
            assert np.array_equal(a.pose, b.pose) and np.array_equal(a.velocity, b.velocity)
            assert np.array_equal(a.acceleration, b.acceleration)
            assert (a.last_sample, a.finished) == (b.last_sample, b.finished) and b.lag == 0.0


def test_on_a_slick_floor_the_reference_keeps_the_path_and_fits_the_envelope():
    """J-turn planned for a 0.7 floor: the governed feedforward stays within the utilisation of
    that floor's envelope (v^2/R included), the poses lie on the original path, and it arrives late."""
    tr = generate("j_turn")
    g = GovernedPlayer(tr, ENV, GovernorSettings(utilisation=0.9), 0.7)
    samples = play(g, len(tr) + 800, tr.dt)
    assert samples[-1].finished and samples[-1].lag > 0.05
    worst = 0.0
    path = tr.pose[:, :2]
    for s in samples[::10]:
        c, sn = np.cos(s.pose[2]), np.sin(s.pose[2])
        body = (c * s.acceleration[0] + sn * s.acceleration[1], -sn * s.acceleration[0] + c * s.acceleration[1])
        worst = max(worst, ENV.utilisation(body, s.acceleration[2], ENV.static_loads, 0.7))
        assert np.min(np.hypot(*(path - s.pose[:2]).T)) < 0.02      # on the path (2 cm vertex spacing)
    assert worst < 0.9 + 0.05     # the lambda_dot v term of the slow-down on top of the cap
    speeds = [np.hypot(*s.velocity[:2]) for s in samples]
    assert max(speeds) == pytest.approx(np.hypot(*tr.velocity[:, :2].T).max(), rel=1e-6)  # straight at full speed
    assert min(s.rate for s in samples if not s.finished) < 0.95


def test_a_drop_of_the_estimate_slows_down_within_the_emergency_share():
    tr = generate("eight_track_25")
    st = GovernorSettings()
    g = GovernedPlayer(tr, ENV, st, 1.0)
    n_turn = int(np.argmax(np.abs(tr.acceleration[:, 1]) > 5.0))
    rates = []
    for k in range(len(tr)):
        if k == n_turn:
            g.set_friction(0.7)
        rates.append(g.sample(k * tr.dt).rate)
    assert g.replans == 2
    a_max = ENV.capacities(ENV.static_loads, 0.7)[0]
    v = np.hypot(*tr.velocity[:, :2].T).max()
    slope = np.max(-np.diff(rates)) / tr.dt            # the fastest slow-down [1/s]
    assert slope * v <= st.emergency_share * a_max * 1.05
    assert min(rates) < 0.9
