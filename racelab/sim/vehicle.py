"""Vehicle dynamics: a dynamic single-track (bicycle) model as small pure functions.

The car is a rigid body (pymunk does the integration and the collisions); these functions
compute the forces that act on it, in the body frame (x forward, y left), from the body-frame
velocity (vx, vy), the yaw rate r and the steering angle delta.

Tire slip. Each axle's tire sees the velocity of its contact point rotated into the wheel
frame; its slip angle is ``alpha = -atan2(v_lateral, max(|v_longitudinal|, v_low))``. The floor
``v_low`` keeps the stiff tire from oscillating at walking pace (an explicit step of a very
stiff lateral spring), the usual fix that f1tenth_gym makes by switching to a kinematic model.

Tire forces. Linear in slip and load, as in the F1TENTH gym single-track model
(f1tenth_gym ``dynamic_models.vehicle_dynamics_st``, from the CommonRoad single-track model):
``F_y = mu * C_S * F_z * alpha`` with static axle loads ``F_zf = m g l_r / L``,
``F_zr = m g l_f / L``, then saturated by the friction circle ``sqrt(F_x^2 + F_y^2) <= mu F_z``.
At the limit the car slides.

Where this differs from that model, on purpose: (1) slip angles are exact (``atan2`` of the
contact point's velocity, the front force rotated by ``delta``), where the ST model uses their
small-angle linearisation; (2) static axle loads, no load transfer (its ``h`` term with the
longitudinal acceleration); (3) the friction circle caps the forces (the ST model is linear at
any slip); (4) below ``v_low`` the slip angle's speed is floored, where the ST model switches
to the kinematic model below 0.5 m/s; (5) the drive is a force from the motor command with
brakes, drag and rolling resistance (below), where the ST model takes an acceleration input;
(6) pymunk integrates the rigid body and resolves contacts. At small slip, speed above
``v_low``, no drive force and no drag the two agree (tests/test_vehicle.py checks the state
derivatives against the published equations).

Longitudinal. The motor command u in [-1, 1]: u > 0 drives all four wheels (split evenly between the axles) with
``F = u m a_max min(1, v_switch / v)`` (constant force, then constant power), none above
``v_max`` (with ``power_throttle``, CarRacing's engine: ``F = m a_max min(1, |u| v_switch / v)``,
u sets the power and the force is capped, so a light throttle still pulls hard from standstill); u < 0 brakes both axles while rolling forward and reverses (to ``v_reverse``) once
stopped (``v_reverse = 0``: it only brakes, against the motion either way, as CarRacing's brake). Aerodynamic drag ``-c_d vx |vx|`` and rolling resistance ``-c_rr m g`` oppose motion;
brake and rolling resistance never reverse the car within one step (they stop it).

Steering servo: the wheel angle follows the command at most ``max_steer_rate`` rad/s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

G = 9.81


@dataclass(frozen=True)
class VehicleParams:
    name: str
    length: float  # m, body box
    width: float  # m
    lf: float  # m, centre of gravity to front axle
    lr: float  # m, centre of gravity to rear axle
    mass: float  # kg
    inertia: float  # kg m^2, yaw moment of inertia I_z
    mu: float  # tire-road friction coefficient
    c_sf: float  # 1/rad, front cornering stiffness per unit load
    c_sr: float  # 1/rad, rear cornering stiffness per unit load
    max_steer: float  # rad
    max_steer_rate: float  # rad/s
    max_accel: float  # m/s^2, motor at standstill
    v_switch: float  # m/s, above this the motor is power limited
    max_brake: float  # m/s^2
    v_max: float  # m/s
    v_reverse: float  # m/s, top reverse speed
    drag: float = 0.0  # N/(m/s)^2
    rolling_resistance: float = 0.01  # fraction of the weight
    v_low: float = 1.0  # m/s, slip-angle speed floor (see module docstring)
    speed_command: bool = False  # motor command is a target speed u * v_max (DeepRacer) instead of a force
    power_throttle: bool = False  # the command sets the motor's power, its force capped at m a_max (CarRacing's engine)

    @property
    def wheelbase(self) -> float:
        return self.lf + self.lr

    def scaled(self, **factors: float) -> "VehicleParams":
        """A copy with some parameters multiplied (domain randomisation), e.g. scaled(mu=0.9)."""
        return replace(self, **{k: getattr(self, k) * v for k, v in factors.items()})

    def speed_limited(self, limit_mps: "float | None") -> "VehicleParams":
        """A copy whose top speeds (forwards and backwards) are at most `limit_mps` (None: unchanged).
        Paper 001 limited its real car this way (1-3 m/s, its section 7.6) where the grip ran out."""
        if limit_mps is None:
            return self
        return replace(self, v_max=min(self.v_max, limit_mps), v_reverse=min(self.v_reverse, limit_mps))


# Paper 001 Table 3.4 geometry (length 0.535, width 0.295, wheelbase 0.330, l_f = l_r, max steer
# 0.35 rad); mass, inertia, friction, stiffness, steering rate and motor limits are the public
# F1TENTH gym defaults.
F1TENTH = VehicleParams(
    name="f1tenth", length=0.535, width=0.295, lf=0.165, lr=0.165, mass=3.74, inertia=0.04712,
    mu=1.0489, c_sf=4.718, c_sr=5.4562, max_steer=0.35, max_steer_rate=3.2, max_accel=9.51,
    v_switch=7.319, max_brake=9.51, v_max=20.0, v_reverse=5.0, drag=0.02)

# AWS DeepRacer (1:18): steering +/-30 deg and speeds up to 1 m/s as in paper 002 Table 1; the
# speed command follows DeepRacer's own action convention. Mass and size are approximate.
DEEPRACER = VehicleParams(
    name="deepracer", length=0.37, width=0.20, lf=0.0825, lr=0.0825, mass=1.5, inertia=0.022,
    mu=1.0, c_sf=4.718, c_sr=5.4562, max_steer=math.radians(30.0), max_steer_rate=4.0, max_accel=4.0,
    v_switch=1.0, max_brake=4.0, v_max=1.0, v_reverse=0.5, speed_command=True, v_low=0.3)

# Gymnasium CarRacing-v3's car at CARRACING_M_PER_UNIT: its hull is 5.0 x 2.76 units (wheels
# included), 0.535 x 0.295 m, the f1tenth car's size. Every other value is measured on CarRacing-v3
# itself (`racelab.experiments.carracing_calibration`): full gas accelerates at 45 units/s^2 until
# its power (2,500 units^2/s^3 per unit mass, so v_switch = 55.6 units/s) takes over, and gas 0.2
# (its discrete "gas") gives a fifth of that power; Box2D caps its speed at 100 units/s (2 units per
# 1/50 s step); wheels locked it stops at 219 units/s^2, the grip limit (mu = 23.4 / 9.81), and brake
# 0.8 at 155-218; full lock is 0.42 rad, reached at 3 rad/s; it has no drag or rolling resistance
# (it coasts at 100 units/s); its yaw inertia is 2.59 units^2 per unit mass. Off the road (grass)
# its tires keep 0.6 of their grip (`RaceEnv`'s ``off_road_grip``).
CARRACING_M_PER_UNIT = 0.107
CARRACING = VehicleParams(
    name="carracing", length=0.535, width=0.295, lf=0.1735, lr=0.1735, mass=3.74, inertia=0.1108,
    mu=2.39, c_sf=4.718, c_sr=5.4562, max_steer=0.42, max_steer_rate=3.0, max_accel=4.82,
    v_switch=5.95, max_brake=22.0, v_max=10.7, v_reverse=0.0, drag=0.0, rolling_resistance=0.0,
    power_throttle=True)

PRESETS = {p.name: p for p in (F1TENTH, DEEPRACER, CARRACING)}


def vehicle_preset(name: "str | VehicleParams") -> VehicleParams:
    if isinstance(name, VehicleParams):
        return name
    if name not in PRESETS:
        raise ValueError(f"unknown car preset {name!r}; known presets: {', '.join(sorted(PRESETS))}")
    return PRESETS[name]


# ----------------------------------------------------------------------------- pure functions

def steering_servo(delta: float, command: float, p: VehicleParams, dt: float) -> float:
    """Wheel angle after dt: moves toward command * max_steer at most max_steer_rate * dt."""
    target = command * p.max_steer
    step = p.max_steer_rate * dt
    return delta + min(step, max(-step, target - delta))


def motor_command(command: float, vx: float, p: VehicleParams) -> float:
    """The force-like motor command in [-1, 1]; a speed command becomes a proportional speed loop."""
    if not p.speed_command:
        return command
    target = command * p.v_max
    return min(1.0, max(-1.0, 4.0 * (target - vx) / max(p.v_max, 1e-9)))


def longitudinal_forces(vx: float, command: float, p: VehicleParams, dt: float) -> tuple[float, float]:
    """(front, rear) longitudinal tire forces in N from the motor command, before friction limits."""
    m = p.mass
    if command >= 0.0 or (vx <= 0.05 and p.v_reverse > 0.0):
        # Drive (forward, or backward once stopped): four-wheel drive split evenly, constant force
        # then constant power.
        speed = abs(vx)
        top = p.v_max if command >= 0.0 else p.v_reverse
        if speed >= top and (vx >= 0.0) == (command >= 0.0):
            return 0.0, 0.0
        if p.power_throttle:
            drive = math.copysign(m * p.max_accel * min(1.0, abs(command) * p.v_switch / max(speed, 1e-9)), command)
        else:
            drive = command * m * p.max_accel * min(1.0, p.v_switch / max(speed, 1e-9))
        return 0.5 * drive, 0.5 * drive
    # Braking (rolling forward, or any way without reverse): both axles against the motion, never
    # enough to reverse it within the step.
    brake = math.copysign(min(-command * m * p.max_brake, m * abs(vx) / dt), vx)
    return -0.5 * brake, -0.5 * brake


def resistance_force(vx: float, p: VehicleParams, dt: float) -> float:
    """Drag plus rolling resistance along the body x axis; stops the car but never reverses it."""
    rolling = min(p.rolling_resistance * p.mass * G, p.mass * abs(vx) / dt)
    return -math.copysign(rolling, vx) - p.drag * vx * abs(vx)


def slip_angle(v_long: float, v_lat: float, v_low: float) -> float:
    """Tire slip angle from the contact point's velocity in the wheel frame."""
    return -math.atan2(v_lat, max(abs(v_long), v_low))


