"""Figures of a run, computed from its bag (or from an in-process log) — the numbers the demo,
the evaluation and the notes quote (no ROS)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from agv_common import topics

from .bag import read_bag


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def series_from_bag(path) -> dict:
    """Arrays by stamp [ns] from a bag: reference, ground truth, estimate, plant state, DIA status.
    Keyed by each message's header stamp, not its log time: the two are the same unless the
    recorder fell behind by more than its reordering window (``written_late``), and then only the
    stamp still says which sample a message belongs to."""
    out = {k: {} for k in ("ref", "truth", "est", "plant", "dia", "clock", "wheel", "friction", "plant_mu")}
    for topic, _, t, msg in read_bag(path):
        header = getattr(msg, "header", None)
        if header is not None:
            t = header.stamp.sec * 10**9 + header.stamp.nanosec
        elif topic == "/clock":
            t = msg.clock.sec * 10**9 + msg.clock.nanosec
        if topic == "/agv/reference":
            out["ref"][t] = (np.array(msg.pose), np.array(msg.velocity), np.array(msg.acceleration),
                             float(getattr(msg, "time_lag", 0.0)))
        elif topic in ("/agv/sim/ground_truth", "/agv/state_estimate"):
            p, tw = msg.pose.pose, msg.twist.twist
            q = p.orientation
            psi = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
            out["truth" if "ground" in topic else "est"][t] = (
                np.array([p.position.x, p.position.y, psi]), np.array([tw.linear.x, tw.linear.y, tw.angular.z]))
        elif topic == "/agv/sim/plant_state":
            out["plant"][t] = (np.array(msg.kappa), np.array(msg.alpha), np.array(msg.delta))
            out["plant_mu"][t] = np.array(msg.mu_scale)
        elif topic == "/agv/friction_estimate":
            out["friction"][t] = (float(msg.mu_scale), float(msg.mu_scale_std), *(float(v) for v in msg.axle_mu_scale),
                                  *(float(v) for v in msg.axle_mu_scale_std))
        elif topic == "/agv/dia/status":
            out["dia"][t] = (np.array(msg.model_error), np.array(msg.accel_reference), msg.solve_time_us,
                             np.array(msg.tracking_error), msg.fallback_used, msg.safe_hold, msg.saturated,
                             bool(getattr(msg, "stop_latched", False)),     # (a bag from before the field)
                             int(msg.iterations))
        elif topic == "/agv/wheel_references":
            out["wheel"][t] = (np.array(msg.kappa), np.array(msg.alpha), np.array(msg.delta))
        elif topic == "/clock":
            out["clock"][t] = True
    return out


def aligned(series: dict):
    """Reference and ground truth on common stamps, as log arrays like ClosedLoop.run's."""
    stamps = sorted(set(series["ref"]) & set(series["truth"]))
    log = {"t": np.array(stamps) * 1e-9}
    log["ref_pose"] = np.array([series["ref"][s][0] for s in stamps])
    log["truth_pose"] = np.array([series["truth"][s][0] for s in stamps])
    log["truth_twist"] = np.array([series["truth"][s][1] for s in stamps])
    log["reference_lag"] = np.array([series["ref"][s][3] for s in stamps])
    if series["est"]:
        st = [s for s in stamps if s in series["est"]]
        log["est_pose"] = np.array([series["est"][s][0] for s in st])
        log["est_truth_pose"] = np.array([series["truth"][s][0] for s in st])
    ps = [s for s in sorted(series["plant"])]
    log["kappa"] = np.array([series["plant"][s][0] for s in ps]).reshape(-1, 4)
    log["alpha"] = np.array([series["plant"][s][1] for s in ps]).reshape(-1, 4)
    ds = sorted(series["dia"])
    log["model_error"] = np.array([series["dia"][s][0] for s in ds]).reshape(-1, 3)
    log["accel_reference"] = np.array([series["dia"][s][1] for s in ds]).reshape(-1, 3)
    log["dia_t"] = np.array(ds, float) * 1e-9
    log["solve_us"] = np.array([series["dia"][s][2] for s in ds])
    log["iterations"] = np.array([series["dia"][s][8] for s in ds], int)
    log["fallback"] = np.array([series["dia"][s][4] for s in ds], bool)
    log["safe_hold"] = np.array([series["dia"][s][5] for s in ds], bool)
    log["saturated"] = np.array([series["dia"][s][6] for s in ds], bool)
    log["stop_latched"] = np.array([series["dia"][s][7] for s in ds], bool)
    return log


