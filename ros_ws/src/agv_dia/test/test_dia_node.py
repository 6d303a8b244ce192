"""dia_node over real DDS: matched reference/estimate pairs give wheel references and status with
the same stamp; NaN input gives the safe hold and a diagnostic; config matches the declared spec."""

import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.parameter import Parameter
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry

from agv_common import testing
from agv_common.testing import NodeHarness, check_config, typed
from agv_common import qos, topics
from agv_common.conversions import ns_to_stamp
from agv_dia.node import PARAMS, DiaNode
from agv_msgs.msg import DiaStatus, ReferenceState, WheelReferences

CONFIG = Path(__file__).resolve().parent.parent / "config" / "dia_node.yaml"


def test_config_keys_match_declared_parameters():
    check_config(CONFIG, PARAMS)


@pytest.fixture
def graph():
    h = NodeHarness(lambda ctx: DiaNode(context=ctx),
                    outputs={"wheel": (WheelReferences, topics.WHEEL_REFERENCES, qos.CONTROL),
                             "status": (DiaStatus, topics.DIA_STATUS, qos.CONTROL),
                             "diag": (DiagnosticArray, topics.DIAGNOSTICS, qos.DIAGNOSTICS)},
                    inputs={"ref": (ReferenceState, topics.REFERENCE, qos.CONTROL),
                            "est": (Odometry, topics.STATE_ESTIMATE, qos.CONTROL)})
    yield h.node, (h.pubs["ref"], h.pubs["est"]), h.got, h.ex
    h.close()


def send(ex, pubs, got, k, x, speed=5.0, accel=(1.0, 0.5, 0.0), answer=True):
    """The pair of sample k; spun until the DIA answered it (or, ``answer`` False, for 0.3 s)."""
    stamp = ns_to_stamp(k * 2_500_000)
    ref = ReferenceState()
    ref.header.stamp = stamp
    ref.pose, ref.velocity, ref.acceleration = [x, 0.0, 0.0], [speed, 0.0, 0.0], list(accel)
    ref.acceleration_preview = list(accel)
    est = typed(testing.odometry(k * 2_500_000, "world", "base_link", [x - 0.01, 0.0, 0.0], [speed, 0.0, 0.0]),
                Odometry)
    n = len(got["wheel"])
    pubs[1].publish(est)
    pubs[0].publish(ref)
    end = time.monotonic() + (3.0 if answer else 0.3)
    while time.monotonic() < end and (len(got["wheel"]) <= n or not answer):
        ex.spin_once(timeout_sec=0.01)


def test_pairs_produce_references_and_status_with_the_same_stamp(graph):
    node, pubs, got, ex = graph
    for k in range(20):
        send(ex, pubs, got, k, 5.0 * k * 0.0025)
    while len(got["status"]) < 20:
        ex.spin_once(timeout_sec=0.01)
    assert len(got["wheel"]) == 20
    for w, s in zip(got["wheel"], got["status"]):
        assert w.header.stamp == s.header.stamp
    w, s = got["wheel"][-1], got["status"][-1]
    assert np.all(np.isfinite(w.omega)) and w.slip_compensation
    v_wx = 5.0 * np.cos(np.asarray(w.delta))   # reference velocity along each wheel heading
    np.testing.assert_allclose(w.omega, v_wx * (1 + np.asarray(w.kappa)) / 0.26, rtol=1e-9)
    assert s.tracking_error[0] == pytest.approx(0.01, abs=1e-9)
    assert s.accel_command[0] > 1.0 and s.iterations >= 1 and s.solve_time_us > 0
    assert np.abs(s.model_error).max() < 0.05 and not s.safe_hold


