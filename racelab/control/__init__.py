"""Classical controllers: Follow the Gap, pure pursuit, MPC, and the racing line they follow.

Every controller answers `.action(...)` with the same pair (target_speed_mps, steering_rad),
steering positive to the left; `to_action` turns that pair into the simulator's
normalised [motor, steering] action:

    line = minimum_curvature_line(track, margin=0.25)
    controller = make_controller("pure_pursuit", line_xy=line.xy, speeds=line.vx)
    target_speed, steering = controller.action(x, y, yaw, speed)
    action = to_action(target_speed, steering, speed, max_steer=0.35)
"""
from racelab.control.follow_the_gap import FollowTheGap, best_point, preprocess, safety_bubble, widest_gap
from racelab.control.mpc import MPC, MPCWeights, kinematic_bicycle_step, linearise
from racelab.sim.path import ClosedPath
from racelab.control.pure_pursuit import PurePursuit, pure_pursuit_steering
from racelab.control.racing_line import (RacingLine, SpeedLimits, acceleration_profile, centerline,
                                         minimum_curvature_line, speed_profile)
from racelab.control.speed_servo import discrete_action, to_action

CONTROLLERS = {"ftg": FollowTheGap, "pure_pursuit": PurePursuit, "mpc": MPC}


def make_controller(name: str, *args, **kwargs):
    """A controller by name (see CONTROLLERS); the other arguments go to its constructor."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; valid names: {', '.join(CONTROLLERS)}")
    return CONTROLLERS[name](*args, **kwargs)


__all__ = [
    "CONTROLLERS", "ClosedPath", "FollowTheGap", "MPC", "MPCWeights", "PurePursuit", "RacingLine", "SpeedLimits",
    "acceleration_profile", "best_point", "centerline", "kinematic_bicycle_step", "linearise", "make_controller",
    "minimum_curvature_line", "preprocess", "pure_pursuit_steering", "safety_bubble", "speed_profile",
    "discrete_action", "to_action", "widest_gap",
]
