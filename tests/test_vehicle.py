import math
from dataclasses import replace

import pymunk
import pytest

from racelab.sim.vehicle import (DEEPRACER, F1TENTH, G, body_forces, friction_circle, longitudinal_forces,
                             resistance_force, slip_angle, steering_servo, vehicle_preset)
from racelab.sim.world import Car

P = F1TENTH


def test_steering_servo_is_rate_limited_and_reaches_the_target():
    delta = steering_servo(0.0, 1.0, P, 0.01)
    assert delta == pytest.approx(P.max_steer_rate * 0.01)
    for _ in range(100):
        delta = steering_servo(delta, 1.0, P, 0.01)
    assert delta == pytest.approx(P.max_steer)
    assert steering_servo(delta, -1.0, P, 0.01) == pytest.approx(P.max_steer - P.max_steer_rate * 0.01)


def test_friction_circle_keeps_forces_inside_and_scales_forces_outside():
    assert friction_circle(3.0, 4.0, 5.0) == (3.0, 4.0)
    fx, fy = friction_circle(6.0, 8.0, 5.0)
    assert math.hypot(fx, fy) == pytest.approx(5.0)
    assert fy / fx == pytest.approx(8.0 / 6.0)


def test_slip_angle_opposes_lateral_motion_and_is_floored_at_low_speed():
    assert slip_angle(10.0, 1.0, 1.0) == pytest.approx(-math.atan2(1.0, 10.0))
    assert slip_angle(0.0, 0.5, 1.0) == pytest.approx(-math.atan2(0.5, 1.0))
    assert slip_angle(-10.0, 1.0, 1.0) == pytest.approx(slip_angle(10.0, 1.0, 1.0))


def test_motor_full_throttle_constant_force_then_power_limited_then_off():
    front, rear = longitudinal_forces(0.0, 1.0, P, 0.01)
    assert front + rear == pytest.approx(P.mass * P.max_accel)
    fast = sum(longitudinal_forces(2 * P.v_switch, 1.0, P, 0.01))
    assert fast == pytest.approx(0.5 * P.mass * P.max_accel)
    assert sum(longitudinal_forces(P.v_max + 0.1, 1.0, P, 0.01)) == 0.0


def test_brake_never_reverses_the_car_and_reverse_starts_once_stopped():
    brake = sum(longitudinal_forces(0.06, -1.0, P, 0.01))
    assert -brake * 0.01 / P.mass <= 0.06 + 1e-12  # stops, does not push backwards
    assert sum(longitudinal_forces(0.0, -1.0, P, 0.01)) < 0.0  # reverse drive
    assert sum(longitudinal_forces(-P.v_reverse - 0.1, -1.0, P, 0.01)) == 0.0  # reverse top speed


def test_without_reverse_a_negative_command_only_brakes_against_the_motion():
    forward_only = replace(P, v_reverse=0.0)
    assert sum(longitudinal_forces(0.0, -1.0, forward_only, 0.01)) == 0.0  # stopped: no reverse drive
    assert sum(longitudinal_forces(0.03, -1.0, forward_only, 0.01)) == pytest.approx(-P.mass * 0.03 / 0.01)
    backwards = sum(longitudinal_forces(-1.0, -1.0, forward_only, 0.01))
    assert backwards == pytest.approx(P.mass * P.max_brake)  # rolling backwards: braked forwards, capped
    assert sum(longitudinal_forces(2.0, -1.0, forward_only, 0.01)) == sum(longitudinal_forces(2.0, -1.0, P, 0.01))


def test_resistance_opposes_motion_without_reversing_it():
    assert resistance_force(5.0, P, 0.01) < 0 < resistance_force(-5.0, P, 0.01)
    assert abs(resistance_force(1e-4, P, 0.01)) * 0.01 / P.mass <= 1e-4 + 1e-12


def test_body_forces_straight_line_are_longitudinal_only():
    fx, fy, mz = body_forces(5.0, 0.0, 0.0, 0.0, 0.5, P, 0.01)
    assert fx > 0 and fy == pytest.approx(0.0) and mz == pytest.approx(0.0)


def test_body_forces_steering_left_pushes_left_and_yaws_left():
    _, fy, mz = body_forces(5.0, 0.0, 0.0, 0.1, 0.0, P, 0.01)
    assert fy > 0 and mz > 0


def _steady_turn(params, speed, command, seconds=6.0, accelerations=None):
    space = pymunk.Space()
    car = Car(space, params)
    car.place(0.0, 0.0, 0.0, speed)
    for _ in range(int(seconds / 0.01)):
        before = car.body.velocity
        car.apply_controls(max(-1.0, min(1.0, 2.0 * (speed - car.vx))), command, 0.01)
        space.step(0.01)
        car.read_state()
        if accelerations is not None:
            accelerations.append(abs(car.body.velocity - before) / 0.01)
    return car.vx, car.vy, car.yaw_rate


