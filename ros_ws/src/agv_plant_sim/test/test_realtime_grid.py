"""The realtime simulator's wall-clock grid: one step per timer tick whatever the tick's delay."""

import numpy as np
import pytest

from agv_plant_sim.realtime import RealtimeGrid

DT = 0.0025


def steps_per_tick(grid: RealtimeGrid, ticks) -> list:
    """Steps taken at each tick, as the simulator takes them (up to the sample due)."""
    k, steps = 0, []
    grid.anchor(ticks[0], k)
    k = grid.due(ticks[0])
    for now in ticks[1:]:
        due = grid.due(now)
        steps.append(max(due - k, 0))
        k = max(k, due)
    return steps


def timer_ticks(n: int, first_delay: float, delay_spread: float, seed: int = 1) -> np.ndarray:
    """A periodic timer's callbacks: due every DT, each run after a delay; the first one's delay is
    ``first_delay``, the others' uniform in [0, delay_spread]."""
    rng = np.random.default_rng(seed)
    delays = rng.uniform(0.0, delay_spread, n)
    delays[0] = first_delay
    return 100.0 + DT * np.arange(n) + delays


@pytest.mark.parametrize("first_delay", [0.0, 0.3 * DT, 0.45 * DT])
def test_every_tick_steps_once_with_jittered_delays(first_delay):
    ticks = timer_ticks(4000, first_delay, 0.45 * DT)
    assert steps_per_tick(RealtimeGrid(DT), ticks) == [1] * 3999


def test_a_grid_anchored_on_its_first_tick_would_step_twice():
    """What the phase is for: anchored on a tick that came late, every later tick with less delay
    finds no sample due and the next steps two (the simulator's earlier behaviour)."""
    class OnTheTick(RealtimeGrid):
        PHASE = 0.0
    ticks = timer_ticks(4000, 0.3 * DT, 0.45 * DT)
    steps = steps_per_tick(OnTheTick(DT), ticks)
    assert steps.count(0) > 500 and steps.count(2) > 500
    # The same simulated time (to the last tick's sample), unevenly stepped.
    assert abs(sum(steps) - sum(steps_per_tick(RealtimeGrid(DT), ticks))) <= 1


def test_a_late_tick_catches_up_and_a_reanchor_restarts_mid_sample():
    grid = RealtimeGrid(DT)
    grid.anchor(10.0, 0)
    assert grid.due(10.0) == 1
    assert grid.due(10.0 + 3 * DT) == 4        # three samples late: three to step
    grid.anchor(20.0, 41)                       # re-anchored after an overrun at sample 42
    assert grid.due(20.0) == 42 and grid.due(20.0 + DT) == 43


def test_sample_time_must_be_positive():
    with pytest.raises(ValueError):
        RealtimeGrid(0.0)
