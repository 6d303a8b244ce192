"""The parameters each node of a run gets: the installed config/<node>.yaml, the run's options, the
user's ``--params`` file, checked against each node's declared parameters before any node starts.

A key a node does not declare is an error naming the key and the closest declared one; a value
of the wrong type, outside its range or not one of its choices is an error naming the node, the
key, the value and what is allowed. An integer given for a floating-point parameter is taken as
a float (YAML writes 2 for 2.0; rclpy would refuse it).
"""

from __future__ import annotations

import difflib
import importlib
from pathlib import Path

import yaml

from agv_common.paths import find_installed


REALTIME_READER_DEPTH = 4     # samples a loop subscription keeps in a realtime run
REALTIME_LOOKAHEAD_SAMPLES = 6   # samples the trajectory publishes its reference ahead in a realtime run:
# 2+2 alternating realtime bridge J-turns, 2026-12-25: 1 gave the chain p90 1.07-1.30 ms and 5.28 / 6.28 %
# late or skipped, 3 gave 0.70-0.73 ms and 0.81 / 0.63 % (0 commands late: skipped slots only). 4+4
# alternating the next session, a slower host: with 3, 22-40 % of the DIA's pairs were completed by a
# reference that came after its estimate (the chain waited for the trajectory) and 9.24-32.65 % of the
# samples were late or skipped, SYNC to command p99 4.45-4.62 ms; with 6, only the lead-in's 8 samples
# waited, 1.50-10.31 %, no command late, p99 2.49-2.72 ms
EMULATOR_FREE_RUN_AFTER_S = 0.02   # realtime: the emulated vehicle moves on by itself after 8 samples without SYNC
REALTIME_SHED_LATE_SAMPLES = 1.0   # the DIA skips a realtime sample that came this many periods late
MULTICAST_GROUP = "239.74.163.2"   # a run's emulated CAN buses (udp_multicast)
SIGN_CHECK_MULTICAST_GROUP = "239.74.163.3"   # a sign check's, apart from any run's
TIMING_LOG = "realtime_timing.npz"   # the simulator's or bridge's per-sample timing of a realtime run, in the run folder


class RunError(RuntimeError):
    """The run could not start or was stopped by a failure; the message says which and where."""


def node_specs(params_module: str) -> dict:
    """{name: ParamSpec} declared by the node module ``params_module`` (its PARAMS tuple)."""
    return {s.name: s for s in importlib.import_module(params_module).PARAMS}


def share_config(package: str, executable: str) -> dict:
    """Default parameters of a node from its installed config/<executable>.yaml."""
    f = find_installed(f"share/{package}/config/{executable}.yaml")
    if f is not None:
        data = yaml.safe_load(f.read_text()) or {}
        return dict(data.get("/**", {}).get("ros__parameters", {}))
    raise RunError(f"{package} has no installed config/{executable}.yaml (run scripts/agv setup)")


