"""The command latency recorder of the simulator and the bridge."""

import numpy as np
import pytest

from agv_common.latency import LatencyRecorder


def test_percentiles_and_max_of_known_latencies():
    rec = LatencyRecorder(keep=1000)
    values = np.linspace(0.0005, 0.0025, 101)          # 0.5 .. 2.5 ms
    for v in values:
        rec.add(float(v))
    p50, p99 = rec.percentiles_us(50, 99)
    assert p50 == 1500 and p99 == round(1e6 * np.percentile(values, 99))
    assert rec.summary() == dict(command_latency_p50_us=1500, command_latency_p99_us=p99, command_latency_max_us=2500)


def test_nothing_yet_reads_minus_one_and_the_max_outlives_the_window():
    rec = LatencyRecorder(keep=3)
    assert rec.summary() == dict(command_latency_p50_us=-1, command_latency_p99_us=-1, command_latency_max_us=-1)
    for v in (0.030, 0.001, 0.001, 0.001):                # the 30 ms outlier has left the window
        rec.add(v)
    assert rec.percentiles_us(99) == (1000,)
    assert rec.summary()["command_latency_max_us"] == 30000 and rec.count == 4


def test_an_answer_after_the_next_sample_counts_with_its_whole_latency():
    rec = LatencyRecorder(window=4)
    rec.sent(0, 10.0000)
    rec.sent(2_500_000, 10.0025)              # the next sample went out before the first's answer
    assert rec.answered(0, 10.0031)           # 3.1 ms: counted (it was dropped before)
    assert rec.answered(2_500_000, 10.0034)
    assert not rec.answered(2_500_000, 10.0040)        # answered twice: once
    rec.sent(5_000_000, 10.0050)
    rec.sent(5_000_000, 10.0060)              # offered again: latency from its first offer
    assert rec.answered(5_000_000, 10.0070)
    np.testing.assert_allclose(list(rec.values), [0.0031, 0.0009, 0.0020], atol=1e-9)
    for k in range(10):                       # only the newest ``window`` samples wait
        rec.sent(10_000_000 + k, 11.0 + k)
    assert not rec.answered(10_000_000, 20.0) and rec.answered(10_000_009, 20.5)
    assert rec.largest == pytest.approx(0.5)


def test_the_timeline_keeps_the_first_time_of_each_sample_and_grows():
    from agv_common.latency import SampleTimeline
    tl = SampleTimeline(0.0025)
    tl.sent(0, 10.0)
    tl.sent(0, 10.5)                                  # offered again: the first time stays
    tl.answered(0, 10.001)
    tl.answered(0, 10.9)                              # answered twice: the first counts
    tl.sent(9000, 32.5)                               # beyond the first allocation: grown
    tl.mark_late(9000)
    tl.answered(-1, 1.0)                              # no sample -1: ignored
    assert tl.count == 9001
    assert tl.sent_s[0] == 10.0 and tl.answered_s[0] == 10.001
    assert tl.late[9000] and not tl.late[:9000].any()
    assert np.isnan(tl.sent_s[1:9000]).all()


def test_the_timeline_drops_beyond_its_bound_and_saves_what_it_kept(tmp_path):
    from agv_common.latency import SampleTimeline, load_timeline
    tl = SampleTimeline(0.001, max_samples=10)
    for k in range(12):
        tl.sent(k, 5.0 + 0.001 * k)
        tl.answered(k, 5.0005 + 0.001 * k)
    tl.mark_late(4)
    assert tl.count == 10 and tl.dropped == 4        # samples 10 and 11, sent and answered
    tl.save(tmp_path / "t.npz")
    back = load_timeline(tmp_path / "t.npz")
    assert back["sample_time"] == 0.001 and int(back["dropped"]) == 4
    np.testing.assert_allclose(back["latency_s"], 0.0005, atol=1e-12)
    np.testing.assert_allclose(back["wall_s"], 0.001 * np.arange(10), atol=1e-12)
    assert back["late"].tolist() == [k == 4 for k in range(10)]


def test_the_timeline_is_saved_once_and_a_failed_write_is_said_not_raised(tmp_path):
    from agv_common.latency import SampleTimeline

    class Log:
        def __init__(self):
            self.lines = []

        def info(self, text):
            self.lines.append(("info", text))

        def error(self, text):
            self.lines.append(("error", text))

    tl, log = SampleTimeline(0.0025), Log()
    tl.sent(0, 1.0)
    tl.save_once(tmp_path / "no_such_dir" / "t.npz", log)
    assert log.lines[0][0] == "error" and "could not write the timing log" in log.lines[0][1]
    tl.save_once(tmp_path / "t.npz", log)          # once: the end of the run or the node stopping
    assert len(log.lines) == 1 and not (tmp_path / "t.npz").exists()
    other = SampleTimeline(0.0025)
    other.save_once(tmp_path / "t.npz", log)
    assert log.lines[1][0] == "info" and (tmp_path / "t.npz").exists()


def test_the_latency_splits_at_the_publishing_into_the_vehicle_and_the_chain(tmp_path):
    """The bridge marks when a sample's messages went out: SYNC to that is the drives' answers,
    the rest the control chain's. A timeline without the mark (the simulator's, an older file) puts
    all of it on the chain."""
    from agv_common.latency import SampleTimeline, load_timeline
    tl = SampleTimeline(0.0025)
    for k in range(4):
        tl.sent(k, 1.0 + 0.0025 * k)
        tl.published(k, 1.0006 + 0.0025 * k)
        tl.published(k, 1.0019 + 0.0025 * k)        # published again (lockstep's repeat): the first counts
        if k != 2:
            tl.answered(k, 1.0014 + 0.0025 * k)
    tl.save(tmp_path / "bridge.npz")
    back = load_timeline(tmp_path / "bridge.npz")
    np.testing.assert_allclose(back["vehicle_s"], 0.0006, atol=1e-12)
    np.testing.assert_allclose(back["chain_s"][[0, 1, 3]], 0.0008, atol=1e-12)
    assert np.isnan(back["chain_s"][2])
    np.testing.assert_allclose(back["vehicle_s"] + back["chain_s"], back["latency_s"], atol=1e-12)

    sim = SampleTimeline(0.0025)
    sim.sent(0, 2.0)
    sim.answered(0, 2.0009)
    sim.save(tmp_path / "sim.npz")
    back = load_timeline(tmp_path / "sim.npz")
    assert back["vehicle_s"][0] == 0.0 and abs(back["chain_s"][0] - 0.0009) < 1e-12
