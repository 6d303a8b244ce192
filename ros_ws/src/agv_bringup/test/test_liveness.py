"""The runner's liveness judgement from heartbeats: a silent node, a node behind, a persistent
safe hold, lost control in realtime, and a healthy run that is left alone."""

from agv_bringup.liveness import ERROR, OK, WARN, LivenessMonitor, links_missing, parse_links

CHAIN = ["plant_sim_node", "estimator_node", "trajectory_node", "dia_node", "servo_node"]
NAMES = {"agv_plant_sim": "plant_sim_node", "agv_estimation": "estimator_node",
         "agv_trajectory": "trajectory_node", "agv_dia": "dia_node", "agv_servos": "servo_node"}
STATUS = {v: k for k, v in NAMES.items()}
DT = 0.0025


class Clock:
    t = 100.0

    def __call__(self):
        return self.t


def monitor(lockstep=True):
    """A monitor that has seen every node once at t = 0 and started judging."""
    clock = Clock()
    m = LivenessMonitor(CHAIN, NAMES, lockstep, DT, stall_s=1.5, beat_timeout_s=1.0, clock=clock)
    beat(m, 0.0)
    m.start()
    return m, clock


def beat(m, sim, skip=(), level=OK, message="ok", behind=None, holds=None):
    m.on_status("agv_plant_sim", OK, "running", {"sim_time": str(sim), "progress_s": str(sim)})
    for node in CHAIN[1:]:
        if node in skip:
            continue
        progress = sim if node != behind else sim - 0.5
        values = {"progress_s": str(progress)}
        if holds and node in holds:
            values["safe_holds"] = str(holds[node])
        m.on_status(STATUS[node], level if node == behind else OK, message if node == behind else "ok", values)


def test_a_healthy_lockstep_run_is_left_alone():
    m, clock = monitor()
    for k in range(40):
        clock.t += 0.25
        beat(m, k * 0.3)
        assert m.check() is None


def test_a_stopped_node_is_named_within_two_seconds():
    m, clock = monitor()
    for k in range(4):
        clock.t += 0.25
        beat(m, 0.3 * (k + 1))
    found_at = None
    for k in range(12):            # the DIA stops; the simulator's time stands still
        clock.t += 0.25
        beat(m, 1.2, skip=("dia_node",))
        reason = m.check()
        if reason:
            found_at = (k + 1) * 0.25
            break
    assert found_at is not None and found_at <= 2.0
    assert "dia_node is not responding" in reason


def test_a_lockstep_stall_is_dated_from_the_last_step_not_from_its_news():
    """The simulator's last step came 0.24 s before the heartbeat that reported it (its
    progress_age_s): the stall time runs from the step, so the run fails 1.5 s after it and not
    1.74 s after; a heartbeat with no age (an older node) dates it at its arrival."""
    for age, fails_after in ((0.24, 1.5), (None, 1.74)):
        m, clock = monitor()
        clock.t += 0.25
        step_wall = clock.t - 0.24
        values = {"sim_time": "0.3", "progress_s": "0.3"}
        if age is not None:
            values["progress_age_s"] = f"{age:.3f}"
        m.on_status("agv_plant_sim", OK, "running", values)
        t0 = clock.t
        while clock.t - step_wall < fails_after - 0.02:
            clock.t += 0.01
            for node in CHAIN[1:]:
                m.on_status(STATUS[node], OK, "ok", {"progress_s": "0.3"})
            later = {"sim_time": "0.3", "progress_s": "0.3"}
            if age is not None:
                later["progress_age_s"] = f"{clock.t - step_wall:.3f}"
            m.on_status("agv_plant_sim", OK, "running", later)
            assert m.check() is None, (age, clock.t - t0)
        clock.t = step_wall + fails_after + 0.02
        assert m.check() is not None and "no progress in lockstep" in m.check()


def test_a_node_that_rejects_its_inputs_is_named_with_its_message():
    m, clock = monitor()
    reason = None
    for k in range(8):
        clock.t += 0.25
        beat(m, 0.5, behind="servo_node", level=2, message="wheel references rejected: kappa 1e30")
        reason = m.check() or reason
        if reason:
            break
    assert reason and "servo_node makes no progress" in reason and "kappa 1e30" in reason


def test_a_crawl_of_one_sample_per_timeout_is_a_stall():
    m, clock = monitor()
    sim = 0.0
    reason = None
    for k in range(10):
        clock.t += 0.25
        sim += DT / 2.0                 # a sample every half second: far below 10 per 1.5 s
        beat(m, sim)
        reason = m.check() or reason
    assert reason and "no progress in lockstep" in reason


