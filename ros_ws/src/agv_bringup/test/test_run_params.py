"""Strict parameters: unknown keys name the closest known one, wrong types and ranges are refused
before any node starts, and the options refuse absurd values."""

import pytest

from agv_bringup.graph import GraphRun, RunOptions
from agv_bringup.run_params import EMULATOR_FREE_RUN_AFTER_S, RunError
from pathlib import Path

ROOT = Path(__file__).resolve().parents[4]


def params_file(tmp_path, text):
    f = tmp_path / "p.yaml"
    f.write_text(text)
    return str(f)


def test_a_misspelled_key_is_an_error_naming_the_closest_one(tmp_path):
    f = params_file(tmp_path, "dia_node:\n  ros__parameters:\n    bandwith_yaw: 2.0\n")
    with pytest.raises(RunError, match=r"unknown parameter 'bandwith_yaw' for dia_node \(did you mean 'bandwidth_yaw'\?\)"):
        GraphRun(RunOptions(manoeuvre="spin", params_file=f, record=False, quiet=True), ROOT)


def test_an_out_of_range_value_is_reported_as_such(tmp_path):
    f = params_file(tmp_path, "servo_node:\n  ros__parameters:\n    drive_bandwidth: 1.0e9\n")
    with pytest.raises(RunError, match=r"'drive_bandwidth' of servo_node = 1000000000.0 is outside its range \[0.5, 100.0\] Hz"):
        GraphRun(RunOptions(manoeuvre="spin", params_file=f, record=False, quiet=True), ROOT)


def test_wrong_types_and_choices_are_refused_and_integers_become_floats(tmp_path):
    f = params_file(tmp_path, "dia_node:\n  ros__parameters:\n    fallback: 3\n")
    with pytest.raises(RunError, match="must be true or false"):
        GraphRun(RunOptions(manoeuvre="spin", params_file=f, record=False, quiet=True), ROOT)
    f = params_file(tmp_path, "dia_node:\n  ros__parameters:\n    load_estimate: magic\n")
    with pytest.raises(RunError, match="is not one of reference, static"):
        GraphRun(RunOptions(manoeuvre="spin", params_file=f, record=False, quiet=True), ROOT)
    f = params_file(tmp_path, "/**:\n  ros__parameters:\n    q1: 2\n")
    run = GraphRun(RunOptions(manoeuvre="spin", params_file=f, record=False, quiet=True), ROOT)
    assert run.params["dia_node"]["q1"] == 2.0 and isinstance(run.params["dia_node"]["q1"], float)
    f = params_file(tmp_path, "/**:\n  ros__parameters:\n    q_one: 2\n")
    with pytest.raises(RunError, match=r"unknown parameter 'q_one' for /\*\*"):
        GraphRun(RunOptions(manoeuvre="spin", params_file=f, record=False, quiet=True), ROOT)


@pytest.mark.parametrize("field,value,message", [("settle", -5.0, "settle -5.0 s must be within"),
                                                 ("plant_mu", 0.0, "plant mu 0.0 must be one value or four"),
                                                 ("mode", "fast", "mode 'fast' is not"),
                                                 ("duration", -1.0, "duration -1.0 s")])
def test_run_options_refuse_absurd_values(field, value, message):
    with pytest.raises(RunError, match=message):
        RunOptions(**{field: value})


def test_the_command_line_refuses_a_negative_settle():
    import sys
    sys.path.insert(0, str(ROOT / "scripts"))
    import agv_run
    with pytest.raises(RunError, match=r"--settle -5.0 must be within"):
        agv_run.options_from_args(agv_run.parser().parse_args(["lane_change", "--settle", "-5"]))


def test_the_bridge_takes_the_simulators_place_on_a_bus_of_the_runs_own(tmp_path):
    run = GraphRun(RunOptions(manoeuvre="lane_change", record=False, run_dir=str(tmp_path), plant="bridge",
                              inject=("drive_fault:drive_2R@3.0",)), ROOT)
    names = [n.name for n in run.nodes()]
    assert "plant_sim_node" not in names and {"hw_bridge_node", "vehicle_emulator"} <= set(names)
    bridge, emulator = run.params["hw_bridge_node"], run.params["vehicle_emulator"]
    assert bridge["can_channels"] == emulator["can_channels"] and bridge["can_interface"] == "udp_multicast"
    assert emulator["inject"] == ["drive_fault:drive_2R@3.0"] and emulator["publish_ground_truth"]
    assert bridge["end_time"] == pytest.approx(run.end_time) and bridge["command_timeout"] == 0.5
    with pytest.raises(RunError, match="--plant bridge"):
        RunOptions(manoeuvre="lane_change", inject=("frame_loss:0.01@0",))