def load_user_params(path: str, known_nodes) -> dict:
    """A ROS 2 params file keyed by node name (or '/**' for every node)."""
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise RunError(f"params file {p}: cannot read ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise RunError(f"params file {p}: not valid YAML ({exc})") from None
    if not isinstance(data, dict):
        raise RunError(f"params file {p}: expected a mapping of node names to ros__parameters")
    known = set(known_nodes) | {"/**"}
    out = {}
    for node, section in data.items():
        key = node.lstrip("/") if node != "/**" else node
        if key not in known:
            raise RunError(f"params file {p}: unknown node '{node}'{closest(key, known)} "
                           f"(known: {', '.join(sorted(known))})")
        if not isinstance(section, dict) or not isinstance(section.get("ros__parameters"), dict):
            raise RunError(f"params file {p}: node '{node}' needs a 'ros__parameters' mapping")
        out[key] = dict(section["ros__parameters"])
    return out


def closest(name: str, candidates) -> str:
    match = difflib.get_close_matches(name, list(candidates), n=1, cutoff=0.5)
    return f" (did you mean '{match[0]}'?)" if match else ""


def checked_value(node: str, spec, value):
    """``value`` for parameter ``spec`` of ``node``, converted where lossless; RunError otherwise."""
    default = spec.default
    where = f"parameter '{spec.name}' of {node}"
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise RunError(f"{where} must be true or false, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, str):          # PyYAML reads 1.0e9 (no exponent sign) as a string; rcl does not
            try:
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise RunError(f"{where} must be a number, got {value!r}")
        value = float(value)
    elif isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise RunError(f"{where} must be an integer, got {value!r}")
    elif isinstance(default, str):
        if not isinstance(value, str):
            raise RunError(f"{where} must be a string, got {value!r}")
    elif isinstance(default, list) and default and all(isinstance(v, str) for v in default):
        if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
            raise RunError(f"{where} must be a non-empty list of strings, got {value!r}")
    elif isinstance(default, list):
        if not isinstance(value, list) or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
            raise RunError(f"{where} must be a list of numbers, got {value!r}")
        value = [float(v) for v in value]
    if spec.lo is not None and not isinstance(value, list) and not (spec.lo <= value <= spec.hi):
        unit = f" {spec.unit}" if spec.unit else ""
        raise RunError(f"{where} = {value!r} is outside its range [{spec.lo}, {spec.hi}]{unit}")
    if spec.choices and value not in spec.choices:
        raise RunError(f"{where} = {value!r} is not one of {', '.join(map(str, spec.choices))}")
    return value


def check_node_parameters(node: str, values: dict, specs: dict, source: str) -> dict:
    """Every key of ``values`` declared in ``specs`` and valid; returns the converted values."""
    out = {}
    for key, value in values.items():
        if key not in specs:
            raise RunError(f"{source}: unknown parameter '{key}' for {node}{closest(key, specs)}")
        out[key] = checked_value(node, specs[key], value)
    return out


def apply_user_params(params: dict, user: dict, specs_by_node: dict, source: str) -> None:
    """Merge the user's file into ``params`` (in place), checked node by node; '/**' keys go to
    every node that declares them and must be declared by at least one."""
    for node, values in user.items():
        if node == "/**":
            every = set().union(*(s.keys() for s in specs_by_node.values()))
            for key in values:
                if key not in every:
                    raise RunError(f"{source}: unknown parameter '{key}' for /**{closest(key, every)}")
            for target, specs in specs_by_node.items():
                mine = {k: v for k, v in values.items() if k in specs}
                params[target].update(check_node_parameters(target, mine, specs, source))
        else:
            params[node].update(check_node_parameters(node, values, specs_by_node[node], source))


def build_trajectory(opts):
    """The run's Trajectory (as the trajectory node will build it) and its parameters."""
    from agv_trajectory.manoeuvres import UnknownManoeuvreError
    from agv_trajectory.node import PARAMS, build_trajectory as build
    from agv_trajectory.user_input import TrajectoryInputError
    p = {s.name: s.default for s in PARAMS}
    p.update(share_config("agv_trajectory", "trajectory_node"))
    if opts.csv_path:
        p["source"], p["csv_path"] = "csv", opts.csv_path
    else:
        p["manoeuvre"] = opts.manoeuvre
    try:
        return build(p, 1.0 / opts.sample_rate), p
    except (TrajectoryInputError, UnknownManoeuvreError) as exc:
        raise RunError(str(exc)) from None


def node_parameters(opts, graph, trajectory, bag_path: Path | None, run_dir: Path | None = None) -> dict:
    """{node name: parameters} for the nodes of ``graph`` (NodeSpecs) in the run ``opts``. A run
    at its own ``rate`` writes the vehicle parameters at that rate into ``run_dir`` and hands them
    to every node (the rate is one parameter of the whole loop)."""
    pose0 = [float(v) for v in trajectory.pose[0]]
    vel0 = [float(v) for v in trajectory.initial_body_velocity()]
    params = {n.name: share_config(n.package, n.executable) for n in graph}
    specs = {n.name: node_specs(n.params_module) for n in graph}
    # Every node is event-driven on stamped messages (the trajectory ticks on /clock by itself), so
    # none needs use_sim_time: it would add a /clock subscription at 400 Hz to each process.
    traj = params["trajectory_node"]
    if opts.csv_path:
        traj["source"], traj["csv_path"] = "csv", str(Path(opts.csv_path).resolve())
    else:
        traj["source"], traj["manoeuvre"] = "library", opts.manoeuvre
    end_time = float(opts.duration if opts.duration > 0 else trajectory.duration + opts.settle)
    if opts.plant == "sim":
        sim = params["plant_sim_node"]
        sim.update(time_mode=opts.mode, initial_pose=pose0, initial_velocity=vel0, autostart=False,
                   mu_scale=opts.wheel_mu, floor_patches=list(opts.floor_patches) or [""],
                   end_time=end_time)
    else:
        sim = params["hw_bridge_node"]
        if opts.bridge_params:
            sim["bridge_params_file"] = str(Path(opts.bridge_params).resolve())
        if "vehicle_emulator" in params:
            params["vehicle_emulator"].update(initial_pose=pose0, initial_velocity=vel0,
                                              can_interface=opts.can_interface,
                                              mu_scale=opts.wheel_mu, publish_ground_truth=True,
                                              floor_patches=list(opts.floor_patches) or [""],
                                              inject=list(opts.inject) or [""])
        sim.update(time_mode=opts.mode, can_interface=opts.can_interface, autostart=False, end_time=end_time)
    params["estimator_node"].update(initial_pose=pose0, initial_velocity=vel0)
    params["dia_node"].update(closed_loop=opts.closed_loop, slip_compensation=opts.slip_compensation)
    if opts.mode == "lockstep":
        # Simulated time waits for the graph: a wall-clock hiccup of the machine is no stale input.
        # A node that stops answering is found by the runner's liveness check within 2 s, before
        # the DIA's and the servos' timeouts: lockstep never crawls one sample per timeout. The
        # simulator offers an unanswered sample again after 0.5 s, well inside that check: a
        # message a reader lost (a flood overflowing its history) costs 0.5 s, not the run.
        # Offering again is harmless: every node drops stamps it has already answered.
        sim["command_timeout"] = 0.5
        params["dia_node"]["input_timeout"] = 5.0
        params["servo_node"]["reference_timeout"] = 5.0
    if opts.mode == "realtime":
        # A node that falls behind the wall clock (a stall, a busy CPU) answers the newest samples
        # and drops the stale ones: a backlog would only make every later command late too. Four
        # samples is how stale a command may be before the vehicle side stops.
        for node, values in params.items():
            if "reader_depth" in specs[node]:
                values["reader_depth"] = REALTIME_READER_DEPTH
        # The trajectory publishes its reference several samples ahead, not one: its process is
        # below the chain's priority, on the CPU of the vehicle's side (the emulator, in a bridge
        # run), and with one sample of slack its reference came after the state estimate whenever
        # that CPU was busy, so the chain waited for it. The friction estimate it governs by is the
        # one that has arrived by then, and the DIA's reader keeps the references ahead on top.
        if "trajectory_node" in params:
            params["trajectory_node"].update(lookahead_samples=REALTIME_LOOKAHEAD_SAMPLES,
                                             friction_delay_samples=REALTIME_LOOKAHEAD_SAMPLES + 1)
            if "dia_node" in params:
                params["dia_node"]["reader_depth"] = REALTIME_READER_DEPTH + REALTIME_LOOKAHEAD_SAMPLES
        # A sample that reached the DIA a period late is skipped (never two in a row), so that
        # the next one is answered in time instead of every later one being late too
        # (agv_common.deadline; a params file may set 0 to compute every sample).
        # With the bridge in the chain's process (--layout bridge_chain) a sample runs from the
        # SYNC to its RPDOs in one call: no queue builds up to be shed, and one shed would only be
        # a command missing.
        if "dia_node" in params:
            params["dia_node"]["shed_late_samples"] = 0.0 if opts.layout == "bridge_chain" \
                else REALTIME_SHED_LATE_SAMPLES
        # The emulated vehicle does not wait for a bridge that stopped sending SYNC: it rolls on and
        # its drives brake it once they miss the bridge's heartbeat, as a real one would.
        if "vehicle_emulator" in params:
            params["vehicle_emulator"]["free_run_after"] = EMULATOR_FREE_RUN_AFTER_S
        if run_dir is not None:
            sim["timing_log"] = str(Path(run_dir) / TIMING_LOG)
    if bag_path is not None and "recorder_node" in params:
        params["recorder_node"].update(bag_path=str(bag_path), force=opts.force)
    chosen = {node: set() for node in params}      # parameters the user's file or an override set
    if opts.params_file:
        user = load_user_params(opts.params_file, params)
        apply_user_params(params, user, specs, f"params file {opts.params_file}")
        for node, values in user.items():
            for target in (params if node == "/**" else (node,)):
                chosen[target] |= set(values) & set(specs[target])
    for node, values in opts.overrides.items():
        if node not in params:
            raise RunError(f"override for unknown node '{node}'{closest(node, params)}")
        params[node].update(check_node_parameters(node, values, specs[node], "override"))
        chosen[node] |= set(values)
    configs: dict = {}                              # the CAN configurations loaded, by their files
    if "hw_bridge_node" in params:
        wire_bridge_buses(params, opts, chosen, configs)
    vehicle_side = params.get("plant_sim_node", params.get("hw_bridge_node", {}))
    lead_in = vehicle_side.get("realtime_lead_in_samples")
    if opts.mode == "realtime" and "dia_node" in params and lead_in is not None:
        # The DIA never sheds a sample of the simulator's (or the bridge's) lead-in, which the
        # vehicle side waits for, however long the run's files make it.
        params["dia_node"]["shed_after_samples"] = int(lead_in)
    if opts.rate:
        at_rate(params, specs, opts.rate, run_dir)
    for node, values in params.items():        # the installed files and the run's own values too
        check_node_parameters(node, values, specs[node], f"parameters of {node}")
    if "hw_bridge_node" in params:
        check_bridge_buses(params["hw_bridge_node"], configs)
    if "vehicle_emulator" in params:
        check_fault_schedule(params["vehicle_emulator"], configs)
    return params


def wire_bridge_buses(params: dict, opts, chosen: dict, configs: dict) -> None:
    """The bridge's and the emulator's buses, once the user's files have had their say (a params
    file may name another CAN configuration, whose buses are named otherwise): the emulated
    vehicle on a CAN bus pair of the run's own (udp_multicast between the two processes, a
    multicast port per bus and run, so runs on one host do not hear each other); a real one (or
    socketcan) on the channels named, over its CAN configuration's. The emulator is the vehicle
    the bridge's configuration describes, on the bridge's channels, unless the user set its own."""
    from agv_hw_bridge.buses import run_bus_channels
    bridge, emulator = params["hw_bridge_node"], params.get("vehicle_emulator")
    if emulator is not None and "bridge_params_file" not in chosen["vehicle_emulator"]:
        emulator["bridge_params_file"] = bridge.get("bridge_params_file", "")
    if "can_channels" not in chosen["hw_bridge_node"]:
        _, cfg = can_config_of("hw_bridge_node", bridge, configs)
        bridge["can_channels"] = run_bus_channels(opts.can_interface, opts.can_channels, emulator is not None,
                                                  MULTICAST_GROUP, tuple(cfg.buses))
    if emulator is not None and "can_channels" not in chosen["vehicle_emulator"]:
        emulator["can_channels"] = list(bridge["can_channels"])


def can_config_of(node: str, values: dict, loaded: dict | None = None):
    """(vehicle parameters, CAN configuration) that the node with these parameters will load;
    RunError naming the node when either is wrong. ``loaded`` keeps what was loaded by the two
    files' names, so the nodes of one run that read the same files load them once."""
    from agv_hw_bridge.can_config import CanConfigError, load_can_config
    from agv_vehicle import ParameterError, load_vehicle_params
    files = (values.get("vehicle_params_file") or None, values.get("bridge_params_file") or None)
    if loaded is not None and files in loaded:
        return loaded[files]
    try:
        vehicle = load_vehicle_params(files[0])
        out = vehicle, load_can_config(files[1], vehicle)
    except (CanConfigError, ParameterError) as exc:
        raise RunError(f"{node}: {exc}") from None
    if loaded is not None:
        loaded[files] = out
    return out


def check_bridge_buses(bridge: dict, loaded: dict | None = None) -> None:
    """Before any node starts (the bridge refuses these too, but only once the graph is up): its
    CAN configuration at the run's rate fits its buses, and its channels can be opened on this
    machine (on socketcan, a kernel with SocketCAN and each bus's interface there: a real
    vehicle's first error)."""
    from agv_hw_bridge.bus_budget import BusBudgetError, check_budget
    from agv_hw_bridge.buses import bus_channels_problem
    vehicle, cfg = can_config_of("hw_bridge_node", bridge, loaded)
    try:
        check_budget(cfg, vehicle.control.sample_rate, float(bridge.get("magnet_rate", 100.0)))
    except BusBudgetError as exc:
        raise RunError(f"hw_bridge_node: {exc}") from None
    problem = bus_channels_problem(bridge.get("can_interface", ""), cfg, bridge.get("can_channels", []))
    if problem:
        raise RunError(problem)


def check_fault_schedule(emulator: dict, loaded: dict | None = None) -> None:
    """Every fault the emulator is to inject names a drive, a bus, a sensor or a value its vehicle
    has, checked before any node starts: the emulator would refuse it only once it is up."""
    from agv_hw_bridge.fault_schedule import parse_faults
    _, cfg = can_config_of("vehicle_emulator", emulator, loaded)
    try:
        parse_faults(emulator.get("inject", []), (d.name for d in cfg.drives), cfg.buses)
    except ValueError as exc:
        raise RunError(f"--inject: {exc}") from None


def at_rate(params: dict, specs: dict, rate: float, run_dir: Path | None) -> None:
    """Every node's vehicle parameter file (its own, or the packaged one) written at ``rate`` into
    ``run_dir``/params and handed to the node instead (in place)."""
    from agv_vehicle import ParameterError, write_at_rate
    if run_dir is None:
        raise RunError("a run at its own rate needs a run directory for its vehicle parameters")
    written: dict = {}
    for node, values in params.items():
        if "vehicle_params_file" not in specs[node]:
            continue
        source = values.get("vehicle_params_file") or ""
        if source not in written:
            out = Path(run_dir) / "params" / f"vehicle_params_{len(written)}_{rate:g}hz.yaml"
            try:
                written[source] = str(write_at_rate(source or None, rate, out))
            except ParameterError as exc:
                raise RunError(f"--rate {rate:g}: {exc}") from None
        values["vehicle_params_file"] = written[source]
