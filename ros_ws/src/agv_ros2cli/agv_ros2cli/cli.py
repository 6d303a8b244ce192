"""ros2: the ros2cli commands a ROS user types, for environments without ros2cli.

Sub-commands (output as ros2cli prints it): run, pkg, node, topic, service, param, interface,
bag info. Built on ament_index_python, rclpy's graph API and parameter services, and rosbags.
An unknown sub-command says what is supported.
"""

from __future__ import annotations

import argparse
import os
import shlex
import signal
import sys
import time
from pathlib import Path

COMMANDS = ("run", "pkg", "node", "topic", "service", "param", "interface", "bag")
DISCOVERY_MIN_S = 1.0      # the graph commands let discovery run at least this long,
DISCOVERY_QUIET_S = 0.5    # until the graph has not changed for this long,
DISCOVERY_EMPTY_S = 3.0    # (while no other node is seen: at least this long)
DISCOVERY_MAX_S = 5.0      # and at most this long


# --- packages (no node) ----------------------------------------------------------------------------
def _prefix(pkg: str) -> Path:
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    try:
        return Path(get_package_prefix(pkg))
    except PackageNotFoundError:
        raise SystemExit(f"Package not found: {pkg}") from None


def executables(pkg: str) -> list:
    lib = _prefix(pkg) / "lib" / pkg
    if not lib.is_dir():
        return []
    return sorted(p.name for p in lib.iterdir() if p.is_file() and os.access(p, os.X_OK))


def cmd_run(args) -> int:
    exe = _prefix(args.package) / "lib" / args.package / args.executable
    if args.executable not in executables(args.package):
        print(f"No executable found: {args.executable} (package {args.package} has: "
              f"{', '.join(executables(args.package)) or 'none'})", file=sys.stderr)
        return 1
    cmd = shlex.split(args.prefix) if args.prefix else []
    cmd += [str(exe), *args.argv]
    sys.stdout.flush()
    os.execvp(cmd[0], cmd)


def cmd_pkg(args) -> int:
    from ament_index_python.packages import get_packages_with_prefixes
    if args.verb == "list":
        for name in sorted(get_packages_with_prefixes()):
            print(name)
    elif args.verb == "executables":
        pkgs = [args.package] if args.package else sorted(get_packages_with_prefixes())
        for pkg in pkgs:
            for exe in executables(pkg):
                print(f"{pkg} {exe}")
    elif args.verb == "prefix":
        print(_prefix(args.package))
    return 0


def cmd_interface(args) -> int:
    from ament_index_python.packages import get_packages_with_prefixes
    if args.verb == "list":
        for pkg, prefix in sorted(get_packages_with_prefixes().items()):
            for kind in ("msg", "srv", "action"):
                d = Path(prefix) / "share" / pkg / kind
                if d.is_dir():
                    for f in sorted(d.glob(f"*.{kind}")):
                        print(f"    {pkg}/{kind}/{f.stem}")
        return 0
    parts = args.type.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3:
        print(f"'{args.type}' is not a type name such as std_msgs/msg/String", file=sys.stderr)
        return 1
    pkg, kind, name = parts
    f = _prefix(pkg) / "share" / pkg / kind / f"{name}.{kind}"
    if not f.is_file():
        print(f"Unknown interface: {args.type}", file=sys.stderr)
        return 1
    print(f.read_text().rstrip("\n"))
    return 0


def cmd_bag(args) -> int:
    from . import bag
    try:
        if args.verb == "info":
            return bag.info(args.bag)
        if args.verb == "play":
            opts = bag.PlayOptions(rate=args.rate, topics=tuple(args.topics or ()), exclude=args.exclude or "",
                                   loop=args.loop, clock_hz=args.clock or 0.0, delay_s=args.delay,
                                   start_offset_s=args.start_offset, duration_s=args.playback_duration,
                                   wait_for_subscribers_s=args.wait_for_subscribers)
            return bag.play(args.bag, opts)
        return bag.record(args.output, args.topics or [], args.all)
    except bag.BagCommandError as exc:
        print(f"ros2 bag {args.verb}: {exc}", file=sys.stderr)
        return 1


