"""Lockstep pacing by the recorder (agv_common.pacing): the simulator holds a sample while the
recorder is more than its window behind, never without a recorder, and not forever."""

import pytest

from agv_common.pacing import RecorderPacer

MS = 1_000_000


def test_without_a_report_nothing_waits():
    pacer = RecorderPacer(0.5)
    assert not pacer.hold(100_000 * MS, now=0.0) and pacer.waits == 0


def test_a_sample_further_ahead_than_the_window_waits_for_the_next_report():
    pacer = RecorderPacer(0.5)
    pacer.report(1000 * MS)
    assert not pacer.hold(1500 * MS, now=0.0)            # exactly the window: goes out
    assert pacer.hold(1502 * MS, now=0.0)                # one 400 Hz sample further: held
    assert pacer.hold(1502 * MS, now=0.05)               # the same wait, counted once
    pacer.report(990 * MS)                               # an old report changes nothing
    assert pacer.hold(1502 * MS, now=0.06)
    pacer.report(1100 * MS)
    assert not pacer.hold(1502 * MS, now=0.08)
    assert pacer.waits == 1 and pacer.waited_s == pytest.approx(0.08)


def test_a_recorder_that_stops_reporting_is_given_up_once():
    pacer = RecorderPacer(0.5, give_up_s=2.0)
    pacer.report(0)
    assert pacer.hold(600 * MS, now=10.0)
    assert pacer.hold(600 * MS, now=11.9)
    assert not pacer.hold(600 * MS, now=12.1) and pacer.gave_up
    assert not pacer.hold(60_000 * MS, now=12.2)          # not waited for again
    assert pacer.waits == 1 and pacer.waited_s == pytest.approx(2.1)


def test_a_window_of_zero_never_waits_and_bad_settings_are_refused():
    pacer = RecorderPacer(0.0)
    pacer.report(0)
    assert not pacer.hold(10**12, now=0.0)
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            RecorderPacer(bad)
    with pytest.raises(ValueError):
        RecorderPacer(0.5, give_up_s=0.0)
