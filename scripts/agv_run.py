#!/usr/bin/env python3
"""scripts/agv run: the closed loop as a node graph (one process per node) on one manoeuvre."""

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def parser(prog="scripts/agv run"):
    from agv_trajectory.manoeuvres import MANOEUVRES
    ap = argparse.ArgumentParser(prog=prog, description="Run the ATS/AGV node graph on a manoeuvre.")
    ap.add_argument("manoeuvre", help=f"a library manoeuvre ({', '.join(sorted(MANOEUVRES))}) or a CSV file "
                                      "with columns t,x,y,psi")
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("--open-loop", action="store_true", help="DIA as pure feedforward (no tracking feedback)")
    ap.add_argument("--no-slip-compensation", action="store_true")
    ap.add_argument("--plant-mu", default="1.0", metavar="SPEC",
                    help="plant friction relative to the tyre model: MU (every wheel) or MU1L,MU1R,MU2L,MU2R, "
                         "then optionally ;PATCH;... with each PATCH "
                         "X0,X1,Y0,Y1=MU[@T0,T1] a floor rectangle (world frame, m) of its own friction, "
                         "optionally from T0 to T1 (sim time, s); e.g. '1.0;10,16,-3,6=0.6'")
    ap.add_argument("--params", default="", help="ROS 2 params file keyed by node name (or /**)")
    ap.add_argument("--bag", default="", help="bag directory (default bags/<time>_<manoeuvre>)")
    ap.add_argument("--run-dir", default="", metavar="DIR",
                    help="the run folder: logs, parameters, plots (default runs/<time>_<manoeuvre>)")
    ap.add_argument("--no-record", action="store_true")
    ap.add_argument("--no-plot", action="store_true",
                    help="do not write the standard plots (PNG) of the bag into the run folder")
    ap.add_argument("--force", action="store_true", help="overwrite an existing bag directory")
    ap.add_argument("--settle", type=float, default=1.0, help="seconds after the manoeuvre's end")
    ap.add_argument("--plant", choices=("sim", "bridge"), default="sim",
                    help="sim: the simulator node; bridge: the CANopen hardware bridge with the vehicle "
                         "emulator behind it on a CAN bus (udp_multicast)")
    ap.add_argument("--inject", action="append", default=[], metavar="FAULT@T",
                    help="--plant bridge: a fault the emulator injects at sample time T: drive_fault:WHEEL, "
                         "drive_disabled:WHEEL (safe torque off), drive_reboot:WHEEL, heartbeat_loss:WHEEL, "
                         "frame_loss:P, bus_off:SECONDS[:BUS], bit_errors:P[:BUS] (error frames the bus "
                         "recovers from), sensor_freeze:imu|magnet_grid "
                         "(WHEEL a drive such as drive_2R or steer_1L); repeatable")
    ap.add_argument("--no-emulator", action="store_true",
                    help="--plant bridge: a real vehicle is on the bus (no emulator, no ground truth)")
    ap.add_argument("--can-interface", choices=("udp_multicast", "socketcan"), default="udp_multicast",
                    help="--plant bridge: python-can interface (socketcan on a vehicle)")
    ap.add_argument("--can-channel", action="append", default=[], metavar="BUS=CHANNEL",
                    help="--plant bridge: the channel of a bus, e.g. traction=can0, or on udp_multicast "
                         "traction=GROUP:PORT[@INTERFACE] (repeatable; default: a udp_multicast pair of the "
                         "run's own on this host, or the CAN configuration's with --no-emulator)")
    ap.add_argument("--bridge-params", default="", metavar="FILE.yaml",
                    help="--plant bridge: the vehicle's CAN configuration (node ids, buses, scaling, steer "
                         "zeros; default: agv_hw_bridge's config/ats_agv_can.yaml), for the bridge and the "
                         "emulated vehicle alike")
    ap.add_argument("--layout", choices=("separate", "chain", "composed", "bridge_chain"), default=None,
                    help="the processes: chain (the default) = the control chain (estimator, DIA, servos) in "
                         "one process, the topics between them handed over by a direct call, the simulator, "
                         "the trajectory and the recorder in their own; separate = one per node (the default "
                         "with --split and --measure-hops); composed = every node in one process; "
                         "bridge_chain (the default with --plant bridge --mode realtime) = the hardware bridge "
                         "in the chain's process too, the joint states and the command handed over by a direct "
                         "call. Lockstep results are the same to the bit in every layout")
    ap.add_argument("--composed", action="store_true", help="the same as --layout composed")
    ap.add_argument("--split", action="store_true",
                    help="two hosts: the vehicle computer (plant, estimator, servos) and the desk computer "
                         "(trajectory, DIA, recorder) in two network namespaces joined by a veth pair, with "
                         "DDS discovery on that subnet; reports the per-hop latency across the link (needs root)")
    ap.add_argument("--measure-hops", action="store_true",
                    help="report the per-hop DDS latency of every subscription (on with --split)")
    ap.add_argument("--rate", type=float, default=0.0, metavar="HZ",
                    help="the loop's sample rate (default: the vehicle parameters', 400 Hz); every node "
                         "gets the vehicle parameters at this rate and derives its design from it")
    ap.add_argument("--scheduling", choices=("auto", "realtime", "default"), default="auto",
                    help="nodes under SCHED_FIFO (plant, estimator, DIA, servos; the trajectory and then the "
                         "recorder below them), the critical path pinned to the CPUs in turn: auto = when "
                         "permitted (root or CAP_SYS_NICE), realtime = required, default = never")
    ap.add_argument("--cpu-idle", choices=("auto", "poll", "sleep"), default="auto",
                    help="--mode realtime: idle CPUs poll instead of sleeping while the run lasts (a PM QoS "
                         "wake-up latency of 0 us on /dev/cpu_dma_latency): auto = with SCHED_FIFO, when "
                         "permitted (root), but not on a virtual machine (its host takes a polling vCPU "
                         "away), poll = required (a VM whose host is busy), sleep = never")
    return ap


