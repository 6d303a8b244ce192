"""A realtime run's per-sample timing (agv_common.latency.SampleTimeline, saved by the simulator in
the run folder): the figures of where the late samples fall, and their plot (PNG). No ROS.

Why the phase within the second: the kernel's real-time throttling gives SCHED_FIFO tasks 0.95 s
of each 1 s period (/proc/sys/kernel/sched_rt_runtime_us) and stops them for the rest once they
used it. Late episodes from it start once a second, at one phase of the monotonic clock; episodes
from a CPU that is short of time, or from a host that holds a vCPU, start at any phase.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agv_common.latency import load_timeline

PHASE_WINDOW_S = 0.1        # the width of the phase window the late episodes are counted in
EPISODE_GAP_S = 0.05        # late samples closer than this in wall time are one episode
MIN_EPISODES = 3            # fewer episodes say nothing about a phase


def rt_throttle_budget() -> str:
    """The kernel's real-time budget as this machine has it ("950000 of 1000000 us", "off"), or
    "unknown" where /proc does not say."""
    try:
        runtime = int(Path("/proc/sys/kernel/sched_rt_runtime_us").read_text())
        period = int(Path("/proc/sys/kernel/sched_rt_period_us").read_text())
    except (OSError, ValueError):
        return "unknown"
    return "off" if runtime < 0 else f"{runtime} of {period} us"


def figures(tl: dict) -> dict:
    """Samples that went out, late, unanswered (went out, no answer); latency p50/p99/max [us] of
    the answered, and p50/p99 of its two parts, the vehicle side's (sent to published) and the
    control chain's (published to answered); the late episodes
    (late samples closer than EPISODE_GAP_S in wall time), the longest [s], and how their starts
    fall in the monotonic clock's second: the share in the densest PHASE_WINDOW_S-wide window
    (NaN below MIN_EPISODES; a spread gives about PHASE_WINDOW_S, once-a-second throttling near 1)."""
    late, lat = tl["late"], tl["latency_s"]
    answered = lat[np.isfinite(lat)]
    went_out = np.isfinite(tl["sent_s"])          # a slot the vehicle side skipped has no row of its own
    out = {"samples": int(went_out.sum()), "late": int(late.sum()),
           "unanswered": int((went_out & np.isnan(tl["answered_s"])).sum()),
           "latency_p50_us": -1, "latency_p99_us": -1, "latency_max_us": -1, "episodes": 0,
           "longest_episode_s": 0.0, "episode_phase_share": float("nan"), "episode_phase_s": float("nan")}
    if len(answered):
        p50, p99 = np.percentile(answered, (50, 99))
        out.update(latency_p50_us=int(round(1e6 * p50)), latency_p99_us=int(round(1e6 * p99)),
                   latency_max_us=int(round(1e6 * answered.max())))
    for part in ("vehicle", "chain"):
        values = tl[f"{part}_s"][np.isfinite(tl[f"{part}_s"])] if f"{part}_s" in tl else np.empty(0)
        p50, p99 = np.percentile(values, (50, 99)) if len(values) else (-1e-6, -1e-6)
        out[f"{part}_p50_us"], out[f"{part}_p99_us"] = int(round(1e6 * p50)), int(round(1e6 * p99))
    starts, ends = late_episodes(tl)
    out.update(episodes=len(starts), longest_episode_s=float((ends - starts).max()) if len(starts) else 0.0)
    if len(starts) >= MIN_EPISODES:
        share, start = densest_window(np.mod(starts, 1.0), PHASE_WINDOW_S)
        out.update(episode_phase_share=share, episode_phase_s=start)
    return out


def episodes_text(f: dict) -> str:
    """The late episodes of :func:`figures` ``f`` in words: how many, the longest, and (from
    MIN_EPISODES on) the share that start in the same phase window of the second."""
    if not f["late"]:
        return "no late sample"
    phase = (f"; {100 * f['episode_phase_share']:.0f} % of them start within the same "
             f"{1e3 * PHASE_WINDOW_S:.0f} ms of the second" if f["episodes"] >= MIN_EPISODES else "")
    return f"{f['episodes']}, the longest {1e3 * f['longest_episode_s']:.0f} ms{phase}"


NEAR_LATE_SAMPLES = 2       # a sample this close to a late or unanswered one is "around" it
MIN_ITERATION_SAMPLES = 20  # fewer solved samples in either group say nothing


def work_rate_around_late(tl: dict, dia_samples, solve_us, iterations, fallback) -> dict | None:
    """The DIA's solve time per Newton iteration [us], p50, in the samples within NEAR_LATE_SAMPLES
    of a late or unanswered one (``around``) and in the others (``on_time``), and their ratio;
    None without late samples or with too few solved samples in either group.

    Why: a solve's iteration is the same work whatever the timing, so the ratio says whether the
    machine itself ran slower when the samples came late (a host that slows the vCPU or takes it
    away does not show as steal here), or whether it ran as fast and the stack had more to do.
    ``dia_samples``: the sample index (stamp / sample time) of each DIA status; samples solved by
    the QP fallback (other work per iteration) and those without a solve are left out."""
    late = tl["late"] | (np.isfinite(tl["sent_s"]) & np.isnan(tl["answered_s"]))
    if not late.any():
        return None
    reach = np.convolve(late, np.ones(2 * NEAR_LATE_SAMPLES + 1))      # "full": NEAR_LATE_SAMPLES more each side
    near = reach[NEAR_LATE_SAMPLES:NEAR_LATE_SAMPLES + len(late)] > 0
    k = np.asarray(dia_samples, int)
    solve_us, iterations = np.asarray(solve_us, float), np.asarray(iterations, float)
    use = (k >= 0) & (k < len(late)) & (solve_us > 0) & (iterations > 0) & ~np.asarray(fallback, bool)
    per_iteration = solve_us[use] / iterations[use]
    around = near[k[use]]
    if around.sum() < MIN_ITERATION_SAMPLES or (~around).sum() < MIN_ITERATION_SAMPLES:
        return None
    on_time_us, around_us = float(np.median(per_iteration[~around])), float(np.median(per_iteration[around]))
    return {"on_time_us": on_time_us, "around_us": around_us, "ratio": around_us / on_time_us,
            "around_samples": int(around.sum())}


def work_rate_of_run(tl: dict, log: dict | None) -> dict | None:
    """:func:`work_rate_around_late` of a run, from its timeline and its bag's log
    (agv_bringup.metrics.aligned); None without DIA statuses."""
    if log is None or not len(log.get("dia_t", ())):
        return None
    return work_rate_around_late(tl, (log["dia_t"] / tl["sample_time"]).round().astype(int), log["solve_us"],
                                 log["iterations"], log["fallback"])


SLOWER_MACHINE_RATIO = 1.15  # the same work taking this much longer or more: a slower machine


def work_rate_text(w: dict) -> str:
    said = (f"the same work took {w['ratio']:.2f}x as long: the machine ran slower then"
            if w["ratio"] >= SLOWER_MACHINE_RATIO else
            f"{w['ratio']:.2f}x: the machine ran as fast, not what made them late")
    return (f"p50 {w['on_time_us']:.0f} us on time, {w['around_us']:.0f} us within {NEAR_LATE_SAMPLES} samples of "
            f"a late one ({said})")


def late_episodes(tl: dict) -> tuple[np.ndarray, np.ndarray]:
    """(start, end) monotonic wall times [s] of the runs of late samples, a run broken by a gap of
    more than EPISODE_GAP_S between two late samples' sensors going out."""
    sent = tl["sent_s"][tl["late"]]
    sent = np.sort(sent[np.isfinite(sent)])
    if not len(sent):
        return np.zeros(0), np.zeros(0)
    breaks = np.nonzero(np.diff(sent) > EPISODE_GAP_S)[0]
    return sent[np.concatenate([[0], breaks + 1])], sent[np.concatenate([breaks, [len(sent) - 1]])]


