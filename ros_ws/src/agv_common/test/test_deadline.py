"""The realtime load shedder (agv_common.deadline): which samples a chain behind the wall clock
skips, and that it never skips two in a row, nothing while it learns the delay (the realtime
lead-in), nor anything when it is off."""

import pytest

from agv_common.deadline import LateSampleShedder

TS = 0.0025
TS_NS = 2_500_000
OFFSET_NS = 7_123_456_789      # the unknown offset between the vehicle side's stamps and our clock


def feed(shedder, delays_ns, start=0):
    """Sample k stamped k * TS, arriving delays_ns[k] after its stamp (plus the clock offset)."""
    return [shedder.shed((start + k) * TS_NS, (start + k) * TS_NS + OFFSET_NS + d) for k, d in enumerate(delays_ns)]


def test_an_on_time_stream_with_jitter_sheds_nothing():
    shedder = LateSampleShedder(TS, 1.0)
    delays = [300_000 + (k * 7919) % 900_000 for k in range(2000)]    # 0.3 to 1.2 ms, under a period
    assert not any(feed(shedder, delays))
    assert shedder.shed_count == 0 and shedder.seen == 2000
    assert 0 < shedder.worst_late_ns < TS_NS


def test_after_a_stall_the_backlog_is_shed_but_never_two_samples_in_a_row():
    """A 20 ms stall: the eight samples that waited come at once, each a period less late than
    the one before; the chain then catches up."""
    shedder = LateSampleShedder(TS, 1.0, ignore_first=0)
    feed(shedder, [400_000] * 400)
    assert shedder.reference_ns == OFFSET_NS + 400_000
    stalled = [20_000_000 - i * TS_NS + 400_000 for i in range(8)]
    decisions = feed(shedder, stalled, start=400)
    # Late by 20, 17.5, ... 2.5 ms: more than a period for the first seven, the eighth on time.
    assert decisions == [True, False, True, False, True, False, True, False]
    assert shedder.shed_count == 4
    assert not any(feed(shedder, [400_000] * 10, start=408))


def overloaded_chain(shedder, samples=4000, cost_full=1.3, cost_shed=0.2, depth=4):
    """A chain that needs ``cost_full`` periods for a sample it computes and ``cost_shed`` for one
    it skips (the estimator still takes it), behind a reader that keeps the newest ``depth``
    samples (a realtime run's; older ones are overwritten unseen). Returns how late each sample
    the chain took was answered [periods] and how many were overwritten."""
    free_at, k, lateness, overwritten = 0.0, 0, [], 0
    while k < samples:
        oldest_kept = int(free_at // TS_NS) - depth + 1
        if k < oldest_kept:
            overwritten += oldest_kept - k
            k = oldest_kept
        arrival = max(k * TS_NS, free_at)
        skip = shedder.shed(k * TS_NS, int(arrival) + OFFSET_NS)
        free_at = arrival + (cost_shed if skip else cost_full) * TS_NS
        lateness.append((free_at - k * TS_NS) / TS_NS)
        k += 1
    return lateness, overwritten


def test_a_chain_slower_than_the_rate_sheds_what_it_cannot_carry_and_keeps_up():
    """1.3 periods a sample. Without shedding the reader overwrites what the chain cannot take (a
    quarter of the samples) and every answer comes about four periods late. Shedding a share f
    keeps up when (1 - f) 1.3 + f 0.2 <= 1, f >= 27 %: it sheds about that, nothing is
    overwritten, and the answers come within two periods."""
    lateness, overwritten = overloaded_chain(LateSampleShedder(TS, 0.0))
    assert overwritten > 900 and min(lateness[1000:]) > 3.5
    shedder = LateSampleShedder(TS, 1.0, ignore_first=0)
    lateness, overwritten = overloaded_chain(shedder)
    assert 0.27 <= shedder.shed_count / shedder.seen < 0.32, shedder.shed_count / shedder.seen
    assert max(lateness) < 2.5 and overwritten == 0
    assert shedder.relearnt == 0


def test_a_jump_of_the_clock_offset_is_learnt_after_eight_late_samples():
    """The vehicle side skipped 10 slots: every delay is 25 ms more from then on. Every other one
    of the next eight samples is shed, then the shedder takes the new delay and sheds none."""
    shedder = LateSampleShedder(TS, 1.0, ignore_first=0)
    feed(shedder, [400_000] * 400)
    after = feed(shedder, [25_400_000] * 400, start=400)
    assert after[:8] == [True, False] * 4 and not any(after[8:])
    assert shedder.relearnt == 1 and shedder.reference_ns == OFFSET_NS + 25_400_000


def test_the_lead_in_is_never_shed_and_does_not_set_the_reference():
    """A realtime start: eight samples stepped as their answers come (5.6 ms apart, not on the
    wall clock's grid: the vehicle side waits for each), then the wall clock, 35 ms behind the
    lead-in's stamps. The lead-in is not judged, and afterwards the on-time samples are on time."""
    shedder = LateSampleShedder(TS, 1.0, ignore_first=8)
    lead_in = [k * (5_600_000 - TS_NS) for k in range(8)]
    assert not any(feed(shedder, lead_in))
    on_clock = [35_000_000 + 300_000 + (k * 7919) % 600_000 for k in range(1000)]
    assert not any(feed(shedder, on_clock, start=8))
    assert 35_300_000 <= shedder.reference_ns - OFFSET_NS < 35_900_000 and shedder.relearnt == 0
    # Judged as wall-clock samples, the lead-in's would have been shed, and the vehicle side waits
    # for each of them.
    assert any(feed(LateSampleShedder(TS, 1.0, ignore_first=0), lead_in))


def test_off_sheds_nothing_and_bad_settings_are_refused():
    off = LateSampleShedder(TS, 0.0)
    assert not off.enabled
    assert not any(feed(off, [50_000_000] * 100))
    for bad in (dict(sample_time_s=0.0, budget_samples=1.0), dict(sample_time_s=TS, budget_samples=float("nan")),
                dict(sample_time_s=TS, budget_samples=1.0, ignore_first=-1),
                dict(sample_time_s=TS, budget_samples=1.0, max_in_a_row=0),
                dict(sample_time_s=TS, budget_samples=1.0, relearn_after=1)):
        with pytest.raises(ValueError):
            LateSampleShedder(**bad)
