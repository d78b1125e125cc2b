"""``racelab/F1TenthGenerated-v0``: paper 001's setup on a new generated track every episode.

`GeneratedTrackEnv` also serves ``racelab/TileRace-v0`` with ``track="generated"`` (chapter 04:
CarRacing's new random track every episode, `racelab.envs.setups.make_tiles`); `GENERATOR_IDS`
are the ids that take the generator's arguments.

Chapter 06 trains one TD3 agent on many tracks and evaluates it zero-shot on the paper's four
(columbia, austria, treitlstrasse, ciirc) and on generated tracks it never saw: training draws
its tracks from `TRAINING_SEEDS`, held-out evaluation from `HELD_OUT_SEEDS` (``track_seeds=(0,
1000)``). A track seed names one track (`generated_track`), so a seed range is a set of tracks.
"""
from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np

from racelab.envs.env import RaceEnv, _integer, _pair, _real, _Rule, convert_arguments
from racelab.envs.setups import F1TENTH, make_f1tenth, stacked
from racelab.sim.track import Track
from racelab.sim.track_generator import random_track

ENV_ID = "racelab/F1TenthGenerated-v0"
TILES_ID = "racelab/TileRace-v0"  # with track="generated" (`racelab.envs.setups.make_tiles`)
GENERATOR_IDS = (ENV_ID, TILES_ID)
GENERATED = "generated"  # the `track` that means "a new generated track every episode"
TRAINING_SEEDS = (1000, 1_000_000)
HELD_OUT_SEEDS = (0, 1000)
# Spanning the paper's tracks: CIIRC is 38.2 m long and 1.9 m wide, Columbia 61.2 m and 3.55 m.
TRACK_LENGTH_M = (40.0, 100.0)
TRACK_WIDTH_M = (1.8, 3.6)
# One control point of the generator per this many track widths of length, within CORNERS: more
# on a short wide track would rarely pass the generator's radius and clearance checks (seconds of
# redrawing, or none in its 1000 draws).
CORNER_EVERY_WIDTHS = 2.5
CORNERS = (5, 12)
MIN_LENGTH_WIDTHS = 10.0  # the shortest track is at least this many of the widest track's widths
SIZE_STREAM = 1  # seeds the length and width draws apart from the generator's own stream
CACHED_TRACKS = 256
MAX_SEED = 10**12

ARGUMENTS: dict[str, _Rule] = {
    "track_seeds": _pair(_integer(0, MAX_SEED), "(low, high) with low < high (half-open)"),
    "track_length_m": _pair(_real(20.0, 1000.0), "(low, high) m with low <= high", ordered=True),
    "track_width_m": _pair(_real(0.5, 10.0), "(low, high) m with low <= high", ordered=True),
}
DEFAULTS = {"track_seeds": TRAINING_SEEDS, "track_length_m": TRACK_LENGTH_M, "track_width_m": TRACK_WIDTH_M}


def validate_generator_kwargs(kwargs: dict, env_id: str = ENV_ID, defaults: dict | None = None) -> dict:
    """The generator's arguments (`ARGUMENTS`, ``defaults`` filled in: `DEFAULTS` if None) in their
    normal form, or ValueError naming the env id, the argument, its value and what is allowed."""
    config = convert_arguments(env_id, ARGUMENTS, DEFAULTS if defaults is None else defaults, kwargs)
    low, high = config["track_seeds"]
    if not low < high:
        raise ValueError(f"{env_id} argument track_seeds={kwargs['track_seeds']!r} is not allowed: the range "
                         f"(low, high) is half-open, so low < high, e.g. {list(HELD_OUT_SEEDS)} (held-out tracks)")
    shortest, widest = config["track_length_m"][0], config["track_width_m"][1]
    if shortest < MIN_LENGTH_WIDTHS * widest:
        raise ValueError(f"{env_id} argument track_length_m={kwargs['track_length_m']!r} is not allowed: its low "
                         f"must be at least {MIN_LENGTH_WIDTHS:g} x the widest track_width_m ({widest:g} m), "
                         f"so {MIN_LENGTH_WIDTHS * widest:g} m; lengthen it or narrow the widths")
    return config


@functools.lru_cache(maxsize=CACHED_TRACKS)
def generated_track(seed: int, length_m: tuple = TRACK_LENGTH_M, width_m: tuple = TRACK_WIDTH_M) -> Track:
    """Track `seed`: `random_track(seed, L, W, n)` with L ~ U(length_m), W ~ U(width_m) drawn
    from ``default_rng((seed, SIZE_STREAM))`` and n = clip(round(L / (CORNER_EVERY_WIDTHS W)),
    *CORNERS) control points; the same seed and ranges give the same track, bit for bit (cached)."""
    sizes = np.random.default_rng((seed, SIZE_STREAM))
    length, width = float(sizes.uniform(*length_m)), float(sizes.uniform(*width_m))
    corners = int(np.clip(round(length / (CORNER_EVERY_WIDTHS * width)), *CORNERS))
    try:
        return random_track(seed, length, width, corners)
    except RuntimeError as exc:
        raise RuntimeError(f"{exc}: give {ENV_ID} longer track_length_m or narrower track_width_m") from None


