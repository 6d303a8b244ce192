"""The evaluation against the report: the manoeuvre set in closed and open loop, with and without
slip compensation, nominal and +-30 % plant friction, on the in-process runner (the same cores as the
graph, which agrees with it sample by sample); writes docs/results.md with tables and figures."""

from __future__ import annotations

import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agv_common.supervision import die_with_parent

MATRIX = ("lane_change", "j_turn", "eight_track", "eight_track_25")
NOMINAL_ONLY = ("straight", "crab", "spin", "translate_and_yaw", "j_turn_experiment", "eight_track_experiment")
# A case variant: the steer servo as the report had it (no feedforward of the reference's rate). The
# report's figure for the lateral slip compensation compares allocations behind that servo, which
# lags a turning steer reference; this stack's servo does not, and gains less from the compensation.
REPORT_SERVO = "report servo"


def run_case(case):
    from agv_bringup.closed_loop import ClosedLoop, LoopConfig
    from agv_bringup.metrics import allocation_error_in, summary
    from agv_dia.allocation import AllocationSettings
    from agv_dia.tracking import TrackingSettings
    from agv_plant_sim.plant import PlantSettings
    from agv_servos.servo import ServoSettings
    from agv_trajectory.manoeuvres import generate
    name, closed, slip, mu, lateral, *variant = case     # variant: (REPORT_SERVO,) or ()
    cfg = LoopConfig(plant=PlantSettings(mu_scale=(mu,) * 4),
                     allocation=AllocationSettings(slip_compensation=slip, lateral_compensation=lateral),
                     tracking=TrackingSettings(closed_loop=closed),
                     servo=ServoSettings(steer_rate_feedforward=REPORT_SERVO not in variant))
    t0 = time.perf_counter()
    trajectory = generate(name)
    log = ClosedLoop(trajectory, cfg).run()
    s = summary(log)
    if "turn_start" in trajectory.info:        # the turn-in: 0.1 s before it to 0.5 s after
        start = trajectory.info["turn_start"]
        s["turn_in_allocation_error_pct"] = allocation_error_in(log, start - 0.1, start + 0.5)
    s["wall_s"] = time.perf_counter() - t0
    s["lateral_response_s"] = lateral_response(log)
    s["reference_lateral_ramp_s"] = lateral_response(log, of_reference=True)
    return case, s, {k: log[k] for k in ("t", "ref_pose", "truth_pose")} if closed and mu == 1.0 else None


ADHESION = (("j_turn", "0.7"), ("eight_track_25", "0.7"), ("lane_change", "patch 0.6"),
            ("j_turn", "rear 0.7"), ("double_lane_change_45", "1.0"), ("j_turn", "1.0"))
FRICTION_PLOTS = (("j_turn", "0.7"), ("eight_track_25", "0.7"), ("lane_change", "patch 0.6"), ("j_turn", "rear 0.7"))


def floor_of(floor: str):
    """The plant of an adhesion case's floor: "0.7" everywhere, "rear 0.7" under the rear axle
    only (the front at 1.0), "patch 0.6" the lane change's patch."""
    from agv_plant_sim.plant import PlantSettings
    if floor.startswith("patch"):
        return PlantSettings(floor_patches=(lane_change_patch(),))
    if floor.startswith("rear"):
        mu = float(floor.split()[1])
        return PlantSettings(mu_scale=(1.0, 1.0, mu, mu))
    return PlantSettings(mu_scale=(float(floor),) * 4)


def lane_change_patch():
    """A mu 0.6 floor patch across the lane change's sideways move (its middle 60 % in x)."""
    from agv_plant_sim.plant import FloorPatch
    from agv_trajectory.manoeuvres import generate
    x = generate("lane_change").pose[:, 0]
    span = x.max() - x.min()
    return FloorPatch(x.min() + 0.2 * span, x.min() + 0.8 * span, -50.0, 50.0, 0.6)


def run_adhesion_case(case):
    """(manoeuvre, floor, protected): the controller told nothing about the floor; ``protected``
    runs the friction estimate and the reference governor (the defaults), otherwise both are off."""
    import dataclasses

    from agv_bringup.closed_loop import ClosedLoop, LoopConfig
    from agv_bringup.metrics import friction_settling, summary
    from agv_trajectory.governor import GovernorSettings
    from agv_trajectory.manoeuvres import generate
    name, floor, protected = case
    cfg = LoopConfig(plant=floor_of(floor), use_friction_estimate=protected,
                     governor=dataclasses.replace(GovernorSettings(), enabled=protected))
    log = ClosedLoop(generate(name), cfg).run()
    s = summary(log)
    s["max_kappa_abs"] = float(np.abs(log["kappa"]).max())
    if not floor.startswith("patch"):
        s.update(friction_settling(log))
    trace = {k: log[k] for k in ("t", "friction_estimate", "axle_friction_estimate", "plant_mu", "reference_lag")}
    return case, s, trace