def test_slow_turn_radius_is_close_to_the_kinematic_bicycle():
    vx, vy, r = _steady_turn(P, 1.5, 0.5)
    radius = math.hypot(vx, vy) / r
    kinematic = P.wheelbase / math.tan(0.5 * P.max_steer)
    assert radius == pytest.approx(kinematic, rel=0.15)


def test_at_the_limit_the_car_slides_and_grip_caps_its_acceleration():
    accelerations = []
    vx, vy, r = _steady_turn(P, 8.0, 1.0, seconds=2.0, accelerations=accelerations)
    assert max(accelerations) <= 1.05 * P.mu * G  # the friction circle holds
    assert max(accelerations) > 0.8 * P.mu * G  # and the turn uses it
    assert abs(math.atan2(vy, vx)) > math.radians(5)  # side-slip: the car slides


def test_deepracer_motor_is_a_speed_command():
    space = pymunk.Space()
    car = Car(space, DEEPRACER)
    car.place(0.0, 0.0, 0.0)
    for _ in range(400):
        car.apply_controls(0.6, 0.0, 0.01)
        space.step(0.01)
        car.read_state()
    assert car.vx == pytest.approx(0.6 * DEEPRACER.v_max, abs=0.03)


def test_unknown_preset_lists_the_known_ones():
    with pytest.raises(ValueError, match="deepracer, f1tenth"):
        vehicle_preset("kart")


def _single_track_derivatives(v, beta, r, delta, accel, p, h=0.0):
    """(dv/dt, dbeta/dt, dr/dt) of the dynamic single-track model, written out from its published
    equations: CommonRoad's vehicle models (Althoff et al., "CommonRoad: Vehicle Models", ST model)
    as used by the F1TENTH gym (github.com/f1tenth/f1tenth_gym, gym/f110_gym/envs/dynamic_models.py,
    `vehicle_dynamics_st`, the branch for |v| >= 0.5 m/s). State: speed v, side-slip angle beta at
    the centre of gravity, yaw rate r, steering angle delta; input: longitudinal acceleration.
    The axle forces are F_yf = mu C_Sf F_zf alpha_f, F_yr = mu C_Sr F_zr alpha_r with
    F_zf = m (g l_r - a h) / L, F_zr = m (g l_f + a h) / L and the small-angle slip angles
    alpha_f = delta - beta - l_f r / v, alpha_r = -beta + l_r r / v."""
    mu, m, inertia, lf, lr, c_sf, c_sr = p.mu, p.mass, p.inertia, p.lf, p.lr, p.c_sf, p.c_sr
    L = lf + lr
    front, rear = G * lr - accel * h, G * lf + accel * h
    dr = (-mu * m / (v * inertia * L) * (lf ** 2 * c_sf * front + lr ** 2 * c_sr * rear) * r
          + mu * m / (inertia * L) * (lr * c_sr * rear - lf * c_sf * front) * beta
          + mu * m / (inertia * L) * lf * c_sf * front * delta)
    dbeta = ((mu / (v ** 2 * L) * (c_sr * rear * lr - c_sf * front * lf) - 1.0) * r
             - mu / (v * L) * (c_sr * rear + c_sf * front) * beta
             + mu / (v * L) * c_sf * front * delta)
    return accel, dbeta, dr


def _racelab_derivatives(v, beta, r, delta, p):
    """The same three derivatives from racelab's body forces: in the rotating body frame
    dvx/dt = F_x/m + r vy and dvy/dt = F_y/m - r vx, so dv/dt = (vx F_x + vy F_y) / (m v),
    dbeta/dt = (vx F_y - vy F_x) / (m v^2) - r and dr/dt = M_z / I."""
    vx, vy = v * math.cos(beta), v * math.sin(beta)
    fx, fy, mz = body_forces(vx, vy, r, delta, 0.0, p, 0.01)
    return (vx * fx + vy * fy) / (p.mass * v), (vx * fy - vy * fx) / (p.mass * v * v) - r, mz / p.inertia


# Small slip (the ST model's slip angles are the small-angle form of racelab's), speeds above
# v_low and 0.5 m/s (no low-speed handling in either), tire forces well inside the friction circle.
STATES = [(3.0, 0.004, 0.02, 0.01), (6.0, -0.003, -0.05, -0.008), (10.0, 0.001, 0.03, 0.004)]


@pytest.mark.parametrize("preset", [F1TENTH, DEEPRACER], ids=lambda p: p.name)
@pytest.mark.parametrize("state", STATES)
def test_tire_forces_match_the_published_single_track_model(preset, state):
    # No drive force, drag or rolling resistance, and the motor as a force command: the ST model's
    # input is an acceleration, here 0.
    p = replace(preset, drag=0.0, rolling_resistance=0.0, speed_command=False)
    expected = _single_track_derivatives(*state, accel=0.0, p=p)
    got = _racelab_derivatives(*state, p)
    assert got[1] == pytest.approx(expected[1], rel=2e-4)  # without mu in F_y the f1tenth car is 5 % off
    assert got[2] == pytest.approx(expected[2], rel=2e-4)
    assert abs(got[0] - expected[0]) < 2e-3  # m/s^2: the turned front tire's drag, second order in the slip
