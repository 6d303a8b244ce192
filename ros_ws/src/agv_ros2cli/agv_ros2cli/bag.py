"""`ros2 bag info|play|record` on rosbags and the project's recorder.

play: the bag's messages, as recorded (raw CDR, no decoding), published in the order of their log
times and paced by them: message k goes out ``(t_k - t_first) / rate`` after the start. The bags of
this stack log every message at its header stamp, so playback reproduces the recorded sample
timing, and ``--clock`` publishes /clock at the playback time (the recorded stamps), as
``ros2 bag play --clock`` does. The schedule (:class:`PlaybackClock`) and the selection of
messages (:func:`select`) are plain Python; only :func:`play` needs rclpy.

record: the project's recorder_node (agv_bringup), so a bag recorded here has the format and the
per-topic gap report of every other bag of the stack.
"""

from __future__ import annotations

import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

CLOCK_TOPIC = "/clock"
ACK_TIMEOUT_S = 5.0     # play: how long the readers get to acknowledge the last messages


class BagCommandError(ValueError):
    """A request that cannot be played or recorded (said to the user, exit code 1)."""


@dataclass(frozen=True)
class PlayOptions:
    rate: float = 1.0
    topics: tuple = ()                    # empty: every topic of the bag
    exclude: str = ""                     # regular expression of topics not to play
    loop: bool = False
    clock_hz: float = 0.0                 # > 0: publish /clock at this rate (playback time)
    delay_s: float = 0.0                  # wait this long after the publishers exist
    start_offset_s: float = 0.0           # skip this much of the bag's beginning
    duration_s: float = 0.0               # > 0: play at most this much bag time
    wait_for_subscribers_s: float = 0.0   # > 0: first wait (at most this long) until every topic is matched

    def __post_init__(self):
        if not self.rate > 0.0:
            raise BagCommandError(f"--rate must be > 0 (got {self.rate})")
        if self.clock_hz < 0.0 or self.delay_s < 0.0 or self.start_offset_s < 0.0 or self.duration_s < 0.0:
            raise BagCommandError("--clock, --delay, --start-offset and --playback-duration must be >= 0")


@dataclass
class Selection:
    connections: list
    start_ns: int                  # bag time playback starts at
    end_ns: int | None             # bag time it stops after (None: the end of the bag)
    topics: dict = field(default_factory=dict)    # {topic: msgtype}


def select(reader, opts: PlayOptions) -> Selection:
    """The connections to play and the bag-time window (``reader`` an open rosbags Reader). A
    topic asked for that the bag does not have is an error; with ``--clock`` the bag's own
    /clock is not played (the player's clock replaces it)."""
    by_topic = {c.topic: c for c in reader.connections}
    if opts.topics:
        unknown = sorted(set(opts.topics) - set(by_topic))
        if unknown:
            raise BagCommandError(f"topics not in the bag: {', '.join(unknown)} (it has: {', '.join(sorted(by_topic))})")
        conns = [by_topic[t] for t in opts.topics]
    else:
        conns = list(reader.connections)
    if opts.exclude:
        pattern = re.compile(opts.exclude)
        conns = [c for c in conns if not pattern.search(c.topic)]
    if opts.clock_hz > 0.0:
        conns = [c for c in conns if c.topic != CLOCK_TOPIC]
    if not conns:
        raise BagCommandError("nothing to play: no topic of the bag is selected")
    start = reader.start_time + int(round(opts.start_offset_s * 1e9))
    end = start + int(round(opts.duration_s * 1e9)) if opts.duration_s > 0.0 else None
    return Selection(conns, start, end, {c.topic: c.msgtype for c in conns})


class PlaybackClock:
    """Bag time against wall time at a rate: ``due(t_ns)`` is the wall time (monotonic seconds)
    a message logged at ``t_ns`` goes out; ``now_ns()`` the playback time now."""

    def __init__(self, start_ns: int, rate: float, wall0: float):
        self.start_ns, self.rate, self.wall0 = start_ns, rate, wall0

    def due(self, t_ns: int) -> float:
        return self.wall0 + (t_ns - self.start_ns) * 1e-9 / self.rate

    def now_ns(self, wall: float) -> int:
        return self.start_ns + int(round((wall - self.wall0) * self.rate * 1e9))


def play(bag: str, opts: PlayOptions, log=print) -> int:
    """Play ``bag`` into the graph (blocks until the end, or until Ctrl-C with ``--loop``)."""
    import rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rosbags.rosbag2 import Reader

    from .messages import type_class

    # Reliable keep-last: matches reliable and best-effort readers; deep enough for a fast rate.
    profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
    try:
        reader = Reader(Path(bag))
        reader.open()
    except Exception as exc:            # rosbags' own error types for a missing or damaged bag
        raise BagCommandError(f"cannot read bag {bag}: {exc}") from None
    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node(f"rosbag2_player_{int(time.time() * 1000) % 100000}")
    try:
        sel = select(reader, opts)
        pubs = {t: node.create_publisher(type_class(m), t, profile) for t, m in sel.topics.items()}
        clock_pub = None
        if opts.clock_hz > 0.0:
            from rosgraph_msgs.msg import Clock
            clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, QoSProfile(depth=20))
        if opts.wait_for_subscribers_s > 0.0:
            _wait_for_subscribers(pubs, opts.wait_for_subscribers_s, log)
        if opts.delay_s > 0.0:
            time.sleep(opts.delay_s)
        total = 0
        while True:
            total += _play_once(reader, sel, opts, pubs, clock_pub)
            if not opts.loop:
                break
        _wait_until_delivered(pubs, ACK_TIMEOUT_S, log)
        log(f"played {total} messages on {len(pubs)} topics")
        return 0
    finally:
        reader.close()
        node.destroy_node()
        rclpy.try_shutdown()