def options_from_args(args):
    from agv_bringup.graph import RunError, RunOptions
    from agv_trajectory.manoeuvres import MANOEUVRES
    target = args.manoeuvre
    csv = ""
    if target.endswith(".csv") or Path(target).exists():
        if not Path(target).is_file():
            raise RunError(f"CSV file {target}: no such file")
        csv = target
    elif target not in MANOEUVRES:
        raise RunError(f"unknown manoeuvre '{target}'; known manoeuvres: {', '.join(sorted(MANOEUVRES))}")
    base, *patches = args.plant_mu.split(";")
    try:
        wheel_mu = [float(v) for v in base.split(",")]
    except ValueError:
        raise RunError(f"--plant-mu '{args.plant_mu}': the first item must be a number or four "
                       "(MU or MU1L,MU1R,MU2L,MU2R;PATCH;...)") from None
    if len(wheel_mu) not in (1, 4) or not all(0.05 <= mu <= 3.0 for mu in wheel_mu):
        raise RunError(f"--plant-mu {base}: one value or four [1L, 1R, 2L, 2R], each within [0.05, 3]")
    plant_mu = wheel_mu[0] if len(wheel_mu) == 1 else tuple(wheel_mu)
    if not 0.0 <= args.settle <= 60.0:
        raise RunError(f"--settle {args.settle} must be within [0, 60] s")
    if args.params and not Path(args.params).is_file():
        raise RunError(f"--params {args.params}: no such file")
    from agv_hw_bridge.can_config import config_files_problem
    problem = config_files_problem(args.bridge_params, None, emulator=not args.no_emulator)
    if problem:
        raise RunError(problem)
    return RunOptions(manoeuvre=target if not csv else "", csv_path=csv, mode=args.mode,
                      closed_loop=not args.open_loop, slip_compensation=not args.no_slip_compensation,
                      plant_mu=plant_mu, floor_patches=tuple(p for p in patches if p), params_file=args.params,
                      bag=args.bag, record=not args.no_record,
                      force=args.force, settle=args.settle, layout=layout_of(args),
                      scheduling=args.scheduling, cpu_idle=args.cpu_idle, plant=args.plant, inject=tuple(args.inject),
                      emulator=not args.no_emulator, can_interface=args.can_interface,
                      can_channels=tuple(args.can_channel), bridge_params=args.bridge_params,
                      split=args.split, measure_hops=args.measure_hops,
                      rate=args.rate, run_dir=args.run_dir)


