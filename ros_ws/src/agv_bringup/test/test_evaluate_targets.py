"""The evaluation's target bookkeeping: a row says whether its target is met, and a target met in
the previous results but missed now is a regression (scripts/agv evaluate exits 1 on it)."""

from agv_bringup.evaluate import Target, regressions


def test_rows_say_met_or_not_and_report_only_rows_say_nothing():
    assert Target("J-turn error", "0.035 m", "< 0.20 m", True).row() == "| J-turn error | 0.035 m | < 0.20 m (met) |"
    assert "(**not met**)" in Target("beta", "2.3 deg", "< 1 deg", False).row()
    assert Target("solve time", "57 us", "report only", None).row().endswith("report only |")


def test_a_target_met_before_and_missed_now_is_a_regression():
    now = [Target("a", "", "", False), Target("b", "", "", False), Target("c", "", "", True),
           Target("d", "", "", None)]
    previous = {"a": True, "b": False, "c": False, "d": True}
    assert regressions(now, previous) == ["a"]
    assert regressions(now, {}) == []
