"""Lap timing: progress since the spawn, checkpoints passed in order, laps and lap times.

A lap is one track length of progress from where the car started, so a random spawn gives
a full flying lap from there. The N checkpoints of a lap sit every L/N metres of progress
from the lap's start; the N-th is the finish. Progress is measured along the centerline
(the change of the Frenet coordinate s, wrapped across the start line), and a checkpoint is
passed only when progress first goes beyond it: driving backwards, then forwards over the
same ground again, or crossing the start line backwards earns nothing.
Lap times are interpolated within the step at which the finish was crossed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class LapEvents:
    """What happened to lap timing during one step."""
    progress_delta: float  # m along the centerline, negative when driving backwards
    checkpoints_passed: int  # new checkpoints this step (0, 1 or more)
    lap_completed: bool
    lap_time: float  # s, the lap just completed (nan if none)


def progress_delta(s_new: float, s_old: float, length: float) -> float:
    """Progress from Frenet coordinate s_old to s_new on a loop of `length`: the shorter way round.

    Wrapping to [-L/2, L/2) makes crossing the start line forwards (s from near L to near 0)
    a small positive step instead of a jump of -L."""
    half = 0.5 * length
    return (s_new - s_old + half) % length - half


class LapCounter:
    def __init__(self, length: float, n_checkpoints: int, s0: float, time: float = 0.0):
        if n_checkpoints < 1:
            raise ValueError(f"n_checkpoints must be >= 1, got {n_checkpoints}")
        self.length = length
        self.n_checkpoints = n_checkpoints
        self.s = s0
        self.progress = 0.0  # m since the spawn (signed)
        self.furthest = 0.0  # the largest progress reached
        self.next_checkpoint = 1  # counted from the spawn over all laps
        self.laps = 0
        self.lap_start_time = time
        self.lap_times: list[float] = []

    @property
    def checkpoint_index(self) -> int:
        """Checkpoints passed in the current lap (0 .. N-1)."""
        return (self.next_checkpoint - 1) % self.n_checkpoints

    @property
    def lap_fraction(self) -> float:
        """Share of the current lap covered so far, in [0, 1]: the furthest point reached, so it never falls."""
        return min(1.0, max(0.0, self.furthest / self.length - self.laps))

    def update(self, s: float, time: float, dt: float) -> LapEvents:
        """Advance to the car's new Frenet progress s at simulated `time`; dt is the step length."""
        delta = progress_delta(s, self.s, self.length)
        self.s = s
        self.progress += delta
        self.furthest = max(self.furthest, self.progress)
        spacing = self.length / self.n_checkpoints
        passed, lap_time = 0, math.nan
        while self.progress >= self.next_checkpoint * spacing:
            mark = self.next_checkpoint * spacing
            self.next_checkpoint += 1
            passed += 1
            if (self.next_checkpoint - 1) % self.n_checkpoints == 0:
                crossed = time - dt * (self.progress - mark) / delta  # interpolate inside the step
                lap_time = crossed - self.lap_start_time
                self.lap_start_time = crossed
                self.lap_times.append(lap_time)
                self.laps += 1
        return LapEvents(delta, passed, not math.isnan(lap_time), lap_time)