def layout_of(args) -> str:
    """The processes of a run: --composed, --layout, or the control chain in one process unless the
    run measures the DDS hops between the nodes (--split, --measure-hops: one process per node);
    a realtime run of the hardware bridge has the bridge in the chain's process too."""
    if args.composed:
        return "composed"
    if args.layout:
        return args.layout
    if args.split or args.measure_hops:
        return "separate"
    return "bridge_chain" if args.plant == "bridge" and args.mode == "realtime" else "chain"


LAYOUT_TEXT = {"separate": ", one process per node", "chain": ", control chain in one process",
               "composed": ", composed (one process)", "bridge_chain": ", the bridge and the control chain in one process"}
REALTIME_TOLERANCE = 0.001   # a realtime run with more samples late, missing or skipped completed with faults


def vehicle_side_losses(plant_counts: dict) -> str:
    """What the vehicle side did not publish, as the bag's missing row says it."""
    parts = []
    if int(plant_counts.get("missing_magnet", 0)):
        parts.append("magnet-grid fixes lost on the CAN bus")
    if int(plant_counts.get("unpublished", 0)):
        parts.append(f"{plant_counts['unpublished']} samples stepped on a late realtime tick (counted late)")
    slots, unanswered = int(plant_counts.get("unsynced_slots", 0)), int(plant_counts.get("unanswered", 0))
    if slots:
        parts.append(f"{slots} sample slot{'s' * (slots != 1)} without a SYNC (counted skipped)")
    if unanswered:
        parts.append(f"{unanswered} sample{'s' * (unanswered != 1)} the control chain did not answer (counted missing)")
    withheld = int(plant_counts.get("withheld", 0))
    if withheld:
        parts.append(f"{withheld} joint state{'s' * (withheld != 1)} withheld (a drive silent for more than 2 samples)")
    return ", ".join(parts)