# --- the graph (a node of our own) -----------------------------------------------------------------
class Graph:
    """A short-lived node that looks at the graph, after letting discovery run."""

    def __init__(self, settle: bool = True):
        import rclpy
        rclpy.init()
        self.rclpy = rclpy
        self.node = rclpy.create_node(f"_ros2cli_{os.getpid()}", start_parameter_services=False)
        if settle:
            self.settle()

    def snapshot(self) -> tuple:
        n = self.node
        return (tuple(sorted(n.get_node_names_and_namespaces())), tuple(sorted(t for t, _ in n.get_topic_names_and_types())),
                tuple(sorted(s for s, _ in n.get_service_names_and_types())))

    def settle(self) -> None:
        """Let discovery run until the graph has been quiet a while (a fresh participant learns the
        others over a second or so)."""
        t0 = time.monotonic()
        last, changed = self.snapshot(), t0
        while True:
            self.spin(0.05)
            now = time.monotonic()
            snap = self.snapshot()
            if snap != last:
                last, changed = snap, now
            alone = len(snap[0]) <= 1
            wait_min = DISCOVERY_EMPTY_S if alone else DISCOVERY_MIN_S
            if now - t0 >= DISCOVERY_MAX_S or (now - t0 >= wait_min and now - changed >= DISCOVERY_QUIET_S):
                return

    def spin(self, seconds: float, until=None) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end and not (until and until()):
            self.rclpy.spin_once(self.node, timeout_sec=0.02)

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.try_shutdown()

    def nodes(self) -> list:
        me = self.node.get_name()
        return sorted(f"{ns.rstrip('/')}/{name}" for name, ns in self.node.get_node_names_and_namespaces()
                      if name != me)

    def topic_type(self, topic: str) -> str | None:
        for name, types in self.node.get_topic_names_and_types():
            if name == topic:
                return types[0]
        return None

    def service_type(self, service: str) -> str | None:
        for name, types in self.node.get_service_names_and_types():
            if name == service:
                return types[0]
        return None


def _split_node(full: str) -> tuple:
    full = full if full.startswith("/") else "/" + full
    ns, _, name = full.rpartition("/")
    return name, ns or "/"


def cmd_node(args) -> int:
    g = Graph()
    try:
        if args.verb == "list":
            for n in g.nodes():
                print(n)
            return 0
        name, ns = _split_node(args.node)
        if f"{ns.rstrip('/')}/{name}" not in g.nodes():
            print(f"Unable to find node '{args.node}'", file=sys.stderr)
            return 1
        node = g.node
        deadline = time.monotonic() + 5.0
        while True:                        # its endpoints may still be on their way (discovery)
            try:
                sections = (("Subscribers", node.get_subscriber_names_and_types_by_node(name, ns)),
                            ("Publishers", node.get_publisher_names_and_types_by_node(name, ns)),
                            ("Service Servers", node.get_service_names_and_types_by_node(name, ns)),
                            ("Service Clients", node.get_client_names_and_types_by_node(name, ns)))
                if sections[1][1] or time.monotonic() > deadline:
                    break
            except Exception:              # rclpy's NodeNameNonExistentError while it is being discovered
                if time.monotonic() > deadline:
                    raise
            g.spin(0.1)
        print(f"{ns.rstrip('/')}/{name}")
        for title, items in sections:
            print(f"  {title}:")
            for topic, types in sorted(items):
                print(f"    {topic}: {', '.join(types)}")
        return 0
    finally:
        g.close()


def _print_names(names_and_types, show_types: bool) -> int:
    """`topic list` / `service list`: each name, with its types in brackets for -t."""
    for name, types in sorted(names_and_types):
        print(f"{name} [{', '.join(types)}]" if show_types else name)
    return 0


