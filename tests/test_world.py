import numpy as np
import pymunk
import pytest

from racelab.sim.track import load_track, track_names
from racelab.sim.world import WALL, World


@pytest.mark.parametrize("runoff", [0.0, 1.0])
@pytest.mark.parametrize("name", track_names())
def test_no_wall_stands_on_the_road(name, runoff):
    track = load_track(name)
    world = World(track, runoff)
    rng = np.random.default_rng(0)
    s = rng.uniform(0, track.length, 3000)
    share = rng.uniform(-0.97, 0.97, 3000)
    inside = []
    for si, k in zip(s, share):
        i = int(track.index_at(si))
        d = k * (track.w_left[i] if k > 0 else track.w_right[i])
        x, y, _ = track.pose_at(si, d)
        hit = world.space.point_query_nearest((x, y), 0.0, pymunk.ShapeFilter())
        if hit is not None and hit.shape.collision_type == WALL:
            inside.append((round(si, 2), round(d, 2)))
    assert not inside, f"road points inside walls at (s, d) = {inside[:5]}"
