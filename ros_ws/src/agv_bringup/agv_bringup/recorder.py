"""recorder_node: records every /agv topic, /clock and /diagnostics into an MCAP bag (rclpy shell).

Raw (serialized CDR) subscriptions go straight into the bag (agv_bringup.bag). Topics are the known
ones of the contract plus any other /agv topic discovered while running. The log time of a message
is its header stamp (sim time in lockstep; every message of the stack is stamped); /diagnostics
(stamped with each node's wall clock) and unstamped messages are logged at the newest stamp seen,
so the bag has one time line (its duration is the simulated one). The recorder checks the stamps for gaps: at the end it reports, per topic, what it received
against what the publisher's stamps say was published, and writes that to ``recorder_report.json``
in the bag.

Untrusted input: any bytes and any stamp are recorded. A stamp outside the recorder's window
(agv_common.stamps: negative, far future, far past, or garbage that is no stamp) does not become a
log time or a gap: the message is logged at the newest plausible stamp and counted
(``bad_stamps``). Chunks are flushed every ``flush_period`` (a killed recorder loses at most that
much; agv_bringup.bag.recover rebuilds the rest).
"""

from __future__ import annotations

import json

from rosgraph_msgs.msg import Clock

from agv_common import qos, topics, wire
from agv_common.node import Diagnostics, ParamSpec, Throttle, declare_params, run_node
from agv_common.quick_log import QuickLoggingNode
from agv_common.stamps import StampWindow
from agv_vehicle import load_vehicle_params

from .bag import BagError, BagWriter, header_stamp_ns

LOOP = None    # a topic of the control loop: one message a sample, at the loop's rate
KNOWN_TOPICS = {
    topics.CLOCK: ("rosgraph_msgs/msg/Clock", LOOP),
    topics.REFERENCE: ("agv_msgs/msg/ReferenceState", LOOP),
    topics.WHEEL_REFERENCES: ("agv_msgs/msg/WheelReferences", LOOP),
    topics.DIA_STATUS: ("agv_msgs/msg/DiaStatus", LOOP),
    topics.ACTUATOR_COMMAND: ("agv_msgs/msg/ActuatorCommand", LOOP),
    topics.SERVO_STATUS: ("agv_msgs/msg/ServoStatus", LOOP),
    topics.JOINT_STATES: ("sensor_msgs/msg/JointState", LOOP),
    topics.IMU: ("sensor_msgs/msg/Imu", LOOP),
    topics.MAGNET_GRID: ("geometry_msgs/msg/PoseWithCovarianceStamped", 100.0),
    topics.STATE_ESTIMATE: ("nav_msgs/msg/Odometry", LOOP),
    topics.FRICTION_ESTIMATE: ("agv_msgs/msg/FrictionEstimate", LOOP),
    topics.GROUND_TRUTH: ("nav_msgs/msg/Odometry", LOOP),
    topics.PLANT_STATE: ("agv_msgs/msg/PlantState", LOOP),
    topics.DIAGNOSTICS: ("diagnostic_msgs/msg/DiagnosticArray", 0.0),
}

PARAMS = (
    ParamSpec("bag_path", "", "bag directory to create (required)"),
    ParamSpec("force", False, "overwrite an existing bag directory"),
    ParamSpec("metadata_period", 2.0, "rewrite metadata.yaml this often", "s", 0.1, 3600.0),
    ParamSpec("status_period", 0.25, "publish the recording progress (diagnostics) this often", "s", 0.05, 10.0),
    ParamSpec("topics", [""], "record only these topics ([''] = every topic of the contract)"),
    ParamSpec("discover", True, "also record /agv topics that are not in the contract (and, with topics, "
              "the listed ones of other types once they appear)"),
    ParamSpec("progress_step", 0.01, "report on /agv/recorder/progress each time the newest stamp received on "
              "every loop topic has moved this far (the lockstep simulator paces itself by it)", "s", 0.0, 10.0),
    ParamSpec("flush_period", 0.5, "hand a chunk to the file at least this often", "s", 0.05, 10.0),
    ParamSpec("vehicle_params_file", "", "vehicle parameter YAML with the loop's sample rate ('' = "
              "agv_vehicle's ats_agv.yaml)"),
)