def test_the_runner_module_keeps_to_one_concern():
    """graph.py orchestrates the run; what it waits for (monitor), the split run (split_run), the
    namespaces (netns) and the processes (processes) live in modules of their own."""
    from pathlib import Path
    import agv_bringup.graph as graph
    assert len(Path(graph.__file__).read_text().splitlines()) <= 250


def test_the_recorder_waits_for_the_friction_estimate_only_when_it_is_estimated(tmp_path):
    """A graph with the estimator's friction estimate switched off must not wait for its writer
    (it came up never: 'links not matched ... /agv/friction_estimate writers 0/1')."""
    from pathlib import Path
    from agv_bringup.graph import GraphRun, RunOptions
    root = Path(__file__).resolve().parents[4]

    def needs_friction(**kw):
        run = GraphRun(RunOptions(manoeuvre="spin", bag=str(tmp_path / f"bag{len(kw)}"), quiet=True, **kw), root)
        return any(t == "/agv/friction_estimate" for t, _, _ in run.required_matches())

    assert needs_friction()
    assert not needs_friction(overrides={"estimator_node": {"friction_estimate": False}})


def test_realtime_runs_shed_late_samples_but_never_the_lead_in_and_lockstep_none(tmp_path):
    """A realtime run has the DIA shed a sample a period late, never one of the simulator's
    lead-in, whatever its length; a params file can turn shedding off; lockstep never sheds."""
    run = GraphRun(RunOptions(manoeuvre="lane_change", record=False, run_dir=str(tmp_path)), ROOT)
    assert run.params["dia_node"]["shed_late_samples"] == 0.0
    run = GraphRun(RunOptions(manoeuvre="lane_change", mode="realtime", record=False, run_dir=str(tmp_path)), ROOT)
    assert run.params["dia_node"]["shed_late_samples"] == 1.0
    assert run.params["dia_node"]["shed_after_samples"] == run.params["plant_sim_node"]["realtime_lead_in_samples"]
    f = params_file(tmp_path, "dia_node:\n  ros__parameters:\n    shed_late_samples: 0.0\n"
                              "plant_sim_node:\n  ros__parameters:\n    realtime_lead_in_samples: 20\n")
    run = GraphRun(RunOptions(manoeuvre="lane_change", mode="realtime", record=False, run_dir=str(tmp_path),
                              params_file=f), ROOT)
    assert run.params["dia_node"]["shed_late_samples"] == 0.0
    assert run.params["dia_node"]["shed_after_samples"] == 20


def test_a_realtime_run_has_the_trajectory_publish_ahead_and_the_dia_keep_what_it_sent(tmp_path):
    """Realtime: the trajectory publishes REALTIME_LOOKAHEAD_SAMPLES ahead and governs by the
    friction estimate one sample older than that (it has arrived by then), the DIA's readers keep
    those references on top of the realtime depth, every other loop node the realtime depth;
    lockstep keeps the packages' values (one sample ahead, the friction of two before)."""
    from agv_bringup.run_params import REALTIME_LOOKAHEAD_SAMPLES, REALTIME_READER_DEPTH
    for plant in ("sim", "bridge"):
        run = GraphRun(RunOptions(manoeuvre="lane_change", mode="realtime", plant=plant, record=False,
                                  run_dir=str(tmp_path)), ROOT)
        traj = run.params["trajectory_node"]
        assert REALTIME_LOOKAHEAD_SAMPLES > 1
        assert traj["lookahead_samples"] == REALTIME_LOOKAHEAD_SAMPLES
        assert traj["friction_delay_samples"] == traj["lookahead_samples"] + 1
        assert run.params["dia_node"]["reader_depth"] == REALTIME_READER_DEPTH + REALTIME_LOOKAHEAD_SAMPLES
        assert run.params["estimator_node"]["reader_depth"] == REALTIME_READER_DEPTH
    run = GraphRun(RunOptions(manoeuvre="lane_change", record=False, run_dir=str(tmp_path)), ROOT)
    traj = run.params["trajectory_node"]
    assert (traj["lookahead_samples"], traj["friction_delay_samples"], run.params["dia_node"]["reader_depth"]) == \
        (1, 2, 0)