def densest_window(phases: np.ndarray, width: float) -> tuple[float, float]:
    """(share of ``phases`` in the densest window of ``width`` on the circle [0, 1), its start)."""
    p = np.sort(np.mod(phases, 1.0))
    n = len(p)
    if n == 0:
        return float("nan"), float("nan")
    wrapped = np.concatenate([p, p + 1.0])
    ends = np.searchsorted(wrapped, p + width, side="right")
    counts = ends - np.arange(n)
    best = int(np.argmax(counts))
    return float(counts[best]) / n, float(p[best])


def plot(timing, out_png, title: str = "") -> Path:
    """Latency per sample against the run's wall time (the one-sample deadline drawn, the late
    samples marked), late samples per 0.1 s, and the late samples by phase within the second.
    ``timing``: the run's timing file, or its timeline as load_timeline gave it."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tl = timing if isinstance(timing, dict) else load_timeline(timing)
    f = figures(tl)
    ts = tl["sample_time"]
    wall, lat, late = tl["wall_s"], 1e3 * tl["latency_s"], tl["late"]
    fig, axs = plt.subplots(3, 1, figsize=(9, 7.5))
    ax = axs[0]
    ok = np.isfinite(wall) & np.isfinite(lat)
    ax.plot(wall[ok], lat[ok], ".", ms=1.5, color="tab:blue", label="command latency")
    bad = ok & late
    ax.plot(wall[bad], lat[bad], ".", ms=3, color="tab:red", label=f"late ({f['late']})")
    ax.axhline(1e3 * ts, color="k", ls="--", lw=0.8, label=f"one sample ({1e3 * ts:.2f} ms)")
    ax.set_yscale("log")
    ax.set_ylabel(f"{tl['label']} [ms]")
    ax.set_xlabel("wall time since the first sample [s]")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title or f"{f['samples']} samples, {f['late']} late, {f['unanswered']} unanswered; "
                 f"p50 / p99 / max {f['latency_p50_us']} / {f['latency_p99_us']} / {f['latency_max_us']} us")
    ax = axs[1]
    sent_late = wall[late & np.isfinite(wall)]
    span = float(np.nanmax(wall)) if np.isfinite(wall).any() else 1.0
    bins = np.arange(0.0, span + 0.1, 0.1)
    if len(bins) > 1:
        ax.hist(sent_late, bins=bins, color="tab:red")
    ax.set_ylabel("late samples per 0.1 s")
    ax.set_xlabel("wall time since the first sample [s]")
    ax = axs[2]
    starts, _ = late_episodes(tl)
    ax.hist(np.mod(starts, 1.0), bins=np.linspace(0.0, 1.0, 51), color="tab:red")
    share = f["episode_phase_share"]
    ax.set_title(f"{f['episodes']} late episodes (longest {1e3 * f['longest_episode_s']:.0f} ms) by the phase of "
                 "their start in the monotonic second\n" + (f"{100 * share:.0f} % within the densest "
                 f"{1e3 * PHASE_WINDOW_S:.0f} ms; " if np.isfinite(share) else "")
                 + f"RT budget {rt_throttle_budget()}", fontsize=9)
    ax.set_xlabel("phase within the second [s]")
    ax.set_ylabel("late episodes")
    fig.tight_layout()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png