def cross_track_errors(path_xy, points_xy) -> np.ndarray:
    """Distance of each point to the polyline ``path_xy`` (the reference path, whatever its timing)
    [m]: the nearest vertex by a k-d tree, then the two segments beside it."""
    from scipy.spatial import cKDTree
    path = np.asarray(path_xy, float)
    pts = np.asarray(points_xy, float)
    keep = np.concatenate([[True], np.hypot(*np.diff(path, axis=0).T) > 1e-9])
    path = path[keep]
    if len(path) < 2:
        return np.hypot(*(pts - path[0]).T)
    _, idx = cKDTree(path).query(pts)
    best = np.full(len(pts), np.inf)
    for lo in (np.clip(idx - 1, 0, len(path) - 2), np.clip(idx, 0, len(path) - 2)):
        a, b = path[lo], path[lo + 1]
        ab = b - a
        u = np.clip(np.einsum("ij,ij->i", pts - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
        best = np.minimum(best, np.hypot(*(pts - a - u[:, None] * ab).T))
    return best


def friction_settling(log: dict, excitation: float = 0.6, tolerance: float = 0.1, min_speed: float = 1.0,
                      sustained: float = 0.05) -> dict:
    """How fast the friction estimate finds a floor that is even under each axle: the time from the
    first moment the plant's tyres have worked above ``excitation`` of their adhesion for
    ``sustained`` seconds while driving (above ``min_speed``) to the first sample where the estimate
    of each axle is within ``tolerance`` of the plant's mu under it, and the largest relative error
    of either axle after that [s, -]. The start is the plant's utilisation, not the estimate's own
    reading of it (nominal tyres at the slips it estimates), so an estimate that misreads a
    launch as hard work does not move the start."""
    speed = np.hypot(log["truth_twist"][:, 0], log["truth_twist"][:, 1])
    hard = (log["tyre_utilisation"] > excitation) & (speed > min_speed)
    need = max(int(round(sustained / (log["t"][1] - log["t"][0]))), 1)
    run = np.convolve(hard.astype(int), np.ones(need, int), "full")[:len(hard)]
    started = np.flatnonzero(run >= need)
    if not len(started):
        return {}
    mu = log["plant_mu"][:, [0, 2]]                    # under each axle (its left wheel)
    err = (np.abs(log["axle_friction_estimate"] - mu) / mu).max(axis=1)
    k0 = int(started[0]) - need + 1        # the start of that stretch
    within = np.flatnonzero(err[k0:] <= tolerance)
    if not len(within):
        return {"friction_settle_s": float("inf"), "friction_error_after": float(err[k0:].max())}
    k1 = k0 + int(within[0])
    return {"friction_settle_s": float(log["t"][k1] - log["t"][k0]),
            "friction_error_after": float(err[k1:].max())}


def allocation_error_in(log: dict, t0: float, t1: float) -> list:
    """The DIA's allocation error where the command is inside the envelope, between t0 and t1:
    max |model error| of p1 and p2 in % of the largest translational |U| there, and of the yaw
    in % of the largest |U_yaw| there."""
    window = (log["t"] >= t0) & (log["t"] <= t1) & ~log["saturated"]
    if not window.any():
        return [float("nan")] * 3
    u = log["accel_command"][window]
    e = np.abs(log["model_error"][window]).max(axis=0)
    translation = max(float(np.hypot(u[:, 0], u[:, 1]).max()), 1e-9)
    yaw = max(float(np.abs(u[:, 2]).max()), 1e-9)
    return [float(100 * e[0] / translation), float(100 * e[1] / translation), float(100 * e[2] / yaw)]


# Below this peak of an axis's acceleration reference (m/s^2, rad/s^2) the axis had nothing to
# follow, and its model error is not given as a share of the reference: a run stopped in the J-turn's
# straight start had p2 and yaw references of 0, and a floor of 1e-9 made that 7.7e10 %.
REFERENCE_PEAK_FLOOR = 0.01


def model_error_of(model_error, reference_peak) -> tuple:
    """(max |model error| per axis, the same in % of the axis's reference peak): NaN for an axis
    whose reference peak is below REFERENCE_PEAK_FLOOR."""
    worst = np.abs(np.asarray(model_error, float)).max(axis=0)
    peak = np.asarray(reference_peak, float)
    pct = np.where(peak >= REFERENCE_PEAK_FLOOR, 100 * worst / np.maximum(peak, REFERENCE_PEAK_FLOOR), np.nan)
    return [float(v) for v in worst], [float(v) for v in pct]


def model_error_text(worst, pct) -> str:
    """'1.13 / 0.20 / 2.86 % of the reference', an axis without a reference as its absolute error."""
    units = ("m/s^2", "m/s^2", "rad/s^2")
    parts = [f"{p:.2f} %" if math.isfinite(p) else f"{w:.3g} {u} (no reference)"
             for w, p, u in zip(worst, pct, units)]
    return " / ".join(parts) + " of the reference"


def summary(log: dict, mu_peak_slip=(0.06, math.tan(math.radians(7.0))), stopped_at_s: float | None = None) -> dict:
    """Tracking, side slip, slips, DIA model error and solve time of a run. A run with a latched
    stop at ``stopped_at_s`` has its tracking figures over the samples before it (the vehicle then
    stops while its reference goes on: that gap is the stop's, not a tracking error), and the
    largest gap after it as ``max_position_error_after_stop_m``; the cross-track error (to the
    path) is over the whole run."""
    pos_all = np.hypot(*(log["ref_pose"][:, :2] - log["truth_pose"][:, :2]).T)
    tracked = np.ones(len(pos_all), bool)
    if stopped_at_s is not None:
        tracked = log["t"] < stopped_at_s - 1e-9
        tracked[0] = True                   # a stop in the first sample: that sample still counts
    pos = pos_all[tracked]
    yaw = np.degrees(np.abs(wrap(log["ref_pose"][tracked, 2] - log["truth_pose"][tracked, 2])))
    vx, vy = log["truth_twist"][:, 0], log["truth_twist"][:, 1]
    moving = np.hypot(vx, vy) > 1.0
    beta = np.degrees(np.arctan2(vy[moving], vx[moving])) if moving.any() else np.zeros(1)
    out = {
        "max_position_error_m": float(pos.max()), "rms_position_error_m": float(np.sqrt(np.mean(pos ** 2))),
        "max_yaw_error_deg": float(yaw.max()), "rms_yaw_error_deg": float(np.sqrt(np.mean(yaw ** 2))),
        "max_side_slip_deg": float(np.abs(beta).max()),
        # to the whole path and over the whole run: a vehicle that stops stays on its path
        "max_cross_track_error_m": float(cross_track_errors(log["ref_pose"][:, :2], log["truth_pose"][:, :2]).max()),
    }
    if stopped_at_s is not None:
        out["tracked_until_s"] = float(stopped_at_s)
        out["max_position_error_after_stop_m"] = float(pos_all[~tracked].max()) if (~tracked).any() else 0.0
    if "reference_lag" in log and len(log["reference_lag"]):
        out["reference_lag_s"] = float(np.max(log["reference_lag"]))
    if "friction_estimate" in log and np.isfinite(log["friction_estimate"]).any():
        fe = log["friction_estimate"][np.isfinite(log["friction_estimate"])]
        out["friction_estimate_min"], out["friction_estimate_final"] = float(fe.min()), float(fe[-1])
    if len(log.get("kappa", [])):
        out["max_kappa"] = float(np.abs(log["kappa"]).max())
        out["max_alpha_deg"] = float(np.degrees(np.arctan(np.abs(log["alpha"]).max())))
        out["kappa_peak"], out["alpha_peak_deg"] = mu_peak_slip[0], math.degrees(math.atan(mu_peak_slip[1]))
    if len(log.get("model_error", [])):
        peak = np.abs(log["accel_reference"]).max(axis=0)
        out["dia_model_error_max"], out["dia_model_error_pct"] = model_error_of(log["model_error"], peak)
        if "saturated" in log and (~log["saturated"]).any():
            # Where the command was within the achievable range: the allocation's own error.
            free = ~log["saturated"]
            out["dia_model_error_max_unsaturated"], out["dia_model_error_pct_unsaturated"] = \
                model_error_of(log["model_error"][free], peak)
            out["dia_saturated_pct"] = float(100 * np.mean(log["saturated"]))
        # the samples the DIA solved: a safe hold or a latched stop is answered without a solve
        unsolved = np.zeros(len(log["solve_us"]), bool)
        for key in ("safe_hold", "stop_latched"):
            if key in log:
                unsolved |= log[key]
        solved = log["solve_us"][~unsolved]
        solved = solved if len(solved) else np.zeros(1)
        out["dia_solve_us_p50"] = float(np.median(solved))
        out["dia_solve_us_p99"] = float(np.percentile(solved, 99))
        out["dia_fallback_pct"] = float(100 * np.mean(log["fallback"]))
        if "safe_hold" in log:
            out["dia_safe_hold_samples"] = int(np.sum(log["safe_hold"]))
        if "stop_latched" in log:
            out["dia_stop_samples"] = int(np.sum(log["stop_latched"]))
    if "est_pose" in log and len(log["est_pose"]):
        truth = log.get("est_truth_pose", log["truth_pose"])
        e = np.hypot(*(log["est_pose"][:, :2] - truth[:, :2]).T)
        out["estimate_rms_position_error_m"] = float(np.sqrt(np.mean(e ** 2)))
    return out


def realtime_samples(counts: dict) -> dict:
    """From the plant's counters of a realtime run (``plant_counts``: the simulator's, or the hardware
    bridge's, whose ``steps`` are its sample slots and ``overruns`` the slots it skipped): the samples
    stepped, those late, missing and skipped, their sum ``off`` and its share [%] of the samples."""
    steps = max(int(counts.get("steps", 0)), 1)
    late, missing, skipped = (int(counts.get(key, 0)) for key in ("late", "missing", "overruns"))
    off = late + missing + skipped
    return dict(steps=steps, late=late, missing=missing, skipped=skipped, off=off, off_pct=100.0 * off / steps)


# The control chain's outputs from the DIA on: a sample the chain does not answer (the DIA shed it,
# realtime) has none of them.
CHAIN_OUTPUTS = (topics.WHEEL_REFERENCES, topics.DIA_STATUS, topics.ACTUATOR_COMMAND, topics.SERVO_STATUS)
# A joint state the bridge withheld (a drive silent for more than 2 samples) and what the estimator
# makes of it.
JOINT_STATE_AND_ESTIMATE = (topics.JOINT_STATES, topics.STATE_ESTIMATE, topics.FRICTION_ESTIMATE)


def bag_losses(report: dict, plant_counts: dict) -> tuple:
    """(messages missing in the bag that nothing accounts for, those never published). Not the
    recording's losses, each counted where it happened and capped by what the bag misses:
    - the magnet-grid fixes the hardware bridge counted as incomplete (a loss of the vehicle's bus,
      counted there);
    - the samples the realtime simulator stepped on a late tick without publishing them
      (``unpublished``: every topic of the sample misses them; they are counted late, in the
      realtime figures);
    - the sample slots the realtime bridge passed without a SYNC (``unsynced_slots``: every topic of
      the slot misses them; counted skipped);
    - the samples sent out that got no command (``unanswered``: the DIA shed them, or had no
      estimate; the chain's outputs miss them; the bridge counts them missing, the simulator late);
    - the joint states the bridge withheld (``withheld``: a drive silent for more than 2 samples;
      the joint states and the estimates miss them)."""
    magnet = int(report.get(topics.MAGNET_GRID, {}).get("missing", 0))
    on_bus = min(magnet, int(plant_counts.get("missing_magnet", 0)))
    every_topic = int(plant_counts.get("unpublished", 0)) + int(plant_counts.get("unsynced_slots", 0))
    unanswered = int(plant_counts.get("unanswered", 0))
    withheld = int(plant_counts.get("withheld", 0))
    missing, never_published = 0, on_bus
    for topic, r in report.items():
        m = int(r["missing"]) - (on_bus if topic == topics.MAGNET_GRID else 0)
        explained = min(m, every_topic + (unanswered if topic in CHAIN_OUTPUTS else 0)
                        + (withheld if topic in JOINT_STATE_AND_ESTIMATE else 0))
        missing += m - explained
        never_published += explained
    return missing, never_published


def recorder_report(bag: str | Path) -> dict:
    f = Path(bag) / "recorder_report.json"
    return json.loads(f.read_text()) if f.exists() else {}


def print_table(title: str, rows: list[tuple[str, str]]) -> None:
    width = max(len(k) for k, _ in rows)
    print(f"\n{title}")
    print("-" * (width + 30))
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
    print("-" * (width + 30))