def friction_circle(fx: float, fy: float, limit: float) -> tuple[float, float]:
    """Scale (fx, fy) down onto the circle of radius limit = mu * F_z when it lies outside."""
    norm = math.hypot(fx, fy)
    if norm <= limit:
        return fx, fy
    k = limit / norm
    return fx * k, fy * k


def body_forces(vx: float, vy: float, r: float, delta: float, command: float, p: VehicleParams,
                dt: float, grip: tuple[float, float] = (1.0, 1.0)) -> tuple[float, float, float]:
    """Total body-frame force (Fx, Fy) and yaw moment Mz on the car for one step. `grip` (front,
    rear) scales each axle's friction circle, not its stiffness: a tire on grass slides sooner."""
    L = p.wheelbase
    fz_front = p.mass * G * p.lr / L
    fz_rear = p.mass * G * p.lf / L
    fx_front, fx_rear = longitudinal_forces(vx, motor_command(command, vx, p), p, dt)
    cos_d, sin_d = math.cos(delta), math.sin(delta)
    # Front contact point velocity in the wheel frame (the wheel is turned by delta).
    vfx, vfy = vx, vy + p.lf * r
    alpha_front = slip_angle(cos_d * vfx + sin_d * vfy, -sin_d * vfx + cos_d * vfy, p.v_low)
    alpha_rear = slip_angle(vx, vy - p.lr * r, p.v_low)
    fx_front, fy_front = friction_circle(fx_front, p.mu * p.c_sf * fz_front * alpha_front, grip[0] * p.mu * fz_front)
    fx_rear, fy_rear = friction_circle(fx_rear, p.mu * p.c_sr * fz_rear * alpha_rear, grip[1] * p.mu * fz_rear)
    # Front tire forces act in the wheel frame: rotate them by delta into the body frame.
    front_x = cos_d * fx_front - sin_d * fy_front
    front_y = sin_d * fx_front + cos_d * fy_front
    fx = front_x + fx_rear + resistance_force(vx, p, dt)
    fy = front_y + fy_rear
    mz = p.lf * front_y - p.lr * fy_rear
    return fx, fy, mz