class TopicStats:
    def __init__(self, rate: float):
        self.period_ns = int(1e9 / rate) if rate > 0 else 0
        self.received = 0
        self.first = None
        self.last = None
        self.missing: set[int] = set()   # sample indices skipped by a jump and not filled since
        self.out_of_order = 0

    @property
    def gaps(self) -> int:
        """Samples missing between the first and the newest stamp: skipped and never filled (a
        second sender's message stamped ahead makes a jump the real samples then fill)."""
        return len(self.missing)

    def add(self, stamp: int | None) -> None:
        self.received += 1
        if stamp is None or not self.period_ns:
            return
        k = int(round(stamp / self.period_ns))
        if self.last is not None:
            last = int(round(self.last / self.period_ns))
            if k < last:
                self.out_of_order += 1
                self.missing.discard(k)
                return
            self.missing.update(range(last + 1, k))
        if self.first is None:
            self.first = stamp
        self.last = stamp

    def expected(self) -> int:
        if not self.period_ns or self.first is None:
            return self.received
        return int(round((self.last - self.first) / self.period_ns)) + 1


class RecorderNode(QuickLoggingNode):
    def __init__(self, **kwargs):
        super().__init__("recorder_node", **kwargs)
        p = declare_params(self, PARAMS)
        if not p["bag_path"]:
            raise BagError("parameter bag_path is required")
        self.p = p
        self.bag = BagWriter(p["bag_path"], force=p["force"])
        self.stats: dict[str, TopicStats] = {}
        self.newest_ns = 0          # the newest header stamp recorded (the bag's time line)
        self.sample_rate = load_vehicle_params(p["vehicle_params_file"] or None).control.sample_rate
        self.loop_qos = qos.for_rate(self.sample_rate)
        # Stamps up to 10 s behind the newest and 1 s ahead of it are plausible.
        self.window = StampWindow(int(round(1e9 / self.sample_rate)), behind_samples=int(round(10 * self.sample_rate)),
                                  ahead_samples=int(round(self.sample_rate)))
        self.bad_stamps = 0
        self.throttle = Throttle(1.0)
        self.diag = Diagnostics(self, "agv_recorder")
        self.only = [t for t in p["topics"] if t]       # ros2 bag record TOPICS...
        for topic, (msgtype, rate) in KNOWN_TOPICS.items():
            if not self.only or topic in self.only:
                self.subscribe(topic, msgtype, rate)
        self.create_timer(p["metadata_period"], self.bag.write_metadata)
        self.create_timer(p["status_period"], self.on_status)
        self.create_timer(p["flush_period"], self.bag.flush)
        self.pub_progress = wire.WirePublisher(self, Clock, topics.RECORDER_PROGRESS, qos.CLOCK)
        self.progress_encoder = wire.ClockEncoder()
        self.loop_period_ns = int(1e9 / self.sample_rate)
        self.progress_step_ns = int(round(p["progress_step"] * 1e9))
        self.next_report_ns = 0          # report once every loop topic has a stamp at least this new
        if p["discover"] or any(t not in self.stats for t in self.only):
            self.create_timer(1.0, self.discover)
        self.get_logger().info(f"recording {len(self.stats)} topics to {self.bag.path}")

    def subscribe(self, topic: str, msgtype: str, rate: float) -> None:
        pkg, _, name = msgtype.split("/")
        module = __import__(f"{pkg}.msg", fromlist=[name])
        cls = getattr(module, name)
        self.bag.add_topic(topic, msgtype)
        self.stats[topic] = TopicStats(self.sample_rate if rate is LOOP else rate)
        profile = qos.DIAGNOSTICS_READER if topic == topics.DIAGNOSTICS else self.loop_qos.recorder
        wire.subscribe_raw(self, cls, topic, lambda data, t=topic: self.on_message(t, data), profile)

    def discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            wanted = topic in self.only if self.only else self.p["discover"] and topic.startswith("/agv/")
            if wanted and topic not in self.stats and topic != topics.RECORDER_PROGRESS and len(types) == 1:
                try:
                    self.subscribe(topic, types[0], 0.0)
                    self.get_logger().info(f"recording discovered topic {topic} ({types[0]})")
                except (BagError, ImportError, AttributeError) as exc:
                    self.get_logger().warn(f"cannot record {topic}: {exc}", throttle_duration_sec=10.0)

    def on_message(self, topic: str, data: bytes) -> None:
        stamp = header_stamp_ns(data) if topic != topics.DIAGNOSTICS else None
        reason = None if stamp is None else self.window.admit(topic, stamp)
        if reason is not None:
            self.bad_stamps += 1
            if self.throttle.due(topic):
                self.get_logger().warn(f"{topic}: {self.window.describe(stamp, reason)}: "
                                       f"recorded at {self.newest_ns * 1e-9:.4f} s ({self.bad_stamps} so far)")
            stamp = None
        stats = self.stats[topic]
        stats.add(stamp)
        if stamp is not None:
            self.newest_ns = max(self.newest_ns, stamp)
            if stamp >= self.next_report_ns and stats.period_ns == self.loop_period_ns:
                self.report_progress()
        # One timeline: an unstamped message (and /diagnostics, stamped with its node's wall clock)
        # is logged at the newest stamp seen so far (0 before the first).
        self.bag.write(topic, stamp if stamp is not None else self.newest_ns, data)

    def received_up_to(self) -> int | None:
        """The newest stamp received on every loop topic that has had a message (None: none yet)."""
        lasts = [s.last for s in self.stats.values() if s.period_ns == self.loop_period_ns and s.last is not None]
        return min(lasts) if lasts else None

    def report_progress(self) -> None:
        """Publish how far every loop topic has been received, each ``progress_step`` of stamps."""
        received = self.received_up_to()
        if received is not None and received >= self.next_report_ns:
            self.next_report_ns = received + self.progress_step_ns
            self.pub_progress.publish_bytes(self.progress_encoder.encode(received))

    def on_status(self) -> None:
        """The recording's progress: ``stamped`` (messages received on every topic but
        /diagnostics) and the newest stamp recorded, from which the runner tells when the bag
        has everything published before the end of a run."""
        lost = sum(s.gaps for s in self.stats.values())
        values = dict(messages=sum(s.received for s in self.stats.values()),
                      stamped=sum(s.received for t, s in self.stats.items() if t != topics.DIAGNOSTICS),
                      missing=lost, bad_stamps=self.bad_stamps, written_late=self.bag.late)
        self.diag.progress_ns = self.newest_ns
        if lost:
            self.diag.warn(f"{lost} samples missing", **values)
        else:
            self.diag.ok("recording", **values)
        self.diag.publish(force=True)

    def report(self) -> dict:
        out = {}
        for topic, s in self.stats.items():
            out[topic] = dict(received=s.received, expected=s.expected(), missing=s.gaps,
                              out_of_order=s.out_of_order)
        out["_recorder"] = dict(received=0, expected=0, missing=0, out_of_order=0, bad_stamps=self.bad_stamps,
                                written_late=self.bag.late)
        return out

    def close(self) -> None:
        self.bag.close()
        report = self.report()
        (self.bag.path / "recorder_report.json").write_text(json.dumps(report, indent=1))
        missing = {t: r["missing"] for t, r in report.items() if r["missing"]}
        total = sum(r["received"] for r in report.values())
        if missing:
            self.get_logger().warn(f"bag {self.bag.path}: {total} messages, missing by stamp: {missing}")
        else:
            self.get_logger().info(f"bag {self.bag.path}: {total} messages, none missing "
                                   f"(received = published by stamp on every periodic topic)")


def main(args=None):
    return run_node(RecorderNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
