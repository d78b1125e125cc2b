import math

import numpy as np
import pytest

from racelab.control import MPC, kinematic_bicycle_step, linearise

MPC_DT = 0.04  # 25 Hz, the control rate of paper 000
CONTROL_EVERY = 4  # plant steps (0.01 s) per MPC step


def test_bicycle_drives_straight_and_accelerates():
    state = kinematic_bicycle_step([0.0, 0.0, 0.0, 2.0], 1.0, 0.0, 0.33, 0.1)
    np.testing.assert_allclose(state, [0.2, 0.0, 0.0, 2.1])


def test_bicycle_with_constant_steering_drives_the_circle_of_radius_l_over_tan_delta():
    wheelbase, delta, speed, dt = 0.33, 0.2, 2.0, 1e-4
    radius = wheelbase / math.tan(delta)
    state = np.array([0.0, 0.0, 0.0, speed])
    for _ in range(int(round(math.pi * radius / speed / dt))):  # half a circle
        state = kinematic_bicycle_step(state, 0.0, delta, wheelbase, dt)
    np.testing.assert_allclose(state[:3], [0.0, 2 * radius, math.pi], atol=2e-3)


def test_bicycle_step_is_vectorised():
    states = np.array([[0.0, 0.0, 0.0, 1.0], [1.0, 1.0, 1.0, 2.0]])
    batch = kinematic_bicycle_step(states, np.array([0.5, -0.5]), np.array([0.1, -0.1]), 0.33, 0.05)
    single = kinematic_bicycle_step(states[1], -0.5, -0.1, 0.33, 0.05)
    np.testing.assert_allclose(batch[1], single)


def test_linearisation_matches_finite_differences():
    rng = np.random.default_rng(0)
    state = np.array([[1.0, -2.0, 0.7, 3.0]])
    a, delta = np.array([0.5]), np.array([0.15])
    A, B, c = linearise(state, a, delta, 0.33, 0.05)
    eps = 1e-6
    for i in range(4):
        bump = np.zeros(4)
        bump[i] = eps
        numeric = (kinematic_bicycle_step(state[0] + bump, a[0], delta[0], 0.33, 0.05)
                   - kinematic_bicycle_step(state[0] - bump, a[0], delta[0], 0.33, 0.05)) / (2 * eps)
        np.testing.assert_allclose(A[0, :, i], numeric, atol=1e-8)
    numeric_delta = (kinematic_bicycle_step(state[0], a[0], delta[0] + eps, 0.33, 0.05)
                     - kinematic_bicycle_step(state[0], a[0], delta[0] - eps, 0.33, 0.05)) / (2 * eps)
    np.testing.assert_allclose(B[0, :, 1], numeric_delta, atol=1e-8)
    # At the linearisation point the affine model is exact.
    exact = kinematic_bicycle_step(state[0], a[0], delta[0], 0.33, 0.05)
    np.testing.assert_allclose(A[0] @ state[0] + B[0] @ [a[0], delta[0]] + c[0], exact, atol=1e-12)
    # Nearby, it is a first-order approximation.
    near = state[0] + rng.normal(0, 1e-3, 4)
    error = A[0] @ near + B[0] @ [a[0], delta[0]] + c[0] - kinematic_bicycle_step(near, a[0], delta[0], 0.33, 0.05)
    assert np.abs(error).max() < 1e-5


@pytest.mark.parametrize("track_name", ["ellipse", "wavy"])
@pytest.mark.parametrize("line_name", ["centerline", "racing_line"])
def test_closed_loop_lap_within_the_track_and_the_limits(tracks, lines, drive, car, track_name, line_name):
    track, line = tracks[track_name], lines[track_name][line_name]
    max_steer_rate = 3.2
    mpc = MPC(line, wheelbase=car.wheelbase, max_steer=car.max_steer, max_steer_rate=max_steer_rate,
              a_min=-6.0, a_max=4.0, horizon=15, dt=MPC_DT)
    solve_times = []

    def command(state, steering):
        target = mpc.action(*state, steering)
        solve_times.append(mpc.last_solve_seconds)
        return target

    # The MPC's target speed is one MPC step ahead: a servo gain of 1 / (a_max dt) asks the
    # plant for the acceleration the MPC planned.
    lap = drive(track, command, control_every=CONTROL_EVERY, speed_gain=1.0 / (4.0 * MPC_DT))
    print(f"\nMPC on {track_name} {line_name}: lap {lap.lap_time} s (estimate {line.lap_time:.2f} s), median solve "
          f"{np.median(solve_times) * 1e3:.2f} ms, max {np.max(solve_times) * 1e3:.2f} ms")
    assert lap.lap_time is not None, f"no lap: worst offset {lap.worst_offset_ratio:.2f} of the width"
    assert lap.worst_offset_ratio < 1.0
    assert lap.lap_time < 1.3 * line.lap_time
    commands = np.array(lap.commands)  # target speed, steering, steering before
    assert np.all(np.abs(commands[:, 1]) <= car.max_steer + 1e-12)
    assert np.all(np.abs(commands[:, 1] - commands[:, 2]) <= max_steer_rate * MPC_DT + 1e-9)
    assert mpc.last_status == "solved"


def test_target_speed_respects_v_max(lines):
    line = lines["ellipse"]["racing_line"]
    mpc = MPC(line, v_max=2.0)
    (x, y), psi = line.xy[0], line.psi[0]
    speed, steering = 1.0, 0.0
    for _ in range(100):  # drive the model itself at the MPC's commands
        target, steering = mpc.action(x, y, psi, speed, steering)
        assert target <= 2.0 + 1e-9
        x, y, psi, speed = kinematic_bicycle_step([x, y, psi, speed], (target - speed) / mpc.dt, steering,
                                                  mpc.wheelbase, mpc.dt)
    assert speed == pytest.approx(2.0, abs=0.05)