def lateral_response(log, of_reference: bool = False) -> float:
    """Time from the start of the reference's lateral acceleration to 90 % of its peak reached by
    the vehicle (centripetal acceleration speed * yaw-rate-of-path from ground truth), or with
    ``of_reference`` by the reference itself."""
    ref = log["accel_reference"][:, 1]
    if np.abs(ref).max() < 1.0:
        return float("nan")
    peak = np.abs(ref).max()
    start = np.argmax(np.abs(ref) > 0.02 * peak)
    if of_reference:
        a_lat = ref
    else:
        vx, vy, r = log["truth_twist"].T
        speed = np.hypot(vx, vy)
        # Lateral acceleration normal to the velocity, from the truth: v * (heading rate of velocity).
        course = np.unwrap(log["truth_pose"][:, 2] + np.arctan2(vy, np.maximum(np.abs(vx), 1e-3)))
        a_lat = speed * np.gradient(course, log["t"])
    hit = np.nonzero(np.abs(a_lat[start:]) >= 0.9 * peak)[0]
    return float(hit[0] * (log["t"][1] - log["t"][0])) if hit.size else float("nan")


def open_loop_figures(out: Path) -> dict:
    """The DIA-only figures of the report's section 5.4 (sweep, cornering, lane change) and plots."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from agv_dia.allocation import AllocationSettings, DynamicInverse
    from agv_dia.objective import ObjectiveWeights
    from agv_dia.offline import run_open_loop
    from agv_dia.solver import SolverSettings
    from agv_trajectory.manoeuvres import generate
    from agv_vehicle import VehicleModel, load_vehicle_params
    model = VehicleModel(load_vehicle_params())
    ts = 1 / 400
    res = {}
    fig, ax = plt.subplots(figsize=(6, 4))
    for mu in (0.5, 1.0, 1.5):
        dia = DynamicInverse(model, ObjectiveWeights(), SolverSettings(), AllocationSettings(mu_scale=mu), ts)
        n = 3000
        t = np.arange(n) * ts
        pose = np.column_stack([8 * t, np.zeros(n), np.zeros(n)])
        vel = np.tile([8.0, 0, 0], (n, 1))
        a = np.linspace(0, 15 * max(mu, 1.0), n)
        run = run_open_loop(dia, t, pose, vel, np.zeros((n, 3)), commands=np.column_stack([a, 0 * a, 0 * a]))
        ax.plot(a, run.kappa[:, 0], label=f"mu x {mu}")
        ok = np.abs(run.model_error[:, 0]) < 0.01 * np.maximum(a, 1.0)
        res[f"sweep_mu{mu}"] = {"limit_accel": float(a[ok].max()), "kappa_sat": float(run.kappa[-1].mean()),
                                "kappa_spread": float(np.max(run.kappa.max(1) - run.kappa.min(1)))}
    ax.set_xlabel("requested a_p1 [m/s^2]")
    ax.set_ylabel("kappa_ref [-]")
    ax.set_title("DIA, pure longitudinal request at 8 m/s (report fig. 5.2)")
    ax.grid(True)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "dia_accel_sweep.png", dpi=110)
    plt.close(fig)
    tr = generate("steady_cornering", ts)
    dia = DynamicInverse(model, ObjectiveWeights(), SolverSettings(), AllocationSettings(), ts)
    run = run_open_loop(dia, tr.t, tr.pose, tr.velocity, tr.acceleration)
    ramp = tr.t < tr.info["ramp_end"]
    ay = (tr.velocity[ramp, 0] ** 2 + tr.velocity[ramp, 1] ** 2) / 5.0
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(ay, np.degrees(np.arctan(run.alpha[ramp])))
    ax.set_xlabel("v^2/R [m/s^2]")
    ax.set_ylabel("alpha_ref [deg]")
    ax.set_title("DIA, steady cornering R = 5 m (report fig. 5.3)")
    ax.grid(True)
    fig.tight_layout()
    fig.savefig(out / "dia_cornering.png", dpi=110)
    plt.close(fig)
    res["cornering_alpha_max_deg"] = float(np.degrees(np.arctan(np.abs(run.alpha[ramp]).max())))
    tr = generate("lane_change", ts)
    run = run_open_loop(DynamicInverse(model, ObjectiveWeights(), SolverSettings(), AllocationSettings(), ts),
                        tr.t, tr.pose, tr.velocity, tr.acceleration)
    ref = np.abs(run.accel_reference).max(axis=0)
    err = np.abs(run.model_error).max(axis=0)
    # Each error relative to its own reference (p1 to the p1 reference, and so on).
    res["lane_change_model_error_pct"] = [float(100 * err[0] / ref[0]), float(100 * err[1] / ref[1]),
                                          float(100 * err[2] / ref[2])]
    res["lane_change_reference_peaks"] = [float(v) for v in ref]
    res["lane_change_solve_us"] = [float(np.median(run.solve_time_us)), float(np.percentile(run.solve_time_us, 99))]
    return res


@dataclass(frozen=True)
class Target:
    """One row of a comparison table: the figure, what this stack got, the report's value or our
    target, and whether it is met (None: reported only, no target)."""

    figure: str
    value: str
    target: str
    met: bool | None

    def row(self) -> str:
        mark = "" if self.met is None else (" (met)" if self.met else " (**not met**)")
        return f"| {self.figure} | {self.value} | {self.target}{mark} |"


def adhesion_section(adhesion: dict, traces: dict, lines: list, figs: Path, plt, nominal: list) -> list:
    """The rows at and past the adhesion limit (protected beside unprotected), the friction
    estimate's plot, and their targets."""
    lines += ["", "## At and past the adhesion limit", "",
              "The controller is told nothing about the floor. \"estimate + governor\" is the default: the",
              "friction estimate scales the DIA's tyre model and envelope and the reference governor plays",
              "the manoeuvre slower along its path; \"unprotected\" turns both off. Cross-track error is the",
              "distance to the reference path; position and yaw errors are to the governed reference.", "",
              "| manoeuvre | floor | stack | cross-track [m] | position [m] | yaw [deg] | max beta [deg] | "
              "max kappa | time lost [s] | friction estimate (lower axle) min / final |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for (m, floor, on), r in adhesion.items():
        fr = (f"{r['friction_estimate_min']:.3f} / {r['friction_estimate_final']:.3f}"
              if "friction_estimate_min" in r else "-")
        lines.append(f"| {m} | {floor} | {'estimate + governor' if on else 'unprotected'} | "
                     f"{r['max_cross_track_error_m']:.3f} | {r['max_position_error_m']:.3f} | "
                     f"{r['max_yaw_error_deg']:.2f} | {r['max_side_slip_deg']:.2f} | {r['max_kappa_abs']:.3f} | "
                     f"{r.get('reference_lag_s', 0.0):.2f} | {fr} |")
    targets = []
    for m, floor in (("j_turn", "0.7"), ("eight_track_25", "0.7"), ("lane_change", "patch 0.6"),
                     ("j_turn", "rear 0.7")):
        r = adhesion[(m, floor, True)]
        targets.append(Target(f"{m} on floor {floor}, controller told nothing: cross-track / yaw / beta",
                              f"{r['max_cross_track_error_m']:.3f} m / {r['max_yaw_error_deg']:.2f} deg / "
                              f"{r['max_side_slip_deg']:.2f} deg", "< 0.5 m / < 5 deg / < 6 deg",
                              r["max_cross_track_error_m"] < 0.5 and r["max_yaw_error_deg"] < 5.0
                              and r["max_side_slip_deg"] < 6.0))
    r = adhesion[("double_lane_change_45", "1.0", True)]
    targets.append(Target("double lane change 45 km/h from rest, beyond the drives' power: cross-track / "
                          "|kappa| / time lost", f"{r['max_cross_track_error_m']:.3f} m / {r['max_kappa_abs']:.3f} / "
                          f"{r.get('reference_lag_s', 0.0):.2f} s", "< 0.5 m / < 0.12 (2x peak slip) / reported",
                          r["max_cross_track_error_m"] < 0.5 and r["max_kappa_abs"] < 0.12))
    for m, floor in (("j_turn", "0.7"), ("eight_track_25", "0.7"), ("j_turn", "rear 0.7")):
        r = adhesion[(m, floor, True)]
        targets.append(Target(f"friction estimate, {m} on floor {floor}: both axles within 10 % after the "
                              "tyres first work above 60 % / largest error from then on",
                              f"{r['friction_settle_s']:.2f} s / {100 * r['friction_error_after']:.1f} %",
                              "< 1 s / < 10 %", r["friction_settle_s"] < 1.0 and r["friction_error_after"] < 0.1))
    patch = adhesion[("lane_change", "patch 0.6", True)]
    targets.append(Target("friction estimate on the 0.6 patch across the lane change: lowest",
                          f"{patch['friction_estimate_min']:.3f}", "reported (the patch is 0.6)", None))
    targets += nominal
    lines += ["", "| figure | this stack | target |", "|---|---|---|"] + [t.row() for t in targets]
    fig, axes = plt.subplots(1, len(FRICTION_PLOTS), figsize=(17, 3.6))
    for ax, (m, floor) in zip(axes, FRICTION_PLOTS):
        tr = traces[(m, floor, True)]
        for axle, (colour, wheel) in enumerate((("tab:blue", 0), ("tab:red", 2))):
            ax.plot(tr["t"], tr["plant_mu"][:, wheel], ":", color=colour, label=f"plant mu, axle {axle + 1}")
            ax.plot(tr["t"], tr["axle_friction_estimate"][:, axle], "-", color=colour,
                    label=f"estimate, axle {axle + 1}")
        ax.set_title(f"{m}, floor {floor}")
        ax.set_xlabel("t [s]")
        ax.set_ylim(0.3, 1.2)
    axes[0].legend(loc="lower left")
    fig.tight_layout()
    fig.savefig(figs / "friction_estimate.png", dpi=110)
    plt.close(fig)
    lines += ["", "![friction estimate](figures/friction_estimate.png)", ""]
    return targets


def regressions(targets: list, previous: dict) -> list:
    """Figures whose target was met in ``previous`` ({figure: met}) and is missed now."""
    return [t.figure for t in targets if previous.get(t.figure) is True and t.met is False]


def write_results(root: Path, progress=print, workers: int = 2):
    """Run the evaluation, write docs/results.md (and docs/results.json: which targets are met)
    and return (path, targets not met, regressions against the previous results.json)."""
    import json

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    docs = root / "docs"
    figs = docs / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    # Without slip compensation the allocation is kinematic (delta = delta_ideal, kappa = 0, from
    # the reference alone): the tracking command U has no path to the outputs, so closed and open
    # loop are the same run. It runs once, open loop, and one closed-loop run checks the identity.
    cases = [(m, c, True, mu, True) for m in MATRIX for c in (True, False) for mu in (0.7, 1.0, 1.3)]
    cases += [(m, False, False, mu, True) for m in MATRIX for mu in (0.7, 1.0, 1.3)]
    cases += [(m, True, True, 1.0, True) for m in NOMINAL_ONLY] + [(m, False, False, 1.0, True) for m in NOMINAL_ONLY]
    cases += [("j_turn", True, True, 1.0, False)]          # lateral compensation off
    cases += [("j_turn", True, True, 1.0, lateral, REPORT_SERVO) for lateral in (True, False)]
    identity_case = ("lane_change", True, False, 1.0, True)
    cases += [identity_case]
    results, paths = {}, {}
    t0 = time.perf_counter()
    adhesion, traces = {}, {}
    adhesion_cases = [(m, f, on) for m, f in ADHESION for on in (True, False)]
    with ProcessPoolExecutor(max_workers=workers, initializer=die_with_parent, initargs=(os.getpid(),)) as pool:
        for i, (case, s, trace) in enumerate(pool.map(run_adhesion_case, adhesion_cases)):
            adhesion[case], traces[case] = s, trace
            progress(f"[adhesion {i + 1}/{len(adhesion_cases)}] {case[0]:24s} floor {case[1]:10s} "
                     f"{'estimate + governor' if case[2] else 'unprotected'}: cross-track "
                     f"{s['max_cross_track_error_m']:.3f} m ({time.perf_counter() - t0:.0f} s)")
        for i, (case, s, path) in enumerate(pool.map(run_case, cases)):
            results[case] = s
            if path is not None:
                paths[case] = path
            progress(f"[{i + 1}/{len(cases)}] {case[0]:24s} {'closed' if case[1] else 'open  '} "
                     f"slip {'on ' if case[2] else 'off'} mu {case[3]:.1f}: max position error "
                     f"{s['max_position_error_m']:.3f} m ({time.perf_counter() - t0:.0f} s)")
    kinematic_identical = all(results[identity_case][k] == results[("lane_change", False, False, 1.0, True)][k]
                              for k in ("max_position_error_m", "rms_position_error_m", "max_yaw_error_deg"))
    dia = open_loop_figures(figs)
    for m in MATRIX:
        fig, ax = plt.subplots(figsize=(6, 5))
        on, off = paths.get((m, True, True, 1.0, True)), paths.get((m, False, False, 1.0, True))
        if on is not None:
            ax.plot(on["ref_pose"][:, 0], on["ref_pose"][:, 1], "k:", label="reference")
            ax.plot(on["truth_pose"][:, 0], on["truth_pose"][:, 1], "-", label="closed loop, slip compensation on")
        if off is not None:
            ax.plot(off["truth_pose"][:, 0], off["truth_pose"][:, 1], "--", label="kinematic allocation (no compensation)")
        ax.set_aspect("equal")
        ax.legend()
        ax.set_title(f"{m}: nominal friction")
        fig.tight_layout()
        fig.savefig(figs / f"closed_loop_{m}.png", dpi=110)
        plt.close(fig)
    jt_on = results[("j_turn", True, True, 1.0, True)]["lateral_response_s"]
    jt_off = results[("j_turn", True, True, 1.0, False)]["lateral_response_s"]
    rs_on = results[("j_turn", True, True, 1.0, True, REPORT_SERVO)]["lateral_response_s"]
    rs_off = results[("j_turn", True, True, 1.0, False, REPORT_SERVO)]["lateral_response_s"]
    dia_targets = []
    for mu in (0.5, 1.0, 1.5):
        d = dia[f"sweep_mu{mu}"]
        dia_targets.append(Target(
            f"longitudinal sweep, mu x {mu}: achievable a_p1 / saturated kappa",
            f"{d['limit_accel']:.2f} m/s^2 / {d['kappa_sat']:.4f}",
            f"about {13.0 * mu:.1f} m/s^2 / about 0.06 (fig. 5.2; within 5 % / 0.055-0.065)",
            abs(d["limit_accel"] - 13.0 * mu) <= 0.05 * 13.0 * mu and 0.055 <= d["kappa_sat"] <= 0.065))
    alpha = dia["cornering_alpha_max_deg"]
    e1, e2, e3 = dia["lane_change_model_error_pct"]
    dia_targets += [
        Target("steady cornering R = 5 m: alpha_ref approaches", f"{alpha:.2f} deg", "about 7 deg (6.5-7.5)",
               6.5 <= alpha <= 7.5),
        Target("lane change model errors p1 / p2 / yaw (% of each reference's peak)", f"{e1:.2f} / {e2:.2f} / {e3:.2f}",
               "< 5 / 5 / 10 %", e1 < 5.0 and e2 < 5.0 and e3 < 10.0),
        Target("solve time median / p99 (lane change)",
               f"{dia['lane_change_solve_us'][0]:.0f} / {dia['lane_change_solve_us'][1]:.0f} us",
               "report: linear tyre model needed for 400 Hz", None)]
    jt = results[("j_turn", True, True, 1.0, True)]
    e8 = results[("eight_track", True, True, 1.0, True)]
    e25 = results[("eight_track_25", True, True, 1.0, True)]
    e25n = results[("eight_track_25", False, False, 1.0, True)]
    def faster(on, off):      # [%]
        return 100 * (off - on) / off if off and not math.isnan(off) else float("nan")
    gain, report_gain = faster(jt_on, jt_off), faster(rs_on, rs_off)
    ramp = results[("j_turn", True, True, 1.0, True)]["reference_lateral_ramp_s"]
    headline = [
        Target("J-turn closed loop: max position / yaw error",
               f"{jt['max_position_error_m']:.3f} m / {jt['max_yaw_error_deg']:.2f} deg", "< 0.20 m / < 3 deg",
               jt["max_position_error_m"] < 0.20 and jt["max_yaw_error_deg"] < 3.0),
        Target("eight-track 16 km/h: max position / yaw error",
               f"{e8['max_position_error_m']:.3f} m / {e8['max_yaw_error_deg']:.2f} deg", "< 0.20 m / < 3 deg",
               e8["max_position_error_m"] < 0.20 and e8["max_yaw_error_deg"] < 3.0),
        Target("J-turn side slip beta", f"{jt['max_side_slip_deg']:.2f} deg",
               "< 1 deg desirable (the report's car: about 3 deg)", jt["max_side_slip_deg"] < 1.0),
        Target("eight-track 25 km/h RMS position error, slip compensation on / kinematic",
               f"{e25['rms_position_error_m']:.3f} / {e25n['rms_position_error_m']:.3f} m", "compensation lower",
               e25["rms_position_error_m"] < e25n["rms_position_error_m"]),
        Target("J-turn lateral response (to 90 % of 10 m/s^2), lateral compensation on / off, "
               "behind the report's steer servo (no feedforward of the reference's rate)",
               f"{rs_on:.3f} / {rs_off:.3f} s ({report_gain:.0f} % faster)",
               "about 25 % faster with lateral slip compensation (at least 15 %)",
               bool(report_gain >= 15.0) if not math.isnan(report_gain) else False),
        Target("the same behind this stack's steer servo (the default); the reference itself takes "
               f"{ramp:.2f} s, the lag behind it",
               f"{jt_on:.3f} / {jt_off:.3f} s ({gain:.0f} % faster); lag {jt_on - ramp:.3f} / {jt_off - ramp:.3f} s "
               f"({faster(jt_on - ramp, jt_off - ramp):.0f} % less)", "reported", None),
        Target("closed and open loop without slip compensation are the same run",
               "identical" if kinematic_identical else "DIFFERENT",
               "identical (U has no path through the kinematic allocation)", kinematic_identical)]
    lines = ["# Results against the report", "",
             "Written by `scripts/agv evaluate` (in-process runner: the same cores as the node graph, which",
             "agrees with it within 1 mm over whole trajectories, see `agv_bringup/test/test_graph.py`).",
             "Plant noise on, lockstep, default parameters unless a column says otherwise. Every target",
             "is checked; the run lists those not met and fails when one that was met before is missed.", "",
             "## DIA alone (open loop, report section 5.4)", "",
             "| figure | this stack | report / target |", "|---|---|---|"]
    lines += [t.row() for t in dia_targets]
    lines += ["", "![sweep](figures/dia_accel_sweep.png) ![cornering](figures/dia_cornering.png)", "",
              "## Closed and open loop on the plant", "",
              "Without slip compensation the allocation is kinematic (delta = delta_ideal, kappa = 0, from",
              "the reference alone), so the tracking command has no path to the wheels: closed and open loop",
              "are the same run there, shown once as \"kinematic\".", "",
              "| manoeuvre | loop | slip comp. | plant mu | max / RMS position error [m] | max yaw error [deg] | max beta [deg] |",
              "|---|---|---|---|---|---|---|"]
    for case, r in results.items():
        m, closed, slip, mu, lateral, *variant = case
        if not lateral or variant or case == identity_case:
            continue
        loop = ("closed" if closed else "open") if slip else "kinematic"
        lines.append(f"| {m} | {loop} | {'on' if slip else 'off'} | {mu:.1f} | "
                     f"{r['max_position_error_m']:.3f} / {r['rms_position_error_m']:.3f} | "
                     f"{r['max_yaw_error_deg']:.2f} | {r['max_side_slip_deg']:.2f} |")
    lines += ["", "## Headline comparisons", "", "| figure | this stack | report / target |", "|---|---|---|"]
    lines += [t.row() for t in headline] + [""]
    for m in MATRIX:
        lines.append(f"![{m}](figures/closed_loop_{m}.png)")
    lines.append("")
    gentle = results[("lane_change", True, True, 1.0, True)]["friction_estimate_min"]
    turn_in = results[("j_turn", True, True, 1.0, True)]["turn_in_allocation_error_pct"]
    nominal = [
        Target("friction estimate on the gentle lane change (mu 1.0): lowest", f"{gentle:.3f}",
               ">= 0.9 of the prior (1.0)", gentle >= 0.9),
        Target("J-turn turn-in (mu 1.0), where U is inside the envelope: allocation error p1 / p2 / yaw "
               "(% of the largest translational / yaw |U| there)", " / ".join(f"{v:.1f}" for v in turn_in), "< 10 %",
               max(turn_in) < 10.0)]
    adhesion_targets = adhesion_section(adhesion, traces, lines, figs, plt, nominal)
    out = docs / "results.md"
    out.write_text("\n".join(lines) + "\n")
    targets = dia_targets + headline + adhesion_targets
    status = docs / "results.json"
    previous = json.loads(status.read_text()) if status.exists() else {}
    regressed = regressions(targets, previous)
    status.write_text(json.dumps({t.figure: t.met for t in targets if t.met is not None}, indent=1) + "\n")
    return out, [t.figure for t in targets if t.met is False], regressed