def _wait_until_delivered(pubs: dict, timeout_s: float, log) -> None:
    """Every reliable reader has acknowledged what was played, before the publishers go: a player
    that left at once after its last message lost it now and then (a replayed estimate was one short
    in a fresh-clone suite: 799 of 800, the last sample's)."""
    from rclpy.duration import Duration
    late = [t for t, p in pubs.items() if not p.wait_for_all_acked(Duration(seconds=timeout_s))]
    if late:
        log(f"warning: not acknowledged within {timeout_s:.1f} s on {', '.join(late)}: those readers may miss "
            "the last messages")


def _wait_for_subscribers(pubs: dict, timeout_s: float, log) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        waiting = [t for t, p in pubs.items() if p.get_subscription_count() == 0]
        if not waiting:
            return
        time.sleep(0.05)
    log(f"warning: no subscriber after {timeout_s:.1f} s on {', '.join(waiting)}: playing anyway")


def _play_once(reader, sel: Selection, opts: PlayOptions, pubs: dict, clock_pub) -> int:
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock

    clock = PlaybackClock(sel.start_ns, opts.rate, time.monotonic())
    clock_period = 1.0 / opts.clock_hz if clock_pub is not None else None
    next_clock = clock.wall0
    sent = 0

    def tick_clock(until: float) -> None:
        nonlocal next_clock
        while clock_period is not None and next_clock <= until:
            t = clock.now_ns(next_clock)
            clock_pub.publish(Clock(clock=Time(sec=t // 10**9, nanosec=t % 10**9)))
            next_clock += clock_period

    for conn, t_ns, raw in reader.messages(connections=sel.connections, start=sel.start_ns,
                                           stop=None if sel.end_ns is None else sel.end_ns + 1):
        due = clock.due(t_ns)
        while True:
            now = time.monotonic()
            if now >= due:
                break
            wake = due if clock_period is None else min(due, next_clock)
            if wake > now:
                time.sleep(wake - now)
            tick_clock(time.monotonic())
        tick_clock(due)
        pubs[conn.topic].publish(bytes(raw))
        sent += 1
    return sent


def record(output: str, topics: list, all_topics: bool) -> int:
    """The project's recorder into ``output`` until Ctrl-C; returns only when it cannot start."""
    if not all_topics and not topics:
        raise BagCommandError("say which topics to record, or -a for all")
    if Path(output).exists():
        raise BagCommandError(f"output bag {output} exists already")
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    try:
        exe = Path(get_package_prefix("agv_bringup")) / "lib" / "agv_bringup" / "recorder_node"
    except PackageNotFoundError:
        raise BagCommandError("agv_bringup (the recorder) is not installed in this environment") from None
    argv = [str(exe), "--ros-args", "-p", f"bag_path:={output}"]
    if not all_topics:
        argv += ["-p", f"topics:=[{','.join(repr(t) for t in topics)}]"]
    sys.stdout.flush()
    os.execv(argv[0], argv)         # the recorder in this process's place: Ctrl-C reaches it, it closes the bag


def info(bag: str) -> int:
    from rosbags.rosbag2 import Reader
    try:
        reader = Reader(Path(bag))
        reader.open()
    except Exception as exc:          # rosbags raises its own errors for unreadable bags
        print(f"cannot read bag {bag}: {exc}", file=sys.stderr)
        return 1
    try:
        files = [Path(bag) / p for p in getattr(reader, "paths", [])] or list(Path(bag).glob("*.mcap"))
        size = sum(f.stat().st_size for f in files if f.exists())
        start, end = reader.start_time, reader.end_time - 1      # rosbags' end is one past the last message
        print(f"\nFiles:             {', '.join(f.name for f in files)}")
        print(f"Bag size:          {size / 1024 / 1024:.1f} MiB")
        print(f"Storage id:        {files[0].suffix.lstrip('.') if files else 'mcap'}")
        print(f"Duration:          {(end - start) * 1e-9:.9f}s")
        print(f"Start:             {time.strftime('%b %d %Y %H:%M:%S', time.localtime(start * 1e-9))}.{start % 10**9:09d} "
              f"({start * 1e-9:.9f})")
        print(f"End:               {time.strftime('%b %d %Y %H:%M:%S', time.localtime(end * 1e-9))}.{end % 10**9:09d} "
              f"({end * 1e-9:.9f})")
        print(f"Messages:          {reader.message_count}")
        first = True
        for c in sorted(reader.connections, key=lambda c: c.topic):
            label = "Topic information: " if first else "                   "
            first = False
            print(f"{label}Topic: {c.topic} | Type: {c.msgtype} | Count: {c.msgcount} | Serialization Format: cdr")
    finally:
        reader.close()
    return 0
