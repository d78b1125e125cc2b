"""What separates a real car from the simulated one, one piece per effect (`RaceEnv` arguments).

- tyre friction: ``friction_scale`` multiplies the car's ``mu`` (`RaceEnv` scales its
  `VehicleParams`); the grip-limited cornering speed ``sqrt(mu g R)`` falls with its square root.
- lidar range noise: ``lidar_noise_std`` (m), Gaussian noise on every beam drawn from the env's
  generator (`racelab.envs.sensors`), so a seed replays the same noise.
- actuation delay: ``action_delay_s``, `ActionDelay` below: the car executes the command of
  ``k = round(delay / dt)`` control steps ago.
- the speed limit: ``speed_limit_mps`` (`VehicleParams.speed_limited`).

Each of ``lidar_noise_std`` and ``action_delay_s`` is a value, or a ``(low, high)`` range that
`episode_value` draws from the reset generator at every reset (domain randomisation; the car's
own parameters, friction among them, are randomised by ``domain_randomization``).
"""
from __future__ import annotations

from collections import deque

import numpy as np


def episode_value(setting, rng: np.random.Generator) -> float:
    """This episode's value of a setting given as a value (returned, nothing drawn, so fixed
    settings leave the episode's other draws unchanged) or a ``(low, high)`` range (uniform)."""
    if isinstance(setting, tuple):
        low, high = setting
        return float(rng.uniform(low, high))
    return float(setting)


def delay_steps(delay_s: float, dt: float) -> int:
    """Control steps of a delay of `delay_s` seconds at control step `dt`, to the nearest step."""
    return int(round(delay_s / dt))


class ActionDelay:
    """A first-in first-out line of the last ``k`` commands: `push` takes this step's command and
    returns the one the car executes now, the command of ``k`` steps ago (``a_exec[t] = a[t - k]``),
    ``(0, 0)`` (no motor, wheels straight) for the first ``k`` steps of an episode. ``k = 0``
    passes every command through."""

    def __init__(self, steps: int):
        self.steps = steps
        self._line = deque([(0.0, 0.0)] * steps)

    def push(self, command: tuple[float, float]) -> tuple[float, float]:
        if not self.steps:
            return command
        self._line.append(command)
        return self._line.popleft()
