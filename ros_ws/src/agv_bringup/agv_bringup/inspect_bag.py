"""Bag inspection: topics, types, counts, rates, duration; and the standard plots (PNG)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .bag import BagError, open_bag
from . import metrics


def describe(path) -> dict:
    """Topics, types, counts and rates of a bag; a topic's rate is over its own span of log times
    (count - 1 intervals), so a topic that starts late or stops early is not diluted. A bag that
    does not open (a killed recorder) is recovered first; ``recovered`` says what was done."""
    from rosbags.rosbag2 import Reader
    path = Path(path)
    if not (path / "metadata.yaml").exists() and not list(path.glob("*.mcap")):
        raise BagError(f"{path} is not a bag directory (no metadata.yaml, no .mcap file)")
    recovered = open_bag(path)
    with Reader(path) as reader:
        duration = reader.duration * 1e-9
        span: dict[str, list] = {}
        for c, t, _ in reader.messages():
            s = span.setdefault(c.topic, [t, t])
            s[0], s[1] = min(s[0], t), max(s[1], t)
        topics = {}
        for c in reader.connections:
            first, last = span.get(c.topic, (0, 0))
            seconds = (last - first) * 1e-9
            entry = topics.setdefault(c.topic, {"type": c.msgtype, "count": 0})
            entry["count"] += c.msgcount
            entry["rate_hz"] = (entry["count"] - 1) / seconds if seconds > 0 else 0.0
        return {"path": str(path), "duration_s": duration, "messages": reader.message_count,
                "start_s": reader.start_time * 1e-9, "topics": topics, "recovered": recovered}


def print_description(d: dict) -> None:
    if d.get("recovered"):
        print(f"recovered {d['recovered']}")
    print(f"bag       {d['path']}")
    print(f"duration  {d['duration_s']:.3f} s, {d['messages']} messages")
    width = max(len(t) for t in d["topics"])
    print(f"{'topic':<{width}}  {'type':<44} {'count':>7} {'rate [Hz]':>10}")
    for t, v in sorted(d["topics"].items()):
        print(f"{t:<{width}}  {v['type']:<44} {v['count']:>7} {v['rate_hz']:>10.1f}")


def plot(path, out_dir) -> list[Path]:
    """x-y path, tracking errors, side slip, slips (reference vs actual), steer angles, DIA model
    errors and solve time, the friction estimate against the plant's mu and the governor's time
    lag, from the bag; returns the PNG paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    s = metrics.series_from_bag(path)
    files = []

    def save(fig, name):
        f = out_dir / f"{name}.png"
        fig.tight_layout()
        fig.savefig(f, dpi=110)
        plt.close(fig)
        files.append(f)

    def stack(d, idx):
        keys = sorted(d)
        return np.array(keys) * 1e-9, np.array([d[k][idx] for k in keys]) if keys else np.zeros((0, 3))

    t_ref, ref = stack(s["ref"], 0)
    t_tru, tru = stack(s["truth"], 0)
    t_est, est = stack(s["est"], 0)
    fig, ax = plt.subplots(figsize=(7, 6))
    ax.plot(ref[:, 0], ref[:, 1], "k--", label="reference")
    if len(est):
        ax.plot(est[:, 0], est[:, 1], "b-", lw=1, label="estimate")
    ax.plot(tru[:, 0], tru[:, 1], "r-", lw=1, alpha=0.7, label="ground truth")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend()
    ax.set_title("path")
    save(fig, "xy_path")

    t_dia = np.array(sorted(s["dia"])) * 1e-9
    if len(t_dia):
        track = np.array([s["dia"][k][3] for k in sorted(s["dia"])])
        fig, axs = plt.subplots(3, 1, sharex=True, figsize=(8, 6))
        for i, (lab, sc) in enumerate((("e1 (along path) [cm]", 100), ("e2 (normal) [cm]", 100),
                                       ("e3 (yaw) [deg]", 180 / math.pi))):
            axs[i].plot(t_dia, track[:, i] * sc)
            axs[i].set_ylabel(lab)
            axs[i].grid(True)
        axs[-1].set_xlabel("t [s]")
        axs[0].set_title("tracking errors (reference - estimate)")
        save(fig, "tracking_errors")

    tw = np.array([s["truth"][k][1] for k in sorted(s["truth"])])
    if len(tw):
        speed = np.hypot(tw[:, 0], tw[:, 1])
        beta = np.where(speed > 1.0, np.degrees(np.arctan2(tw[:, 1], tw[:, 0])), np.nan)
        fig, ax = plt.subplots(figsize=(8, 3))
        ax.plot(t_tru, beta)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("beta [deg]")
        ax.set_title("side-slip angle (ground truth, speed > 1 m/s)")
        ax.grid(True)
        save(fig, "side_slip")

    if s["friction"]:
        keys = sorted(s["friction"])
        fe = np.array([s["friction"][k] for k in keys])
        fig, axs = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
        t_fe = np.array(keys) * 1e-9
        mk = sorted(s["plant_mu"])
        plant_mu = np.array([s["plant_mu"][k] for k in mk]).reshape(-1, 4)
        for axle, (colour, wheel) in enumerate((("tab:blue", 0), ("tab:red", 2))):
            est, std = fe[:, 2 + axle], fe[:, 4 + axle]
            axs[0].plot(t_fe, est, "-", color=colour, label=f"estimate, axle {axle + 1}")
            axs[0].fill_between(t_fe, est - std, est + std, color=colour, alpha=0.12)
            if len(mk):
                axs[0].plot(np.array(mk) * 1e-9, plant_mu[:, wheel], ":", color=colour,
                            label=f"plant mu, axle {axle + 1}")
        axs[0].set_ylabel("friction scale [-]")
        axs[0].legend(loc="lower left")
        axs[0].grid(True)
        lag_keys = sorted(s["ref"])
        axs[1].plot(np.array(lag_keys) * 1e-9, [s["ref"][k][3] for k in lag_keys])
        axs[1].set_ylabel("time lost [s]")
        axs[1].set_xlabel("t [s]")
        axs[1].grid(True)
        axs[0].set_title("friction estimate and the reference governor")
        save(fig, "friction")

    t_pl = np.array(sorted(s["plant"])) * 1e-9
    t_wr = np.array(sorted(s["wheel"])) * 1e-9
    if len(t_pl) and len(t_wr):
        pk = np.array([s["plant"][k][0] for k in sorted(s["plant"])])
        pa = np.array([s["plant"][k][1] for k in sorted(s["plant"])])
        pd = np.array([s["plant"][k][2] for k in sorted(s["plant"])])
        rk = np.array([s["wheel"][k][0] for k in sorted(s["wheel"])])
        ra = np.array([s["wheel"][k][1] for k in sorted(s["wheel"])])
        rd = np.array([s["wheel"][k][2] for k in sorted(s["wheel"])])
        names = ("1L", "1R", "2L", "2R")
        for title, a_ref, a_act, sc, unit, fname in (
                ("longitudinal slip kappa", rk, pk, 1.0, "-", "kappa"),
                ("lateral slip angle", ra, pa, None, "deg", "alpha"),
                ("steer angle", rd, pd, 180 / math.pi, "deg", "steer")):
            fig, axs = plt.subplots(2, 2, sharex=True, figsize=(9, 5))
            for i, axx in enumerate(axs.ravel()):
                f = (lambda v: np.degrees(np.arctan(v))) if sc is None else (lambda v, sc=sc: v * sc)
                axx.plot(t_wr, f(a_ref[:, i]), "k--", lw=1, label="reference")
                axx.plot(t_pl, f(a_act[:, i]), "r-", lw=1, label="actual")
                axx.set_title(names[i])
                axx.grid(True)
                axx.set_ylabel(unit)
            axs[0, 0].legend()
            fig.suptitle(title)
            save(fig, fname)

    if len(t_dia):
        me = np.array([s["dia"][k][0] for k in sorted(s["dia"])])
        us = np.array([s["dia"][k][2] for k in sorted(s["dia"])])
        fig, axs = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
        for i, lab in enumerate(("e_p1 [m/s^2]", "e_p2 [m/s^2]", "e_yaw [rad/s^2]")):
            axs[0].plot(t_dia, me[:, i], label=lab)
        axs[0].legend()
        axs[0].set_title("DIA model error (achieved - commanded)")
        axs[0].grid(True)
        axs[1].plot(t_dia, us, lw=0.8)
        axs[1].set_ylabel("solve time [us]")
        axs[1].set_xlabel("t [s]")
        axs[1].grid(True)
        save(fig, "dia")
    return files
