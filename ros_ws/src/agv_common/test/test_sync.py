"""Stamp synchroniser: pairs by stamp, drops stale and unmatched messages, counts every drop."""

import pytest

from agv_common.sync import StampSynchronizer


def make():
    out = []
    sync = StampSynchronizer(("ref", "est"), lambda stamp, msgs: out.append((stamp, msgs)),
                             queue_size=5, max_age_ns=100)
    return sync, out


def test_pairs_equal_stamps_in_any_order():
    sync, out = make()
    assert not sync.add("ref", 10, "r10")
    assert sync.add("est", 10, "e10")
    assert not sync.add("est", 20, "e20")
    assert sync.add("ref", 20, "r20")
    assert out == [(10, {"ref": "r10", "est": "e10"}), (20, {"ref": "r20", "est": "e20"})]
    assert sync.matched == 2 and sync.total_dropped() == 0


def test_stale_messages_are_dropped_and_counted():
    sync, out = make()
    sync.add("ref", 10, "r")
    sync.add("est", 10, "e")
    assert not sync.add("est", 5, "late")   # older than the last matched stamp
    assert not sync.add("ref", 10, "again")  # same as the last matched stamp
    assert sync.drops["est"].stale == 1 and sync.drops["ref"].stale == 1
    assert len(out) == 1


def test_unmatched_older_messages_dropped_when_a_newer_set_completes():
    sync, out = make()
    sync.add("ref", 10, "r10")   # its partner never comes
    sync.add("ref", 20, "r20")
    sync.add("est", 20, "e20")
    assert [s for s, _ in out] == [20]
    assert sync.drops["ref"].unmatched == 1
    assert sync.pending() == {"ref": 0, "est": 0}


def test_expiry_and_queue_overflow():
    sync, _ = make()
    sync.add("ref", 0, "old")
    sync.add("ref", 150, "new")  # 150 - 0 > max_age 100: the old one expires
    assert sync.drops["ref"].unmatched == 1
    for s in range(200, 260, 10):  # six more, queue holds five
        sync.add("est", s, "e")
    assert sync.pending()["est"] == 5
    assert sync.drops["est"].unmatched >= 1
    assert "matched 0" in sync.summary()


def test_duplicate_stamp_replaces_and_counts():
    sync, out = make()
    sync.add("ref", 10, "first")
    sync.add("ref", 10, "second")
    sync.add("est", 10, "e")
    assert out[0][1]["ref"] == "second"
    assert sync.drops["ref"].duplicate == 1


def test_bad_configuration_and_unknown_input():
    with pytest.raises(ValueError):
        StampSynchronizer(("a", "a"), lambda *_: None)
    sync, _ = make()
    with pytest.raises(KeyError, match="unknown synchroniser input"):
        sync.add("imu", 1, None)


def test_skip_makes_a_stamp_and_older_ones_stale_and_take_removes_a_waiting_message():
    """A node that answers a stamp without its full set (a safe hold) skips it: a late partner for
    it, or for anything older, must not produce a second answer."""
    got = []
    sync = StampSynchronizer(("joints", "references"), lambda stamp, msgs: got.append(stamp))
    sync.add("joints", 10, "j10")
    sync.add("joints", 20, "j20")
    assert sync.take("joints", 10) == "j10" and sync.take("joints", 10) is None
    sync.skip(10)
    assert not sync.add("references", 10, "r10") and sync.drops["references"].stale == 1
    sync.skip(5)                                   # never moves back
    assert sync.last_matched_ns == 10
    assert sync.add("references", 20, "r20") and got == [20]
    sync.add("joints", 30, "j30")
    sync.skip(30)
    assert sync.pending() == {"joints": 0, "references": 0} and sync.drops["joints"].unmatched == 1