def _best_effort(depth: int = 100):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def cmd_topic(args) -> int:
    from . import messages
    g = Graph()
    try:
        node = g.node
        if args.verb == "list":
            return _print_names(node.get_topic_names_and_types(), args.show_types)
        if args.verb == "pub":
            cls = messages.type_class(args.type)
            msg = messages.from_yaml(cls, args.values)
            pub = node.create_publisher(cls, args.topic, 10)
            g.spin(5.0, until=lambda: pub.get_subscription_count() > 0)
            period = 1.0 / args.rate if args.rate > 0 else 1.0
            count = 1 if args.once else args.times
            sent = 0
            print(f"publisher: beginning loop")
            while count <= 0 or sent < count:
                pub.publish(msg)
                sent += 1
                print(f"publishing #{sent}: {cls.__name__}({messages.to_data(msg)})\n")
                if count > 0 and sent >= count:
                    break
                g.spin(period)
            g.spin(0.3)            # let a reliable reader have it before the node goes
            return 0
        typ = g.topic_type(args.topic)
        if args.verb == "info":
            pubs, subs = node.get_publishers_info_by_topic(args.topic), node.get_subscriptions_info_by_topic(args.topic)
            if typ is None:
                print(f"Unknown topic '{args.topic}'", file=sys.stderr)
                return 1
            print(f"Type: {typ}\n")
            print(f"Publisher count: {len(pubs)}\n")
            if args.verbose:
                for p in pubs:
                    print(f"Node name: {p.node_name}\nNode namespace: {p.node_namespace}\nTopic type: {p.topic_type}\n"
                          f"Endpoint type: PUBLISHER\nQoS profile:\n  Reliability: {p.qos_profile.reliability.name}\n"
                          f"  History (Depth): {p.qos_profile.history.name} ({p.qos_profile.depth})\n"
                          f"  Durability: {p.qos_profile.durability.name}\n")
            print(f"Subscription count: {len(subs)}")
            if args.verbose:
                for s in subs:
                    print(f"\nNode name: {s.node_name}\nNode namespace: {s.node_namespace}\nTopic type: {s.topic_type}\n"
                          f"Endpoint type: SUBSCRIPTION\nQoS profile:\n  Reliability: {s.qos_profile.reliability.name}\n"
                          f"  History (Depth): {s.qos_profile.history.name} ({s.qos_profile.depth})\n"
                          f"  Durability: {s.qos_profile.durability.name}")
            return 0
        typ = args.type or typ              # echo/hz/bw TOPIC [TYPE], as ros2cli takes it
        if typ is None:
            print(f"WARNING: topic [{args.topic}] does not appear to be published yet\nCould not determine the type "
                  f"for the passed topic", file=sys.stderr)
            return 1
        cls = messages.type_class(typ)
        got = []
        node.create_subscription(cls, args.topic, got.append, _best_effort())
        if args.verb == "echo":
            printed = 0
            while True:
                g.spin(0.1, until=lambda: bool(got))
                while got:
                    msg = got.pop(0)
                    value = messages.field(msg, args.field) if args.field else msg
                    if not hasattr(value, "get_fields_and_field_types"):
                        print(value, end="\n---\n")      # a field that is no message: as it is, as ros2cli does
                    elif args.csv:
                        print(",".join(str(v) for _, v in messages.flatten(messages.to_data(value))))
                    else:
                        print(messages.to_yaml(value), end="")
                        print("---")
                    sys.stdout.flush()
                    printed += 1
                    if args.once or (args.times and printed >= args.times):
                        return 0
        if args.verb in ("hz", "bw"):
            stamps, sizes = [], []
            from rclpy.serialization import serialize_message
            window_end = time.monotonic() + args.window_s
            reports = 0
            while True:
                g.spin(0.05)
                now = time.monotonic()
                while got:
                    msg = got.pop(0)
                    stamps.append(now)
                    if args.verb == "bw":
                        sizes.append(len(serialize_message(msg)))
                if now >= window_end:
                    window_end = now + args.window_s
                    if len(stamps) < 2:
                        print("no new messages")
                    elif args.verb == "hz":
                        import statistics
                        d = [b - a for a, b in zip(stamps, stamps[1:])]
                        print(f"average rate: {1.0 / statistics.mean(d):.3f}\n\tmin: {min(d):.3f}s max: {max(d):.3f}s "
                              f"std dev: {statistics.pstdev(d):.5f}s window: {len(stamps)}")
                    else:
                        span = max(stamps[-1] - stamps[0], 1e-9)
                        print(f"{sum(sizes) / span / 1000:.2f} KB/s from {len(sizes)} messages\n\tMessage size mean: "
                              f"{sum(sizes) / len(sizes) / 1000:.2f} KB min: {min(sizes) / 1000:.2f} KB max: "
                              f"{max(sizes) / 1000:.2f} KB")
                    sys.stdout.flush()
                    stamps, sizes = stamps[-1:], []
                    reports += 1
                    if args.times and reports >= args.times:
                        return 0
        return 2
    finally:
        g.close()