class GeneratedTrackEnv(RaceEnv):
    """`RaceEnv` on a new generated track (`generated_track`) every episode.

    ## Description

    At every ``reset`` the env draws a track seed k uniformly from ``track_seeds`` (half-open)
    with its own ``np_random``, lays the world on track k (its walls and lidar segments) and then
    resets as `RaceEnv` does (the spawn drawn from the same generator). So ``reset(seed=...)``
    replays the same track and episode, bit for bit, and ``reset()`` continues the generator
    (restoring ``env.unwrapped.np_random`` restores the tracks that follow). Before the first
    reset the env stands on the range's first track.

    ## Action and observation spaces

    `RaceEnv`'s for the same arguments: they do not depend on the track.

    ## Episode end, rewards, starting state

    As `RaceEnv`'s. ``info`` also holds ``track_seed`` (k); ``env.unwrapped.track`` is the track.

    ## Arguments

    Every `RaceEnv` argument but ``track`` and ``reference_line`` (a line on one track), ``env_id``
    (the id named in errors), and:

    | name | type | unit | default | meaning |
    | --- | --- | --- | --- | --- |
    | track_seeds | (int, int) | - | TRAINING_SEEDS (1000, 1_000_000) | track seeds [low, high); HELD_OUT_SEEDS = (0, 1000) |
    | track_length_m | (float, float) | m | TRACK_LENGTH_M (40, 100) | centerline length range, in [20, 1000] |
    | track_width_m | (float, float) | m | TRACK_WIDTH_M (1.8, 3.6) | constant track width range, in [0.5, 10] |

    The shortest length must be at least `MIN_LENGTH_WIDTHS` (10) of the widest widths.

    ## Version history

    - v0 (``racelab/F1TenthGenerated-v0``): the first version.
    """

    def __init__(self, track_seeds=TRAINING_SEEDS, track_length_m=TRACK_LENGTH_M, track_width_m=TRACK_WIDTH_M,
                 env_id: str = ENV_ID, **kwargs):
        self.generator = validate_generator_kwargs(dict(track_seeds=track_seeds, track_length_m=track_length_m,
                                                        track_width_m=track_width_m), env_id)
        for name in ("track", "reference_line"):
            if kwargs.get(name) is not None:
                raise ValueError(f"{env_id} argument {name} is not allowed with track={GENERATED!r}: the track "
                                 f"changes every episode (give track=NAME to drive one track)")
        self.track_seed = self.generator["track_seeds"][0]
        super().__init__(track=self._generated(self.track_seed), **kwargs)

    def _generated(self, seed: int) -> Track:
        return generated_track(seed, self.generator["track_length_m"], self.generator["track_width_m"])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        gym.Env.reset(self, seed=seed)  # seeds np_random: the track seed, then RaceEnv's spawn
        self.track_seed = int(self.np_random.integers(*self.generator["track_seeds"]))
        self.lay_track(self._generated(self.track_seed))
        return super().reset(options=options)

    def _info(self, terms: dict) -> dict:
        return {**super()._info(terms), "track_seed": self.track_seed}


def make_f1tenth_generated(track=GENERATED, track_seeds=TRAINING_SEEDS, track_length_m=TRACK_LENGTH_M,
                           track_width_m=TRACK_WIDTH_M, frame_stack: int = 1, **kwargs):
    """``racelab/F1TenthGenerated-v0`` (paper 001, chapter 06): `make_f1tenth` (``F1Tenth-v0``,
    the `F1TENTH` preset) on a new generated track every episode (`GeneratedTrackEnv`), drawn from
    ``track_seeds`` (default `TRAINING_SEEDS`; held-out tracks: `HELD_OUT_SEEDS`), ``track_length_m``
    and ``track_width_m`` long and wide.

    `track`: `GENERATED` ("generated", the default) draws a track per episode. Any other track
    (a shipped name or a CSV path) gives exactly ``F1Tenth-v0`` on that track (the generator's
    arguments are checked, then unused; no ``info["track_seed"]``), so a checkpoint trained on
    generated tracks, whose metadata records ``track="generated"``, is evaluated zero-shot with
    ``racelab evaluate --checkpoint P --track columbia`` (``racelab train`` refuses this id with a
    named track: that is ``F1Tenth-v0``'s run). `frame_stack` as `make_f1tenth`'s. Other keywords
    override `F1TENTH` (any `RaceEnv` argument)."""
    generator = dict(track_seeds=track_seeds, track_length_m=track_length_m, track_width_m=track_width_m)
    if isinstance(track, str) and track == GENERATED:
        preset = {k: v for k, v in F1TENTH.items() if k != "track"}
        return stacked(GeneratedTrackEnv(**generator, **{**preset, **kwargs}), frame_stack, "F1TenthGenerated")
    validate_generator_kwargs(generator)
    return make_f1tenth(track=track, frame_stack=frame_stack, **kwargs)
