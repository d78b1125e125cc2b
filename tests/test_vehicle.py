import math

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