def test_only_a_realtime_emulated_vehicle_moves_on_without_sync(tmp_path):
    """Realtime: the emulated vehicle does not wait for a bridge that stopped sending SYNC (it
    rolls on, and its drives brake it); lockstep: it steps on SYNC only."""
    run = GraphRun(RunOptions(manoeuvre="lane_change", plant="bridge", record=False, run_dir=str(tmp_path)), ROOT)
    assert run.params["vehicle_emulator"]["free_run_after"] == 0.0
    run = GraphRun(RunOptions(manoeuvre="lane_change", plant="bridge", mode="realtime", record=False,
                              run_dir=str(tmp_path)), ROOT)
    assert run.params["vehicle_emulator"]["free_run_after"] == EMULATOR_FREE_RUN_AFTER_S > 0.0


def test_the_idle_cpus_poll_only_in_realtime_and_a_required_poll_that_cannot_be_had_fails(tmp_path, monkeypatch):
    """--cpu-idle: auto asks for polling with SCHED_FIFO in realtime only, sleep never; poll
    without the permission is an error naming the device, auto then says the CPUs sleep."""
    import agv_bringup.processes as processes
    asked = []

    def fake_hold(latency_us):
        asked.append(latency_us)
        return None, "/dev/cpu_dma_latency: Permission denied"
    monkeypatch.setattr(processes, "hold_cpu_wake_latency", fake_hold)
    monkeypatch.setattr(processes, "on_virtual_machine", lambda: False)
    run = GraphRun(RunOptions(manoeuvre="lane_change", record=False, run_dir=str(tmp_path), quiet=True), ROOT)
    keep = run.processes.keep_cpus_awake
    assert keep("auto", "lockstep", True) is None and asked == []
    assert keep("sleep", "realtime", True) is None and asked == []
    assert keep("auto", "realtime", False) is None and asked == []           # auto without SCHED_FIFO
    assert keep("auto", "realtime", True) is None and asked == [0]            # asked, refused: the CPUs sleep
    monkeypatch.setattr(processes, "on_virtual_machine", lambda: True)
    assert keep("auto", "realtime", True) is None and asked == [0]            # a VM: auto does not ask
    with pytest.raises(RunError, match="cpu_dma_latency"):
        keep("poll", "realtime", True)                                        # poll asks on a VM too
    with pytest.raises(RunError, match="realtime"):
        RunOptions(manoeuvre="lane_change", cpu_idle="poll")


@pytest.mark.parametrize("entry,said", [
    ("drive_fault:drive_9X@3", "drive_fault takes a drive, not 'drive_9X'"),
    ("frame_loss:1.5@1", "frame loss probability 1.5 must be within [0, 1]"),
    ("bus_off:-1@2", "bus-off duration -1 s must be within (0, 60] s"),
])
def test_a_fault_the_emulated_vehicle_cannot_take_is_refused_before_any_node_starts(tmp_path, entry, said):
    """These three ran: the emulator met the entry at its sample time, the CAN library logged it,
    and the run completed without the fault, 3 samples missing in its bag."""
    with pytest.raises(RunError) as refused:
        GraphRun(RunOptions(manoeuvre="lane_change", record=False, run_dir=str(tmp_path), plant="bridge",
                            inject=("frame_loss:0.01@0", entry)), ROOT)
    assert str(refused.value).startswith(f"--inject: fault '{entry}': {said}"), refused.value
    assert not list(tmp_path.glob("*.log"))