def run_and_report(opts, title="run", plot_failed_timing=False):
    """Run the graph and print its summary; returns (result, figures, problems): ``problems`` lists
    what went wrong in a run that completed (safe holds, samples missing in the bag). With
    ``plot_failed_timing`` a failed realtime run still plots its per-sample timing."""
    from agv_bringup.graph import GraphRun, RunError
    from agv_bringup import metrics
    from agv_bringup.procstat import machine_speed
    from agv_dia.deviation import DeviationLimits
    from agv_bringup.run_params import TIMING_LOG
    from agv_common.latency import load_timeline
    run = GraphRun(opts, ROOT)
    # realtime: how fast the machine is around the run (a slow host slows the vCPUs without steal)
    speed_before = machine_speed() if opts.mode == "realtime" else None
    try:
        result = run.run()
    except RunError:
        if opts.mode == "realtime" and plot_failed_timing:
            plot_timing(Path(run.run_dir))          # a failed realtime run: the timing shows where it began
        raise
    problems = []
    if result["safe_holds"]:
        problems.append("safe holds: " + ", ".join(f"{n} {k}" for n, k in result["safe_holds"].items()))
    if result.get("latched_stop"):
        problems.append(result["latched_stop"])
    rows = [("manoeuvre", run.trajectory.name),
            ("mode", opts.mode + LAYOUT_TEXT[opts.layout]
             + (", SCHED_FIFO, critical path pinned" if run.realtime else "")
             + (", idle CPUs polling" if result.get("cpu_polling") else "")),
            ("simulated / wall time", f"{result['sim_time']:.2f} s / {result['wall']:.2f} s"),
            ("real-time factor", f"{result['rtf']:.2f}"),
            ("CPU time taken by the host (steal)", f"{100 * result['steal']:.0f} % of the machine's CPU time"),
            *([("machine speed (a loop of 10^7 additions)", f"{speed_before:.2f} s before, {machine_speed():.2f} s after "
                "(the longer, the slower the machine)")] if speed_before is not None else []),
            ("CPU per node (share of one core)", ", ".join(f"{n.replace('_node', '')} {100 * c:.0f} %"
                                                          for n, c in result["cpu_share"].items()))]
    figures, log = {}, None
    if result["bag"]:
        log = metrics.aligned(metrics.series_from_bag(result["bag"]))
        figures = metrics.summary(log, stopped_at_s=result.get("latched_stop_at_s"))
        rep = metrics.recorder_report(result["bag"])
        received = sum(r["received"] for r in rep.values())
        plant_counts = result.get("plant_counts", {})
        unexplained, never_published = metrics.bag_losses(rep, plant_counts)
        missing = unexplained + never_published
        if unexplained:
            problems.append(f"{unexplained} samples missing in the bag (lost, or not published by a node)")
        # further off its path than the DIA's default deviation limit: completed with faults, also
        # when a run's files set the stop off
        off_path_m = DeviationLimits().position
        if figures["max_cross_track_error_m"] > off_path_m:
            problems.append(f"the vehicle went {figures['max_cross_track_error_m']:.2f} m off its path "
                            f"(more than {off_path_m} m)")
        until = (f" (until the latched stop at t = {figures['tracked_until_s']:.4f} s)"
                 if "tracked_until_s" in figures else "")
        rows += [(f"max / RMS position error{until}", f"{figures['max_position_error_m']:.3f} / "
                                                      f"{figures['rms_position_error_m']:.3f} m"),
                 (f"max / RMS yaw error{until}", f"{figures['max_yaw_error_deg']:.2f} / "
                                                 f"{figures['rms_yaw_error_deg']:.2f} deg"),
                 *([("  ... after the stop (stopping, the reference on)",
                     f"{figures['max_position_error_after_stop_m']:.3f} m behind its reference at most")]
                   if until else []),
                 ("max |side slip beta|", f"{figures['max_side_slip_deg']:.2f} deg"),
                 ("max cross-track error (to the path)", f"{figures['max_cross_track_error_m']:.3f} m"),
                 ("time lost to the governor", f"{figures.get('reference_lag_s', 0.0):.2f} s"),
                 ("peak |kappa| (tyre peak)", f"{figures.get('max_kappa', 0):.4f} ({figures.get('kappa_peak', 0.06):.2f})"),
                 ("peak |alpha| (tyre peak)", f"{figures.get('max_alpha_deg', 0):.2f} deg ({figures.get('alpha_peak_deg', 7):.1f} deg)"),
                 ("DIA model error p1/p2/yaw", metrics.model_error_text(figures.get("dia_model_error_max", []),
                                                                      figures.get("dia_model_error_pct", []))),
                 ("  ... where U is not saturated",
                  metrics.model_error_text(figures.get("dia_model_error_max_unsaturated", []),
                                           figures.get("dia_model_error_pct_unsaturated", []))
                  + f" ({figures.get('dia_saturated_pct', 0):.1f} % of samples saturated)"),
                 ("DIA solve time p50 / p99", f"{figures.get('dia_solve_us_p50', 0):.0f} / {figures.get('dia_solve_us_p99', 0):.0f} us"),
                 ("estimator RMS position error", f"{100 * figures.get('estimate_rms_position_error_m', 0):.2f} cm"),
                 ("recorded messages (missing)", f"{received} ({missing}"
                  + (f"; {never_published} never published: {vehicle_side_losses(plant_counts)})"
                     if never_published else ")")),
                 ("bag", result["bag"])]
    rows.append(("run folder (logs, params)", result["run_dir"]))
    if opts.plant == "bridge":
        c = result.get("plant_counts", {})
        rows.append(("CAN: answers missing / withheld", f"{c.get('missing_answers', '?')} drive answers, "
                     f"{c.get('missing_imu', '?')} IMU frames / {c.get('withheld', '?')} joint states"))
        rows.append(("CAN: error frames recovered from", f"{c.get('bus_disturbances', '?')} (no stop; a failed bus "
                     "latches)"))
        rows.append(("SYNC to command p50 / p99", f"{c.get('sync_to_command_p50_us', '?')} / "
                     f"{c.get('sync_to_command_p99_us', '?')} us"))
    if opts.mode == "realtime":
        c = result.get("plant_counts", {})
        rt = metrics.realtime_samples(c)
        if opts.plant == "sim":
            rows.append(("samples late / missing / skipped", f"{c.get('late', '?')} / {c.get('missing', '?')} / "
                         f"{c.get('overruns', '?')} of {rt['steps']} ({rt['off_pct']:.2f} %)"))
            rows.append(("command latency p50 / p99 / max", f"{c.get('command_latency_p50_us', '?')} / "
                         f"{c.get('command_latency_p99_us', '?')} / {c.get('command_latency_max_us', '?')} us "
                         "(sensors out to the command back, at the simulator)"))
        else:
            rows.append(("commands late / missing / slots skipped", f"{c.get('late', '?')} / {c.get('missing', '?')} / "
                         f"{c.get('overruns', '?')} of {rt['steps']} samples ({rt['off_pct']:.2f} %; late: written "
                         "after the next SYNC; skipped: no SYNC in the slot)"))
        timing = Path(result["run_dir"]) / TIMING_LOG
        if timing.exists():
            from agv_bringup import timeline
            tl = load_timeline(timing)
            f = timeline.figures(tl)
            if opts.plant != "sim" and f["vehicle_p50_us"] >= 0:
                rows.append(("  ... SYNC to joint states / to command", f"p50 {f['vehicle_p50_us']} / "
                             f"{f['chain_p50_us']} us, p99 {f['vehicle_p99_us']} / {f['chain_p99_us']} us "
                             "(the drives' answers, then the control chain)"))
            if f["late"]:
                rows.append(("late episodes", f"{timeline.episodes_text(f)} (RT budget {timeline.rt_throttle_budget()})"))
            work = timeline.work_rate_of_run(tl, log)     # None without late or unanswered samples
            if work is not None:
                rows.append(("DIA time per Newton iteration", timeline.work_rate_text(work)))
            rows.append(("per-sample timing", str(timing)))
        if rt["off"] > REALTIME_TOLERANCE * rt["steps"]:
            problems.append(f"{rt['off']} of {rt['steps']} samples late, missing or skipped "
                            f"(more than {100 * REALTIME_TOLERANCE:.1f} %)")
    if result.get("split"):
        rows.append(("hosts (network namespaces)", ", ".join(f"{h} {dev} {addr}" for h, (dev, addr)
                                                             in result["split"].items())))
    for hop in result.get("hops", []):
        rows.append((f"hop {hop.topic} -> {hop.subscriber.replace('_node', '')}",
                     f"p50 {hop.p50_us:.0f} / p99 {hop.p99_us:.0f} / max {hop.max_us:.0f} us"
                     + (" (across the link)" if hop.crosses_link else "")))
    rows.append(("verdict", "; ".join(problems) if problems else "clean: no safe hold, no sample missing"))
    metrics.print_table(title, rows)
    return result, figures, problems