def cmd_service(args) -> int:
    from . import messages
    g = Graph()
    try:
        node = g.node
        if args.verb == "list":
            return _print_names(node.get_service_names_and_types(), args.show_types)
        if args.verb == "type":
            typ = g.service_type(args.service)
            print(typ or f"Unknown service '{args.service}'")
            return 0 if typ else 1
        cls = messages.type_class(args.type)
        client = node.create_client(cls, args.service)
        if not client.wait_for_service(timeout_sec=5.0):
            print(f"waiting for service to become available... service {args.service} not available", file=sys.stderr)
            return 1
        request = messages.from_yaml(cls.Request, args.values)
        print(f"requester: making request: {cls.__name__}.Request({messages.to_data(request)})\n")
        future = client.call_async(request)
        g.spin(10.0, until=future.done)
        if not future.done():
            print("no response within 10 s", file=sys.stderr)
            return 1
        print(f"response:\n{cls.__name__}.Response({messages.to_data(future.result())})\n")
        return 0
    finally:
        g.close()


# --- parameters ------------------------------------------------------------------------------------
_VALUE_FIELDS = {1: ("bool_value", "Boolean"), 2: ("integer_value", "Integer"), 3: ("double_value", "Double"),
                 4: ("string_value", "String"), 5: ("byte_array_value", "Byte values"),
                 6: ("bool_array_value", "Boolean values"), 7: ("integer_array_value", "Integer values"),
                 8: ("double_array_value", "Double values"), 9: ("string_array_value", "String values")}


def _param_value(pv):
    field, _ = _VALUE_FIELDS.get(pv.type, (None, None))
    if field is None:
        return None
    value = getattr(pv, field)
    return list(value) if field.endswith("array_value") else value


def _to_parameter_value(text: str):
    """A rcl_interfaces ParameterValue from a command-line value (YAML, as ros2 param set reads it)."""
    import yaml
    value = yaml.safe_load(text)
    if isinstance(value, str):
        try:
            value = float(value)           # YAML 1.1 reads 1e9 (no dot) as a string; a user means a number
        except ValueError:
            pass
    return _parameter_value(value)


def _parameter_value(value):
    """A rcl_interfaces ParameterValue of a Python value (from YAML)."""
    from rcl_interfaces.msg import ParameterType, ParameterValue
    pv = ParameterValue()
    if isinstance(value, bool):
        pv.type, pv.bool_value = ParameterType.PARAMETER_BOOL, value
    elif isinstance(value, int):
        pv.type, pv.integer_value = ParameterType.PARAMETER_INTEGER, value
    elif isinstance(value, float):
        pv.type, pv.double_value = ParameterType.PARAMETER_DOUBLE, value
    elif isinstance(value, list) and value and all(isinstance(v, bool) for v in value):
        pv.type, pv.bool_array_value = ParameterType.PARAMETER_BOOL_ARRAY, value
    elif isinstance(value, list) and value and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
        pv.type, pv.integer_array_value = ParameterType.PARAMETER_INTEGER_ARRAY, value
    elif isinstance(value, list) and value and all(isinstance(v, (int, float)) for v in value):
        pv.type, pv.double_array_value = ParameterType.PARAMETER_DOUBLE_ARRAY, [float(v) for v in value]
    elif isinstance(value, list):
        pv.type, pv.string_array_value = ParameterType.PARAMETER_STRING_ARRAY, [str(v) for v in value]
    else:
        pv.type, pv.string_value = ParameterType.PARAMETER_STRING, str(value)
    return pv


def _call(g: Graph, srv_cls, name: str, request):
    client = g.node.create_client(srv_cls, name)
    if not client.wait_for_service(timeout_sec=5.0):
        raise SystemExit(f"Node not found (no service {name})")
    future = client.call_async(request)
    g.spin(10.0, until=future.done)
    if not future.done():
        raise SystemExit(f"no answer from {name} within 10 s")
    return future.result()


def _params_of_file(path: str, node_name: str) -> dict:
    """{name: value} for ``node_name`` from a parameter file: its own section
    (with or without the leading slash) over the wildcard '/**' one, as rcl reads them."""
    import yaml
    if not path:
        raise ValueError("param load: give the parameter file")
    data = yaml.safe_load(Path(path).read_text()) or {}
    out = {}
    for key in ("/**", node_name.lstrip("/"), node_name):
        section = (data.get(key) or {}).get("ros__parameters") or {}
        out.update(section)
    if not out:
        raise ValueError(f"param load: {path} has no parameters for {node_name} (nor for /**)")
    return out