def test_the_vehicles_can_configuration_reaches_the_bridge_and_the_emulated_vehicle(tmp_path):
    """--bridge-params: the steer zeros and node ids of the user's file (steer-zero writes one) go
    to the bridge and to the emulator behind it; refused without the bridge or when not there."""
    import sys
    from agv_hw_bridge.can_config import default_config_path, write_changed_config

    def zero_steer_1l(raw):
        raw["drives"]["steer_1L"]["zero_position_counts"] = 1000
    mine = write_changed_config(tmp_path / "my_vehicle_can.yaml", zero_steer_1l)
    run = GraphRun(RunOptions(manoeuvre="lane_change", record=False, run_dir=str(tmp_path), plant="bridge",
                              bridge_params=mine), ROOT)
    assert run.params["hw_bridge_node"]["bridge_params_file"] == mine
    assert run.params["vehicle_emulator"]["bridge_params_file"] == mine
    default = GraphRun(RunOptions(manoeuvre="lane_change", record=False, run_dir=str(tmp_path), plant="bridge"), ROOT)
    assert default.params["hw_bridge_node"].get("bridge_params_file", "") in ("", str(default_config_path()))
    with pytest.raises(RunError, match="--bridge-params is the hardware bridge's CAN configuration: --plant bridge"):
        RunOptions(manoeuvre="lane_change", bridge_params=mine)
    sys.path.insert(0, str(ROOT / "scripts"))
    import agv_run
    with pytest.raises(RunError, match=r"^--bridge-params /nonexistent/can.yaml: no such file$"):
        agv_run.options_from_args(agv_run.parser().parse_args(
            ["lane_change", "--plant", "bridge", "--bridge-params", "/nonexistent/can.yaml"]))
    opts = agv_run.options_from_args(agv_run.parser().parse_args(
        ["lane_change", "--plant", "bridge", "--bridge-params", mine]))
    assert opts.bridge_params == mine


def test_a_params_file_naming_another_can_configuration_gets_that_vehicles_buses(tmp_path):
    """--params with hw_bridge_node.bridge_params_file of a vehicle whose buses are named by axle
    (front, rear): the run's bus pair is wired after the file was read, so the bridge and the
    emulator get front= and rear= channels of the run's own and the emulator emulates that vehicle;
    a can_channels the file sets itself is kept as it is, and goes to the emulator too."""
    import yaml
    from agv_hw_bridge.can_config import write_changed_config

    def by_axle(cfg):
        cfg["buses"] = {"front": cfg["buses"]["traction"], "rear": cfg["buses"]["steer"]}
        for drive in cfg["drives"].values():
            drive["bus"] = {"traction": "front", "steer": "rear"}[drive["bus"]]
        cfg["sensors"] = {"imu": "front", "magnet_grid": "rear"}
    axles = write_changed_config(tmp_path / "axles.yaml", by_axle)

    def run_with(bridge_values: dict):
        file = tmp_path / "params.yaml"
        file.write_text(yaml.safe_dump({"hw_bridge_node": {"ros__parameters": bridge_values}}))
        return GraphRun(RunOptions(manoeuvre="lane_change", record=False, run_dir=str(tmp_path / "run"),
                                   plant="bridge", params_file=str(file)), ROOT).params
    params = run_with({"bridge_params_file": axles})
    bridge, emulator = params["hw_bridge_node"], params["vehicle_emulator"]
    assert {entry.partition("=")[0] for entry in bridge["can_channels"]} == {"front", "rear"}, bridge["can_channels"]
    assert emulator["can_channels"] == bridge["can_channels"]
    assert emulator["bridge_params_file"] == axles
    mine = ["front=239.74.163.9:47000", "rear=239.74.163.9:47001"]
    params = run_with({"bridge_params_file": axles, "can_channels": mine})
    assert params["hw_bridge_node"]["can_channels"] == mine and params["vehicle_emulator"]["can_channels"] == mine


def test_a_bus_channel_the_bridge_could_not_open_is_refused_before_any_node_starts(tmp_path):
    with pytest.raises(RunError, match=r"^bus traction: udp_multicast channel '239.1.1.1:70000' must be"):
        GraphRun(RunOptions(manoeuvre="lane_change", record=False, run_dir=str(tmp_path), plant="bridge",
                            can_channels=("traction=239.1.1.1:70000",)), ROOT)
    assert not list(tmp_path.glob("*.log"))