def plot_timing(run_dir: Path) -> None:
    """plots/realtime_timing.png of a realtime run's per-sample timing, when the run wrote one."""
    from agv_bringup import timeline
    from agv_bringup.run_params import TIMING_LOG
    timing = run_dir / TIMING_LOG
    if timing.exists():
        try:
            print(f"[agv run] realtime timing plot {timeline.plot(timing, run_dir / 'plots' / 'realtime_timing.png')}")
        except (OSError, ValueError, KeyError) as exc:
            print(f"[agv run] the realtime timing in {timing} could not be plotted: {exc}", file=sys.stderr)


def main(argv=None):
    """Exit status: 0 a clean run, 1 a failed run (the last line says why), 3 a run that completed
    with safe holds or missing samples (the verdict row says which), 128 + N when signal N
    (SIGINT, SIGTERM) interrupted it."""
    from agv_bringup.graph import RunError, RunInterrupted
    args = parser().parse_args(argv)
    try:
        result, _, problems = run_and_report(options_from_args(args), plot_failed_timing=not args.no_plot)
        if result["bag"] and not args.no_plot:
            from agv_bringup.inspect_bag import plot
            out = Path(result["run_dir"]) / "plots"
            written = plot(result["bag"], out)
            print(f"[agv run] {len(written)} plots in {out}")
        if not args.no_plot:
            plot_timing(Path(result["run_dir"]))
    except RunInterrupted as exc:
        print(f"[agv run] INTERRUPTED: {exc}", file=sys.stderr)
        return 128 + exc.signum
    except RunError as exc:
        print(f"[agv run] ERROR: {exc}", file=sys.stderr)
        return 1
    if problems:
        print(f"[agv run] COMPLETED WITH FAULTS: {'; '.join(problems)}", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
