"""The realtime timing figures: late episodes and where they start in the second (the kernel's RT
throttling stops SCHED_FIFO tasks once a second, at one phase; a busy CPU or a host's stall at any)."""

import numpy as np

from agv_bringup import timeline

TS = 0.0025


def synthetic(late_at, seconds: float = 12.0, latency: float = 0.0012) -> dict:
    """A timeline of ``seconds`` at 400 Hz sent on the monotonic clock from 100.0 s, answered after
    ``latency``; the samples sent within each (start, duration) of ``late_at`` late, unanswered."""
    n = int(seconds / TS)
    sent = 100.0 + TS * np.arange(n)
    late = np.zeros(n, bool)
    for start, duration in late_at:
        late |= (sent >= start) & (sent < start + duration)
    answered = np.where(late, np.nan, sent + latency)
    return {"sample_time": TS, "sent_s": sent, "answered_s": answered, "late": late,
            "latency_s": answered - sent, "wall_s": sent - sent[0]}


def test_once_a_second_episodes_start_at_one_phase():
    tl = synthetic([(100.0 + k + 0.95, 0.03) for k in range(10)])       # 30 ms at each .95 s
    f = timeline.figures(tl)
    assert f["episodes"] == 10 and f["late"] == 10 * 12
    assert f["episode_phase_share"] == 1.0 and abs(f["episode_phase_s"] - 0.95) < TS
    assert abs(f["longest_episode_s"] - (0.03 - TS)) < 1e-9
    assert f["latency_p50_us"] == 1200 and f["unanswered"] == f["late"]


def test_episodes_at_random_phases_are_spread():
    rng = np.random.default_rng(3)
    starts = np.sort(rng.uniform(100.0, 111.5, 60))
    starts = starts[np.concatenate([[True], np.diff(starts) > 0.1])]  # apart: separate episodes
    f = timeline.figures(synthetic([(s, 0.01) for s in starts]))
    assert f["episodes"] == len(starts) >= 30, len(starts)
    assert f["episode_phase_share"] < 0.3         # 0.1 expected for a uniform spread


def test_a_single_stall_is_one_episode_and_says_nothing_of_a_phase():
    f = timeline.figures(synthetic([(102.0, 0.25)]))
    assert f["episodes"] == 1 and abs(f["longest_episode_s"] - 0.25) < TS + 1e-9
    assert np.isnan(f["episode_phase_share"])


def test_the_dias_time_per_iteration_around_late_samples_says_whether_the_machine_ran_slower():
    """Late samples where each Newton iteration took twice as long (a slower machine): ratio 2. The
    window reaches NEAR_LATE_SAMPLES either side of a late sample; QP-fallback samples (other work)
    and samples without a solve are left out; as fast around the late ones: ratio 1; no late
    sample: nothing to say."""
    tl = synthetic([(103.0, 0.025), (107.0, 0.025)])           # 10 late samples each
    n = len(tl["late"])
    k = np.arange(n)
    iterations = np.where(k % 3 == 0, 3, 2)
    per_iteration = np.full(n, 40.0)
    late = np.flatnonzero(tl["late"])
    around = np.unique(np.clip(np.concatenate([late + d for d in range(-2, 3)]), 0, n - 1))
    per_iteration[around] = 80.0
    fallback = np.zeros(n, bool)
    fallback[::50] = True
    solve = per_iteration * iterations
    solve[fallback] = 5000.0                                   # the QP's time: not an iteration's
    solve[7] = 0.0                                             # a safe hold: no solve
    w = timeline.work_rate_around_late(tl, k, solve, iterations, fallback)
    assert w["on_time_us"] == 40.0 and w["around_us"] == 80.0 and w["ratio"] == 2.0
    assert w["around_samples"] == len(around) - fallback[around].sum() == 26       # 2 x 14, 2 fallbacks
    assert "took 2.00x as long: the machine ran slower" in timeline.work_rate_text(w)
    same = timeline.work_rate_around_late(tl, k, np.full(n, 90.0), np.full(n, 2), np.zeros(n, bool))
    assert same["ratio"] == 1.0 and "1.00x: the machine ran as fast" in timeline.work_rate_text(same)
    assert timeline.work_rate_around_late(synthetic([]), k, solve, iterations, fallback) is None
    # a run's: the DIA statuses' stamps [s] to the timeline's sample indices
    log = {"dia_t": k * TS, "solve_us": solve, "iterations": iterations, "fallback": fallback}
    assert timeline.work_rate_of_run(tl, log) == w
    assert timeline.work_rate_of_run(tl, None) is None


def test_the_densest_window_wraps_around_the_second():
    share, start = timeline.densest_window(np.array([0.98, 0.99, 0.01, 0.5]), 0.05)
    assert share == 0.75 and start == 0.98


def test_the_plot_is_written(tmp_path):
    from agv_common.latency import SampleTimeline
    tl = SampleTimeline(TS)
    for k in range(800):
        tl.sent(k, 50.0 + TS * k)
        if k % 97:
            tl.answered(k, 50.0 + TS * k + 0.001)
        else:
            tl.mark_late(k)
    tl.save(tmp_path / "t.npz")
    png = timeline.plot(tmp_path / "t.npz", tmp_path / "plots" / "timing.png")
    assert png.exists() and png.stat().st_size > 10_000
    from agv_common.latency import load_timeline       # a timeline loaded once (bench realtime) plots alike
    again = timeline.plot(load_timeline(tmp_path / "t.npz"), tmp_path / "plots" / "again.png")
    assert again.stat().st_size > 10_000


def test_skipped_slots_are_not_samples_nor_unanswered():
    tl = synthetic([(101.0, 0.1)])
    tl["sent_s"][10:20] = np.nan                     # slots the vehicle side skipped (no SYNC)
    tl["answered_s"][10:20] = np.nan
    f = timeline.figures(tl)
    assert f["samples"] == len(tl["late"]) - 10 and f["unanswered"] == f["late"] == 40


def test_the_episodes_in_words():
    assert timeline.episodes_text(timeline.figures(synthetic([]))) == "no late sample"
    one = timeline.episodes_text(timeline.figures(synthetic([(102.0, 0.25)])))
    assert one.startswith("1, the longest 24") and "second" not in one        # one episode: no phase
    ten = timeline.episodes_text(timeline.figures(synthetic([(100.0 + k + 0.95, 0.03) for k in range(10)])))
    assert ten == "10, the longest 28 ms; 100 % of them start within the same 100 ms of the second"


def test_the_figures_split_the_latency_where_the_vehicle_side_published():
    tl = synthetic([], seconds=1.0)
    assert timeline.figures(tl)["vehicle_p50_us"] == -1          # no split in the file: said as none
    tl["vehicle_s"] = np.full(len(tl["sent_s"]), 0.0007)
    tl["chain_s"] = tl["latency_s"] - tl["vehicle_s"]
    f = timeline.figures(tl)
    assert (f["vehicle_p50_us"], f["vehicle_p99_us"]) == (700, 700)
    assert (f["chain_p50_us"], f["chain_p99_us"]) == (500, 500)
    assert f["latency_p50_us"] == 1200
