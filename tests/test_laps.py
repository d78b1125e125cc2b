import math

import pytest

from racelab.sim.laps import LapCounter

L = 100.0


def drive(counter, s_values, dt=0.1, t0=0.0):
    events = []
    t = t0
    for s in s_values:
        t += dt
        events.append(counter.update(s % L, t, dt))
    return events


def test_a_forward_lap_passes_every_checkpoint_once_and_times_the_lap():
    counter = LapCounter(L, 10, s0=20.0)
    events = drive(counter, [20.0 + k for k in range(1, 101)])
    assert sum(e.checkpoints_passed for e in events) == 10
    assert counter.laps == 1
    lap = [e for e in events if e.lap_completed]
    assert len(lap) == 1 and lap[0].lap_time == pytest.approx(10.0)
    assert counter.lap_times == [pytest.approx(10.0)]


def test_lap_time_is_interpolated_inside_the_step():
    counter = LapCounter(L, 4, s0=0.0)
    drive(counter, [30.0, 60.0, 90.0])
    event = counter.update(10.0, 0.4, 0.1)  # crossed the finish 1/2 of the way through the step
    assert event.lap_completed and event.lap_time == pytest.approx(0.35)


def test_driving_backwards_earns_nothing_and_going_back_and_forth_earns_once():
    counter = LapCounter(L, 10, s0=50.0)
    events = drive(counter, [50.0 - k for k in range(1, 30)])  # backwards over the start line side
    assert sum(e.checkpoints_passed for e in events) == 0
    assert all(e.progress_delta < 0 for e in events)
    counter = LapCounter(L, 10, s0=0.0)
    first = drive(counter, [5.0, 11.0])
    again = drive(counter, [5.0, 11.0, 5.0, 11.0])
    assert sum(e.checkpoints_passed for e in first) == 1
    assert sum(e.checkpoints_passed for e in again) == 0


def test_crossing_the_start_line_backwards_then_forwards_is_no_lap():
    counter = LapCounter(L, 10, s0=1.0)
    drive(counter, [99.0, 95.0, 99.0, 2.0, 3.0])
    assert counter.laps == 0 and counter.checkpoint_index == 0


def test_progress_wraps_across_the_start_line():
    counter = LapCounter(L, 10, s0=98.0)
    event = counter.update(1.0, 0.1, 0.1)
    assert event.progress_delta == pytest.approx(3.0)


def test_lap_fraction_never_falls_within_a_lap():
    counter = LapCounter(L, 10, s0=0.0)
    drive(counter, [10.0, 20.0, 30.0])
    drive(counter, [25.0, 20.0])
    assert counter.lap_fraction == pytest.approx(0.3)


def test_rejects_zero_checkpoints():
    with pytest.raises(ValueError, match="n_checkpoints"):
        LapCounter(L, 0, 0.0)
    assert math.isnan(LapCounter(L, 1, 0.0).update(1.0, 0.1, 0.1).lap_time)
