"""QuickLogger: the stack's nodes say their lines through rcutils with the caller taken from the
calling frame (rclpy's own lookup cost 330-440 us a line here), the same name, severity, function,
file and line as rclpy's logger would give; rclpy's filters (kept by QuickLogger itself) key by the
real call site."""

import inspect

import pytest


@pytest.fixture
def said(monkeypatch):
    """(a QuickLoggingNode's logger, the lines that reached rcutils by either path)."""
    import rclpy
    from rclpy.impl import rcutils_logger
    from rclpy.logging import LoggingSeverity

    from agv_common import quick_log
    lines = []

    def record(severity, name, message, function, file_path, line):
        lines.append((int(severity), name, message, function, file_path, line))
    monkeypatch.setattr(quick_log, "rcutils_log", record)
    monkeypatch.setattr(rcutils_logger._rclpy, "rclpy_logging_rcutils_log", record)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = quick_log.QuickLoggingNode("quick_log_probe", context=ctx)
        node.get_logger().set_level(LoggingSeverity.INFO)     # rcutils keeps a level by name, across tests
        yield node, lines
        node.get_logger().set_level(LoggingSeverity.INFO)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def line_before() -> int:
    """The line before the caller's."""
    return inspect.currentframe().f_back.f_lineno - 1


def test_a_line_reaches_rcutils_with_its_callers_place(said):
    from rclpy.logging import LoggingSeverity
    node, lines = said
    log = node.get_logger()
    assert node.get_logger() is log                    # one wrapper per node
    log.warn("no answer from drive_1L")
    warned = line_before()
    log.error("latched")
    errored = line_before()
    function = "test_a_line_reaches_rcutils_with_its_callers_place"
    assert lines == [(int(LoggingSeverity.WARN), "quick_log_probe", "no answer from drive_1L", function, __file__, warned),
                     (int(LoggingSeverity.ERROR), "quick_log_probe", "latched", function, __file__, errored)]
    node._logger.info("from rclpy's logger")           # rclpy's own lookup gives the same place
    assert lines[-1][3:] == (function, __file__, line_before())


def test_below_the_loggers_level_nothing_is_said(said):
    from rclpy.logging import LoggingSeverity
    node, lines = said
    log = node.get_logger()
    log.set_level(LoggingSeverity.WARN)               # the wrapped logger's own methods pass through
    assert log.info("quiet") is False and log.debug("quieter") is False
    assert log.warning("heard") is True and log.fatal("heard too") is True
    assert [m for _, _, m, *_ in lines] == ["heard", "heard too"]


def test_rclpys_filters_key_by_the_real_call_site(said):
    node, lines = said
    log = node.get_logger()
    for _ in range(5):
        log.info("once here", once=True)
    for _ in range(5):
        log.warn("skip the first here", skip_first=True)  # other filters at another place: no clash
    assert [m for _, _, m, *_ in lines] == ["once here"] + ["skip the first here"] * 4
    assert {f for _, _, _, f, *_ in lines} == {"test_rclpys_filters_key_by_the_real_call_site"}


def test_a_throttled_line_is_said_once_a_period_per_call_site_without_rclpys_lookup(said, monkeypatch):
    """A throttled line in a per-sample path (a safe hold, a gated magnet fix): the first call is
    said, then one per period on the steady clock, each call site on its own; rclpy's caller
    lookup (0.3-0.4 ms a call) is never run, also not for the calls the throttle drops."""
    from rclpy.impl import rcutils_logger

    from agv_common import quick_log
    node, lines = said
    log = node.get_logger()

    def no_lookup(*_):
        raise AssertionError("rclpy's caller lookup ran")
    monkeypatch.setattr(rcutils_logger, "_find_caller", no_lookup)
    clock = [10**12]
    monkeypatch.setattr(quick_log, "now_ns", lambda: clock[0])
    said_at = []
    for sample in range(1200):                        # 3 s of samples at 400 Hz
        clock[0] = 10**12 + sample * 2_500_000
        if log.error(f"safe hold at sample {sample}", throttle_duration_sec=1.0):
            said_at.append(sample)
        log.warn("gated", throttle_duration_sec=0.5)   # another call site: a throttle of its own
    assert said_at == [0, 400, 800]
    assert [m for _, _, m, *_ in lines if m.startswith("safe hold")] == [
        "safe hold at sample 0", "safe hold at sample 400", "safe hold at sample 800"]
    assert sum(m == "gated" for _, _, m, *_ in lines) == 6
    function = "test_a_throttled_line_is_said_once_a_period_per_call_site_without_rclpys_lookup"
    assert {(f, path) for _, _, _, f, path, _ in lines} == {(function, __file__)}


def test_filters_combine_as_rclpys_do(said, monkeypatch):
    """Throttle then skip_first, as rclpy orders them: the first call opens the throttle's period
    and is skipped; once cannot be combined (TypeError, as in rclpy); a filter below the logger's
    level is not evaluated."""
    from rclpy.logging import LoggingSeverity

    from agv_common import quick_log
    node, lines = said
    log = node.get_logger()
    clock = [0]
    monkeypatch.setattr(quick_log, "now_ns", lambda: clock[0])
    said_at = []
    for t in range(6):                                # 0.4 s apart, a 1 s throttle
        clock[0] = t * 400_000_000
        if log.info("both", throttle_duration_sec=1.0, skip_first=True):
            said_at.append(t)
    assert said_at == [3]                             # t = 0 opened the period and was skipped
    with pytest.raises(TypeError):
        log.info("bad", once=True, skip_first=True)
    log.set_level(LoggingSeverity.WARN)
    assert log.info("below the level", once=True) is False
    log.set_level(LoggingSeverity.INFO)
    for _ in range(3):
        log.info("now once", once=True)
    assert [m for _, _, m, *_ in lines] == ["both", "now once"]


def test_a_child_logger_is_quick_too(said):
    from agv_common.quick_log import QuickLogger
    node, lines = said
    child = node.get_logger().get_child("cycle")
    assert isinstance(child, QuickLogger)
    child.info("from the child")
    assert lines[-1][1] == "quick_log_probe.cycle" and lines[-1][2] == "from the child"


def test_every_node_class_of_the_workspace_logs_quickly():
    """Every node class in the workspace's packages derives from QuickLoggingNode, a new one too
    (the runner's monitor and the tools make plain nodes with rclpy.create_node: not on the loop)."""
    import pathlib
    import re
    src = pathlib.Path(__file__).resolve().parents[2]
    bases = {}
    for path in src.glob("*/*/*.py"):
        for name, base in re.findall(r"^class (\w+)\(((?:rclpy\.node\.)?\w*Node)\):", path.read_text(), re.M):
            bases[f"{path.parent.name}.{name}"] = base
    assert {"agv_dia.DiaNode", "agv_hw_bridge.HwBridgeNode", "agv_bringup.RecorderNode"} <= set(bases), bases
    plain = {name: base for name, base in bases.items() if base != "QuickLoggingNode" and name != "agv_common.QuickLoggingNode"}
    assert not plain, plain
