"""The sign check's pushes as a plot (PNG): each joint's response over its push against what the
vehicle parameters make of the push, the verdict in the title; the ground check's readings of the
vehicle's speed, each wheel's and the IMU's, over the one push of all four drives."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agv_common.wheels import WHEEL_ORDER

UNITS = {"drive": ("wheel speed gained", "rad/s"), "steer": ("steer turned, the push's way", "rad")}


def plot(traces, out_png) -> Path:
    """``traces``: the .npz agv_hw_bridge.sign_check.save_traces wrote."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = np.load(traces)
    joints, verdicts, rolled = list(data["joints"]), list(data["verdicts"]), list(data["rolled"])
    title = str(data["title"])
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    if any(rolled):
        fig, ax = plt.subplots(figsize=(8, 4.5))
        for joint, verdict in zip(joints, verdicts):
            tr = data[f"trace_{joint}"]
            ax.plot(tr[:, 0], tr[:, 1], "--" if joint == "imu" else "-", label=f"{joint}: {verdict}")
        ax.set_xlabel("time into the push [s]")
        ax.set_ylabel("vehicle speed gained [m/s]")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.legend(fontsize=8)
        ax.set_title(title, fontsize=9)
    else:
        fig, axs = plt.subplots(2, 4, figsize=(13, 6), squeeze=False)
        for ax in axs.ravel():
            ax.set_visible(False)
        for joint, verdict in zip(joints, verdicts):
            kind, wheel = joint.split("_")
            ax = axs[0 if kind == "drive" else 1][WHEEL_ORDER.index(wheel)]
            ax.set_visible(True)
            tr = data[f"trace_{joint}"]
            if len(tr):
                ax.plot(tr[:, 0], tr[:, 1], label="measured")
                if np.isfinite(tr[:, 2]).any():
                    ax.plot(tr[:, 0], tr[:, 2], "--", label="vehicle parameters")
            what, unit = UNITS[kind]
            ax.set_title(f"{joint}: {verdict}", fontsize=9, color="green" if verdict == "ok" else "red")
            ax.set_xlabel("time into the push [s]", fontsize=8)
            ax.set_ylabel(f"{what} [{unit}]", fontsize=8)
            ax.axhline(0.0, color="k", lw=0.5)
            ax.legend(fontsize=7)
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png