def test_nan_reference_gives_safe_hold_and_diagnostic(graph):
    node, pubs, got, ex = graph
    for k in range(5):
        send(ex, pubs, got, k, 5.0 * k * 0.0025)
    last = got["wheel"][-1]
    send(ex, pubs, got, 5, float("nan"))
    end = time.monotonic() + 3
    while time.monotonic() < end and not any(
            st.level == DiagnosticStatus.ERROR for d in got["diag"] for st in d.status):
        ex.spin_once(timeout_sec=0.01)
    hold = got["wheel"][-1]
    assert np.all(np.isfinite(hold.omega)) and np.all(np.isfinite(hold.delta))
    np.testing.assert_allclose(hold.omega, np.asarray(last.omega) * 0.98)
    np.testing.assert_allclose(hold.kappa, 0.0)
    assert got["status"][-1].safe_hold
    assert any(st.level == DiagnosticStatus.ERROR and "safe hold" in st.message
               for d in got["diag"] for st in d.status)


def test_missing_estimate_gives_safe_hold_within_the_timeout(graph):
    """The estimator falls silent while the trajectory goes on (a reference every 10 ms for 0.4 s):
    the first reference without its estimate is answered with the safe hold within the 0.25 s
    input timeout (and 0.1 s of spin: the DIA's timer looks every 10 ms), the later ones in turn. The references of the stream's
    last 0.125 s, when nothing newer comes any more (the end of a run: the trajectory published
    its lookahead beyond the last estimate), are no fault and get no hold."""
    node, pubs, got, ex = graph
    for k in range(3):
        send(ex, pubs, got, k, 5.0 * k * 0.0025)

    def reference(k):
        ref = ReferenceState()
        ref.header.stamp = ns_to_stamp(k * 2_500_000)
        ref.pose, ref.velocity = [0.0125 * k, 0.0, 0.0], [5.0, 0.0, 0.0]
        return ref

    t0 = time.monotonic()
    sent, first_hold_after = {}, None
    k = 3
    while time.monotonic() - t0 < 0.4:           # no estimate comes any more ...
        pubs[0].publish(reference(k))           # ... while the references keep coming
        sent[k] = time.monotonic()
        k += 1
        end = time.monotonic() + 0.01
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.001)
        if first_hold_after is None and node.stale:       # the DIA answered one with the hold
            first_hold_after = time.monotonic() - t0
    t1 = time.monotonic()
    while time.monotonic() - t1 < 0.6:
        ex.spin_once(timeout_sec=0.005)
    assert first_hold_after is not None and 0.25 <= first_hold_after < 0.25 + 0.1, first_hold_after
    holds = got["wheel"][3:]
    assert holds[0].header.stamp == reference(3).header.stamp and not holds[0].slip_compensation
    assert all(np.all(np.isfinite(h.omega)) for h in holds) and node.stale == len(holds)
    held = {h.header.stamp.nanosec // 2_500_000 + h.header.stamp.sec * 400 for h in holds}
    last = max(sent.values())
    assert held == {k for k, at in sent.items() if last - at > 0.125}, (sorted(held), len(sent))


def test_a_bad_second_reference_does_not_replace_the_valid_one(graph):
    """A hostile or broken second sender on /agv/reference: its absurd message with the stamp of a
    valid reference that waits for its estimate is rejected; the sample is answered normally."""
    node, pubs, got, ex = graph
    for k in range(3):
        send(ex, pubs, got, k, 5.0 * k * 0.0025)

    def reference(accel):
        ref = ReferenceState()
        ref.header.stamp = ns_to_stamp(3 * 2_500_000)
        ref.pose, ref.velocity, ref.acceleration = [0.0375, 0.0, 0.0], [5.0, 0.0, 0.0], [accel, 0.0, 0.0]
        ref.acceleration_preview = [accel, 0.0, 0.0]
        return ref

    pubs[0].publish(reference(1.0))
    assert testing.spin_until(ex, lambda: node.sync.waiting("reference", 3 * 2_500_000) is not None, 3.0)
    pubs[0].publish(reference(1e30))
    assert testing.spin_until(ex, lambda: node.guard.implausible == 1, 3.0)
    pubs[1].publish(typed(testing.odometry(3 * 2_500_000, "world", "base_link", [0.0275, 0.0, 0.0],
                                           [5.0, 0.0, 0.0]), Odometry))
    assert testing.spin_until(ex, lambda: len(got["status"]) >= 4, 3.0)
    assert not got["status"][-1].safe_hold and node.holds == 0
    assert got["wheel"][-1].header.stamp == reference(1.0).header.stamp


def test_live_bandwidth_is_range_checked_and_changes_the_next_samples(graph):
    node, pubs, got, ex = graph

    def command(k):            # the p1 acceleration command the DIA published for sample k
        send(ex, pubs, got, k, 5.0 * k * 0.0025)
        assert testing.spin_until(ex, lambda: len(got["status"]) >= k + 1, 3.0)
        return got["status"][k].accel_command[0]

    before = [command(k) for k in range(3)][-1]
    refused = testing.set_parameter(ex, node, "bandwidth_translation", 1e9)
    assert not refused.successful and "range" in refused.reason.lower(), refused.reason
    assert node.live._pending is None                   # refused before anything was staged
    assert command(3) == pytest.approx(before, abs=1e-9)                          # nothing changed
    read_only = testing.set_parameter(ex, node, "vehicle_params_file", "other.yaml")
    assert not read_only.successful and "read" in read_only.reason.lower()
    accepted = testing.set_parameter(ex, node, "bandwidth_translation", 4.0)
    assert accepted.successful
    # The position error is 0.01 m in every sample: Kp goes from (2 pi 2)^2 to (2 pi 4)^2.
    gain = ((2 * np.pi * 4.0) ** 2 - (2 * np.pi * 2.0) ** 2) * 0.01
    assert command(4) - before == pytest.approx(gain, rel=1e-6)
    assert node.live.changes == 1 and node.p["bandwidth_translation"] == 4.0


def test_live_solver_settings_are_range_checked_and_bound_the_next_samples(graph):
    """max_iterations live: 0 refused with its range; 1 caps the iterations of every next sample
    (the default, 3, lets the first samples of a manoeuvre take more than one)."""
    node, pubs, got, ex = graph

    def iterations(k):
        send(ex, pubs, got, k, 5.0 * k * 0.0025)
        assert testing.spin_until(ex, lambda: len(got["status"]) >= k + 1, 3.0)
        return got["status"][k].iterations

    before = [iterations(k) for k in range(4)]
    assert max(before) > 1, before
    refused = testing.set_parameter(ex, node, "max_iterations", 0)
    assert not refused.successful and "range" in refused.reason.lower(), refused.reason
    assert testing.set_parameter(ex, node, "max_iterations", 1).successful
    assert node.dia.solver.settings.max_iterations == 3          # staged until the next sample
    after = [iterations(k) for k in range(4, 12)]
    assert max(after) == 1 and node.dia.solver.settings.max_iterations == 1, after
    assert node.diag.values["last_parameter_change"] == "max_iterations=1"


def test_one_friction_estimate_scales_the_tyre_model_the_load_clip_and_the_tracking_limits(graph):
    """The newest estimate stamped before the sample is used (the one of the same stamp may still
    be on its way); one value per wheel, its axle's, reaches the DIA's tyre model and load clip,
    the tracking controller's envelope and the servos (the wheel references); an estimate out of
    range is rejected."""
    from agv_msgs.msg import FrictionEstimate
    node = graph[0]

    def estimate(stamp_ns, front, rear):
        msg = FrictionEstimate()
        msg.header.stamp = ns_to_stamp(stamp_ns)
        msg.axle_mu_scale, msg.axle_mu_scale_std = [front, rear], [0.02, 0.02]
        msg.mu_scale, msg.mu_scale_std, msg.excited = min(front, rear), 0.02, True
        node.on_friction(msg)

    estimate(0, 0.9, 0.9)
    estimate(2_500_000, 1.0, 0.7)
    node.apply_friction(2_500_000)
    assert node.dia.friction.tolist() == pytest.approx([0.9] * 4)
    assert np.asarray(node.tracking.friction_scale).tolist() == pytest.approx([0.9] * 4)
    node.apply_friction(5_000_000)
    assert node.dia.friction.tolist() == pytest.approx([1.0, 1.0, 0.7, 0.7]) and node.friction_scale == (1.0, 0.7)
    assert np.asarray(node.tracking.friction_scale).tolist() == pytest.approx([1.0, 1.0, 0.7, 0.7])
    before = node.guard.implausible
    estimate(7_500_000, float("nan"), 1.0)
    estimate(7_500_000, 1.0, 5.0)
    assert node.guard.implausible == before + 2 and not node.friction_estimates


def test_a_realtime_sample_that_came_late_is_shed_and_the_next_is_answered(monkeypatch):
    """shed_late_samples = 1 (what a realtime run sets): the DIA's clock says when each pair was
    complete. Samples 0-9 come 0.4 ms after their stamp, sample 10 comes 20 ms late (the chain was
    stalled): it gets no wheel references, and sample 11, although as late, is answered (never two
    in a row); 12 on time is answered. The diagnostics count the shed sample."""
    arrival = {"ns": 0}
    h = NodeHarness(lambda ctx: DiaNode(context=ctx, parameter_overrides=[
                        Parameter("shed_late_samples", value=1.0), Parameter("shed_after_samples", value=0)]),
                    outputs={"wheel": (WheelReferences, topics.WHEEL_REFERENCES, qos.CONTROL),
                             "diag": (DiagnosticArray, topics.DIAGNOSTICS, qos.DIAGNOSTICS)},
                    inputs={"ref": (ReferenceState, topics.REFERENCE, qos.CONTROL),
                            "est": (Odometry, topics.STATE_ESTIMATE, qos.CONTROL)})
    try:
        # Only the shedder's reading of the clock is replaced (the node's other timing is real).
        monkeypatch.setattr(h.node.shedder, "shed", _with_clock(h.node.shedder.shed, arrival))
        pubs, got, ex = (h.pubs["ref"], h.pubs["est"]), h.got, h.ex
        late_by = {10: 20_000_000, 11: 17_500_000}
        answered = []
        for k in range(13):
            arrival["ns"] = 1_000_000_000 + k * 2_500_000 + 400_000 + late_by.get(k, 0)
            n = len(got["wheel"])
            send(ex, pubs, got, k, 5.0 * k * 0.0025, answer=k != 10)
            answered.append(len(got["wheel"]) > n)
        assert answered == [True] * 10 + [False, True, True]
        assert h.node.shedder.shed_count == 1
        assert [w.header.stamp.nanosec for w in got["wheel"]][-2:] == [11 * 2_500_000, 12 * 2_500_000]
        end = time.monotonic() + 2.0
        while time.monotonic() < end and not any(
                kv.key == "shed" and kv.value == "1" for d in got["diag"] for st in d.status for kv in st.values):
            ex.spin_once(timeout_sec=0.05)
        assert any(kv.key == "shed" and kv.value == "1" for d in got["diag"] for st in d.status for kv in st.values)
    finally:
        h.close()


def _with_clock(shed, arrival):
    return lambda stamp_ns, _now_ns: shed(stamp_ns, arrival["ns"])


def _reset(h):
    """/agv/dia/reset called over DDS: (success, message)."""
    from std_srvs.srv import Trigger
    client = h.probe.create_client(Trigger, topics.RESET_DEVIATION_STOP)
    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(Trigger.Request())
    assert testing.spin_until(h.ex, future.done, 5.0)
    return future.result().success, future.result().message


def test_a_deviation_beyond_the_limit_latches_the_stop_until_a_reset_at_rest():
    """Position limit 0.1 m, persistence one sample. The estimate 0.01 m behind: allocating. Then
    0.3 m behind: that sample is answered with stop references (the servos' MODE_HOLD), said at
    ERROR with the cause and the time. Back on the reference it stays stopped; a reset while the
    estimate moves, or while the vehicle is 0.3 m off, is refused; at rest and on the reference it
    is released, and the next sample is allocated again."""
    h = NodeHarness(lambda ctx: DiaNode(context=ctx, parameter_overrides=[
                        Parameter("deviation_stop_position", value=0.1),
                        Parameter("deviation_stop_persistence", value=0.0)]),
                    outputs={"wheel": (WheelReferences, topics.WHEEL_REFERENCES, qos.CONTROL),
                             "status": (DiaStatus, topics.DIA_STATUS, qos.CONTROL),
                             "diag": (DiagnosticArray, topics.DIAGNOSTICS, qos.DIAGNOSTICS)},
                    inputs={"ref": (ReferenceState, topics.REFERENCE, qos.CONTROL),
                            "est": (Odometry, topics.STATE_ESTIMATE, qos.CONTROL)})
    try:
        pubs, got, ex = (h.pubs["ref"], h.pubs["est"]), h.got, h.ex

        def sample(k, behind, speed=5.0):
            stamp = k * 2_500_000
            ref = ReferenceState()
            ref.header.stamp = ns_to_stamp(stamp)
            x = 5.0 * k * 0.0025
            ref.pose, ref.velocity, ref.acceleration = [x, 0.0, 0.0], [speed, 0.0, 0.0], [0.0, 0.0, 0.0]
            ref.acceleration_preview = [0.0, 0.0, 0.0]
            est = typed(testing.odometry(stamp, "world", "base_link", [x - behind, 0.0, 0.0], [speed, 0.0, 0.0]),
                        Odometry)
            pubs[1].publish(est)
            pubs[0].publish(ref)

            def answer(key):
                return [m for m in got[key] if m.header.stamp.nanosec == stamp]
            assert testing.spin_until(ex, lambda: answer("wheel") and answer("status"), 3.0)
            return answer("wheel")[-1], answer("status")[-1]

        for k in range(5):
            wheel, status = sample(k, 0.01)
            assert not wheel.stop and not status.stop_latched
        wheel, status = sample(5, 0.3)
        assert wheel.stop and status.stop_latched and not status.safe_hold
        assert status.tracking_error[0] == pytest.approx(0.3, abs=1e-9)
        assert np.all(np.isfinite(wheel.omega)) and np.allclose(wheel.kappa, 0.0)

        def said():
            return [st for d in got["diag"] for st in d.status
                    if st.level == DiagnosticStatus.ERROR and "deviation stop latched" in st.message]
        assert testing.spin_until(ex, lambda: bool(said()), 3.0)
        values = {kv.key: kv.value for kv in said()[-1].values}
        assert "position 0.300 m" in values["latched"] and float(values["latched_at"]) == pytest.approx(0.0125)
        wheel, status = sample(6, 0.0)                       # on the reference again: still stopped
        assert wheel.stop and status.stop_latched and h.node.holds == 0
        # A reference whose estimate never comes (while the next one does, 0.15 s later: the
        # stream goes on): answered with the stop, not with a safe hold that the servos would send
        # as MODE_RUN.
        for k in (7, 8):
            ref = ReferenceState()
            ref.header.stamp = ns_to_stamp(k * 2_500_000)
            ref.pose, ref.velocity = [5.0 * k * 0.0025, 0.0, 0.0], [5.0, 0.0, 0.0]
            pubs[0].publish(ref)
            if k == 7:
                testing.spin_until(ex, lambda: False, 0.15)
        assert testing.spin_until(ex, lambda: any(w.header.stamp.nanosec == 7 * 2_500_000 for w in got["wheel"]), 3.0)
        stale = [w for w in got["wheel"] if w.header.stamp.nanosec == 7 * 2_500_000][-1]
        assert stale.stop and h.node.holds == 0 and h.node.stale == 1
        done, why = _reset(h)
        assert not done and "not at rest" in why
        wheel, _ = sample(9, 0.3, speed=0.0)
        done, why = _reset(h)
        assert not done and "still position 0.300 m" in why
        wheel, _ = sample(10, 0.0, speed=0.0)
        assert wheel.stop
        done, why = _reset(h)
        assert done and "released" in why
        wheel, status = sample(11, 0.0, speed=0.0)
        assert not wheel.stop and not status.stop_latched and h.node.deviation.latches == 1
    finally:
        h.close()