def test_a_safe_hold_that_does_not_recover_fails_the_run():
    m, clock = monitor()
    reason = None
    for k in range(10):
        clock.t += 0.25
        beat(m, 0.3 * k, holds={"dia_node": 10 * (k + 1)}, behind=None)
        m.on_status("agv_dia", ERROR, "safe hold: reference speed 1e3 m/s", {"safe_holds": str(10 * (k + 1)),
                                                                             "progress_s": str(0.3 * k)})
        reason = m.check() or reason
    assert reason and "dia_node has been in its safe hold" in reason
    assert m.holds() == {"dia_node": 100}


def test_safe_holds_that_stopped_rising_under_a_latched_stop_do_not_fail_the_run():
    """A realtime bridge run: the DIA made 32 safe holds at the start, then latched its deviation
    stop, which keeps its status at ERROR. The holds no longer rise, so the run is not failed as
    "in its safe hold" (it was, 1.5 s later, before)."""
    m, clock = monitor()
    for k in range(3):
        clock.t += 0.25
        beat(m, 0.3 * k)
        m.on_status("agv_dia", ERROR, "safe hold: state estimate missing or stale",
                    {"safe_holds": str(10 * (k + 1)), "progress_s": str(0.3 * k)})
    reasons = []
    for k in range(3, 12):
        clock.t += 0.25
        beat(m, 0.3 * k)
        m.on_status("agv_dia", ERROR, "deviation stop latched: tracking deviation: position 0.537 m",
                    {"safe_holds": "30", "progress_s": str(0.3 * k), "latched": "tracking deviation"})
        reasons.append(m.check())
    assert reasons == [None] * 9, reasons


def test_realtime_lost_control_is_reported_with_the_culprit():
    m, clock = monitor(lockstep=False)
    clock.t += 0.25
    beat(m, 0.25)
    m.on_status("agv_servos", OK, "tracking", {"progress_s": "0.25"})
    m.on_status("agv_plant_sim", ERROR, "controlled stop: no valid command for 4 samples", {"sim_time": "0.26"})
    reason = None
    for k in range(8):
        clock.t += 0.25
        m.on_status("agv_plant_sim", ERROR, "controlled stop: no valid command for 4 samples",
                    {"sim_time": str(0.26 + 0.25 * k)})
        for node in ("estimator_node", "trajectory_node", "dia_node"):
            m.on_status(STATUS[node], OK, "ok", {"progress_s": str(0.26 + 0.25 * k)})
        reason = m.check() or reason
        if reason:
            break
    assert reason and "lost control" in reason and "servo_node" in reason


def test_links_are_parsed_and_unmatched_ones_found():
    links = {"plant_sim_node": parse_links("/agv/imu>2,/agv/actuator_command<1,/clock>1"),
             "estimator_node": parse_links("/agv/imu<1,/agv/state_estimate>0")}
    required = [("/agv/imu", 1, 2), ("/agv/state_estimate", 1, 2), ("/agv/actuator_command", 1, 1)]
    assert links_missing(links, required) == [("estimator_node", "/agv/state_estimate", "readers 0/2")]
    assert WARN == 1


def test_progress_on_the_heartbeats_counts_while_the_status_lags():
    """The simulator's status (sim_time) comes at 1 Hz and may lag when it is busy; its heartbeats
    carry progress_s at 4 Hz. A run whose status says t = 0.0025 s for 2 s while the heartbeats
    advance is making progress (a fresh clone's first run was failed so)."""
    m, clock = monitor()
    for i in range(1, 9):                   # 2 s of heartbeats, 0.25 s apart
        clock.t += 0.25
        m.on_status("agv_plant_sim", OK, "running", {"sim_time": "0.0025", "progress_s": str(0.1 * i)})
        for node in CHAIN[1:]:
            m.on_status(STATUS[node], OK, "ok", {"progress_s": str(0.1 * i)})
        assert m.check() is None, (clock.t, m.check())
    assert abs(m.sim_time - 0.8) < 1e-9


def test_latched_stops_are_named_vehicle_first_and_a_release_clears_them():
    """The bridge's e-stop latch reports itself as the vehicle's; the DIA's deviation stop is named
    by its node. A released latch (``latched`` reported empty) is no longer named."""
    m, clock = monitor()
    assert m.latched_stop() is None
    m.on_status("agv_dia", ERROR, "deviation stop latched: tracking deviation: yaw",
                {"latched": "tracking deviation: yaw 10.5 deg off the reference", "latched_at": "3.3425"})
    assert m.latched_stop() == ("dia_node: latched stop: tracking deviation: yaw 10.5 deg off the reference "
                                "(detected at t = 3.3425 s)")
    m.on_status("agv_plant_sim", ERROR, "latched", {"latched": "drive_2R in FAULT", "latched_at": "3.5"})
    assert m.latched_stop().startswith("latched stop: drive_2R in FAULT (detected at t = 3.5000 s); dia_node: ")
    m.on_status("agv_dia", OK, "deviation stop released", {"latched": "", "latched_at": "-1.0"})
    assert m.latched_stop() == "latched stop: drive_2R in FAULT (detected at t = 3.5000 s)"