def cmd_param(args) -> int:
    from rcl_interfaces.msg import Parameter
    from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters
    node_name = args.node if args.node.startswith("/") else "/" + args.node
    g = Graph(settle=False)
    try:
        if args.verb == "list":
            names = sorted(_call(g, ListParameters, f"{node_name}/list_parameters", ListParameters.Request()).result.names)
            print(f"{node_name}:")
            for n in names:
                print(f"  {n}")
            return 0
        if args.verb in ("get", "describe"):
            if args.verb == "describe":
                req = DescribeParameters.Request(names=[args.name])
                for d in _call(g, DescribeParameters, f"{node_name}/describe_parameters", req).descriptors:
                    print(f"Parameter name: {d.name}\n  Type: {_VALUE_FIELDS.get(d.type, ('', 'not set'))[1]}\n"
                          f"  Description: {d.description}\n  Read only: {d.read_only}")
                    for r in d.floating_point_range:
                        print(f"  Constraints:\n    Min value: {r.from_value}\n    Max value: {r.to_value}")
                    for r in d.integer_range:
                        print(f"  Constraints:\n    Min value: {r.from_value}\n    Max value: {r.to_value}")
                return 0
            values = _call(g, GetParameters, f"{node_name}/get_parameters", GetParameters.Request(names=[args.name])).values
            if not values or values[0].type == 0:
                print(f"Parameter not set: {args.name}")
                return 1
            print(f"{_VALUE_FIELDS[values[0].type][1]} value is: {_param_value(values[0])}")
            return 0
        if args.verb == "set":
            req = SetParameters.Request(parameters=[Parameter(name=args.name, value=_to_parameter_value(args.value))])
            result = _call(g, SetParameters, f"{node_name}/set_parameters", req).results[0]
            if result.successful:
                print("Set parameter successful")
                return 0
            print(f"Setting parameter failed: {result.reason}")
            return 1
        if args.verb == "load":
            params = _params_of_file(args.name, node_name)
            req = SetParameters.Request(parameters=[Parameter(name=n, value=_parameter_value(v))
                                                    for n, v in params.items()])
            results = _call(g, SetParameters, f"{node_name}/set_parameters", req).results
            for n, result in zip(params, results):
                print(f"Set parameter {n} successful" if result.successful
                      else f"Set parameter {n} failed: {result.reason}")
            return 0 if all(r.successful for r in results) else 1
        if args.verb == "dump":
            import yaml
            names = sorted(_call(g, ListParameters, f"{node_name}/list_parameters", ListParameters.Request()).result.names)
            values = _call(g, GetParameters, f"{node_name}/get_parameters", GetParameters.Request(names=names)).values
            print(yaml.safe_dump({node_name: {"ros__parameters": {n: _param_value(v) for n, v in zip(names, values)}}},
                                 sort_keys=False, default_flow_style=None), end="")
            return 0
        return 2
    finally:
        g.close()


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="ros2", description="ros2 commands for environments without ros2cli "
                                 f"(supported: {', '.join(COMMANDS)})")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("run", help="run an executable of a package")
    p.add_argument("--prefix", default="", help="a command to run the executable with (e.g. 'gdb -ex run --args')")
    p.add_argument("package")
    p.add_argument("executable")
    p.add_argument("argv", nargs=argparse.REMAINDER)
    p = sub.add_parser("pkg", help="packages")
    p.add_argument("verb", choices=("list", "executables", "prefix"))
    p.add_argument("package", nargs="?")
    p = sub.add_parser("node", help="nodes")
    p.add_argument("verb", choices=("list", "info"))
    p.add_argument("node", nargs="?")
    p = sub.add_parser("topic", help="topics")
    p.add_argument("verb", choices=("list", "info", "echo", "hz", "bw", "pub"))
    p.add_argument("topic", nargs="?")
    p.add_argument("type", nargs="?")
    p.add_argument("values", nargs="?", default="")
    p.add_argument("-t", "--show-types", action="store_true")
    p.add_argument("-v", "--verbose", action="store_true")
    p.add_argument("--once", action="store_true")
    p.add_argument("--field", default="")
    p.add_argument("--csv", action="store_true")
    p.add_argument("-r", "--rate", type=float, default=1.0)
    p.add_argument("--times", type=int, default=0, help="echo/pub: this many messages; hz/bw: reports")
    p.add_argument("-w", "--window-s", type=float, default=1.0, help="hz/bw: seconds per report")
    p = sub.add_parser("service", help="services")
    p.add_argument("verb", choices=("list", "type", "call"))
    p.add_argument("service", nargs="?")
    p.add_argument("type", nargs="?")
    p.add_argument("values", nargs="?", default="")
    p.add_argument("-t", "--show-types", action="store_true")
    p = sub.add_parser("param", help="parameters")
    p.add_argument("verb", choices=("list", "get", "set", "dump", "load", "describe"))
    p.add_argument("node")
    p.add_argument("name", nargs="?")
    p.add_argument("value", nargs="?")
    p = sub.add_parser("interface", help="interfaces")
    p.add_argument("verb", choices=("list", "show"))
    p.add_argument("type", nargs="?")
    p = sub.add_parser("bag", help="bags")
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    v = verbs.add_parser("info", help="what a bag holds")
    v.add_argument("bag")
    v = verbs.add_parser("play", help="publish a bag's messages, paced by their log times")
    v.add_argument("bag")
    v.add_argument("-r", "--rate", type=float, default=1.0, help="playback speed (> 0)")
    v.add_argument("--topics", nargs="+", help="play only these topics")
    v.add_argument("-x", "--exclude", default="", help="regular expression of topics not to play")
    v.add_argument("-l", "--loop", action="store_true", help="start again at the end, until Ctrl-C")
    v.add_argument("--clock", type=float, nargs="?", const=40.0, default=0.0,
                   help="publish /clock at the playback time at this rate (default 40 Hz)")
    v.add_argument("-d", "--delay", type=float, default=0.0, help="seconds to wait before playing")
    v.add_argument("--start-offset", type=float, default=0.0, help="skip this many seconds of the bag")
    v.add_argument("--playback-duration", type=float, default=0.0, help="play at most this many seconds")
    v.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="TIMEOUT",
                   help="(not in ros2cli) first wait up to TIMEOUT s until every played topic has a reader")
    v = verbs.add_parser("record", help="record topics with the stack's recorder (MCAP)")
    v.add_argument("topics", nargs="*")
    v.add_argument("-o", "--output", required=True, help="bag directory to create")
    v.add_argument("-a", "--all", action="store_true", help="every topic of the stack's contract")
    v.add_argument("-s", "--storage", default="mcap", choices=("mcap",))
    return ap


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and not argv[0].startswith("-") and argv[0] not in COMMANDS:
        print(f"ros2: unknown command '{argv[0]}'; supported here: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    args = parser().parse_args(argv)
    if args.command is None:
        parser().print_help()
        return 2
    handler = {"run": cmd_run, "pkg": cmd_pkg, "node": cmd_node, "topic": cmd_topic, "service": cmd_service,
               "param": cmd_param, "interface": cmd_interface, "bag": cmd_bag}[args.command]
    try:
        return handler(args)
    except KeyboardInterrupt:
        return 130
    except (ValueError, OSError) as exc:
        print(f"ros2 {args.command}: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:
        if shut_down_by_signal(exc):
            return 128 + signal.SIGTERM
        raise


def shut_down_by_signal(exc: BaseException, context=None) -> bool:
    """rclpy's signal handler shut the context down under a verb that was spinning (SIGTERM, as
    `timeout` and supervisors send it): the verb ends quietly, as on Ctrl-C, not with a traceback.
    The executor says so with ExternalShutdownException; a signal that came while it set up its
    next wait leaves rcl saying that the context is not valid (an RCLError: 1 of 2 full test runs
    here ended that verb with its traceback), which counts too once the context (``context``,
    default rclpy's) is shut down."""
    executors = sys.modules.get("rclpy.executors")
    if executors is not None and isinstance(exc, executors.ExternalShutdownException):
        return True
    rclpy, binding = sys.modules.get("rclpy"), sys.modules.get("rclpy._rclpy_pybind11")
    if rclpy is None or binding is None or not isinstance(exc, binding.RCLError) or \
            "context is not valid" not in str(exc):
        return False
    try:
        return not rclpy.ok(context=context)
    except Exception:                  # rclpy itself unusable: not the case this is for
        return False


if __name__ == "__main__":
    raise SystemExit(main())
