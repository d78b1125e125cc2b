import numpy as np
import pytest

from racelab.control import RacingLine, SpeedLimits, centerline, minimum_curvature_line, speed_profile
from racelab.control.racing_line import CSV_HEADER
from racelab.sim.track import Track

LIMITS = dict(v_max=6.0, a_lat_max=5.0, a_long_max=3.0, a_brake_max=4.0)
TOLERANCE = 1e-9


def straight_and_hairpins(n=400):
    """Curvature of a loop with two long straights and two tight corners."""
    kappa = np.zeros(n)
    kappa[90:110] = 1.0
    kappa[290:310] = 1.0
    return kappa


def assert_respects_limits(v, kappa, ds, v_max, a_lat_max, a_long_max, a_brake_max):
    v_next, kappa_next = np.roll(v, -1), np.roll(kappa, -1)  # the loop closes: the seam is checked too
    assert np.all(v <= v_max + TOLERANCE)
    assert np.all(v ** 2 * np.abs(kappa) <= a_lat_max * (1 + 1e-9))
    accel = (v_next ** 2 - v ** 2) / (2 * ds)
    room_out = a_long_max * np.sqrt(np.clip(1 - (v ** 2 * kappa / a_lat_max) ** 2, 0, 1))
    room_in = a_brake_max * np.sqrt(np.clip(1 - (v_next ** 2 * kappa_next / a_lat_max) ** 2, 0, 1))
    assert np.all(accel <= room_out + 1e-6)
    assert np.all(-accel <= room_in + 1e-6)


def test_speed_profile_respects_cornering_ellipse_and_top_speed():
    kappa, ds = straight_and_hairpins(), 0.1
    v = speed_profile(kappa, ds, **LIMITS)
    assert_respects_limits(v, kappa, ds, **LIMITS)
    # ...and is as fast as they allow: top speed on the straights, the cornering limit in the corners.
    assert v.max() == pytest.approx(LIMITS["v_max"])
    assert v[100] == pytest.approx(np.sqrt(LIMITS["a_lat_max"] / 1.0))
    # Braking for a corner starts before it: the point just before the corner is slower than top speed.
    assert v[89] < LIMITS["v_max"] - 0.5


def test_speed_profile_is_periodic():
    """The profile of a loop does not depend on where the lap starts."""
    kappa = straight_and_hairpins()
    ds = 0.1 + 0.05 * np.sin(np.arange(400) / 20.0)
    v = speed_profile(kappa, ds, **LIMITS)
    rolled = speed_profile(np.roll(kappa, 150), np.roll(ds, 150), **LIMITS)
    np.testing.assert_allclose(rolled, np.roll(v, 150), atol=1e-9)
    assert_respects_limits(v, kappa, ds, **LIMITS)


def test_speed_profile_on_a_circle_is_the_cornering_limit():
    v = speed_profile(np.full(100, 0.5), 0.2, **LIMITS)
    np.testing.assert_allclose(v, np.sqrt(LIMITS["a_lat_max"] / 0.5))


def test_centerline_is_the_tracks_own_points(tracks):
    track = tracks["ellipse"]
    line = centerline(track, SpeedLimits(**LIMITS))
    np.testing.assert_array_equal(line.xy, track.xy)
    np.testing.assert_array_equal(line.kappa, track.curvature)
    assert_respects_limits(line.vx, line.kappa, line.step_lengths, **LIMITS)


@pytest.mark.parametrize("track_name", ["ellipse", "wavy", "random_loop", "rounded_rectangle"])
def test_racing_line_stays_within_the_margin(tracks, lines, car, track_name):
    track, line = tracks[track_name], lines[track_name]["racing_line"]
    hint = -1
    for x, y in line.xy:
        s, d, hint = track.project(x, y, hint)
        # The line's points are re-sampled along a spline through the optimised offsets: allow 1 cm.
        assert -(track.interpolate(track.w_right, s) - car.margin) - 0.01 <= d
        assert d <= track.interpolate(track.w_left, s) - car.margin + 0.01


@pytest.mark.parametrize("track_name", ["ellipse", "wavy", "random_loop", "rounded_rectangle"])
def test_racing_line_is_straighter_and_faster_than_the_centerline(lines, track_name):
    centre, racing = lines[track_name]["centerline"], lines[track_name]["racing_line"]
    bending = {name: float(np.sum(line.kappa ** 2 * line.step_lengths)) for name, line in
               (("centre", centre), ("racing", racing))}
    print(f"\n{track_name}: lap-time estimate centreline {centre.lap_time:.2f} s, racing line "
          f"{racing.lap_time:.2f} s; integral of kappa^2: {bending['centre']:.3f} vs {bending['racing']:.3f}")
    assert bending["racing"] < bending["centre"]
    assert racing.lap_time < centre.lap_time


def test_racing_line_speed_profile_respects_the_limits(lines):
    line = lines["wavy"]["racing_line"]
    assert_respects_limits(line.vx, line.kappa, line.step_lengths, **vars(SpeedLimits()))
    np.testing.assert_allclose(line.ax, (np.roll(line.vx, -1) ** 2 - line.vx ** 2) / (2 * line.step_lengths))


def test_csv_round_trip_and_psi_convention(lines, tmp_path):
    line = lines["ellipse"]["racing_line"]
    path = tmp_path / "ellipse_raceline.csv"
    line.to_csv(path)
    assert path.read_text().splitlines()[0] == "# " + CSV_HEADER
    loaded = RacingLine.from_csv(path)
    for column in ("s", "xy", "kappa", "vx", "ax"):
        np.testing.assert_allclose(getattr(loaded, column), getattr(line, column), atol=1e-6)
    np.testing.assert_allclose(np.angle(np.exp(1j * (loaded.psi - line.psi))), 0.0, atol=1e-6)
    # In the file, heading 0 is north (+y): the ellipse starts at (a, 0) heading +y.
    first_row = np.array(path.read_text().splitlines()[1].split(";"), dtype=float)
    assert first_row[3] == pytest.approx(0.0, abs=0.02)
    assert line.psi[0] == pytest.approx(np.pi / 2, abs=0.02)


def test_csv_with_the_loop_closed_explicitly(tmp_path):
    path = tmp_path / "closed.csv"
    rows = ["# " + CSV_HEADER, "0; 1; 0; 0; 1; 2; 0", "1.57; 0; 1; 1.57; 1; 2; 0", "3.14; -1; 0; 3.14; 1; 2; 0",
            "4.71; 0; -1; -1.57; 1; 2; 0", "6.28; 1; 0; 0; 1; 2; 0"]
    path.write_text("\n".join(rows) + "\n")
    assert len(RacingLine.from_csv(path).s) == 4


def test_infeasible_margin_names_the_track_and_the_place():
    t = np.linspace(0.0, 2.0 * np.pi, 200, endpoint=False)
    half_width = np.where(np.abs(t - np.pi) < 0.3, 0.3, 1.0)  # a 0.6 m narrow bit on the far side
    track = Track(np.column_stack([10 * np.cos(t), 6 * np.sin(t)]), half_width, half_width, name="narrow_oval")
    with pytest.raises(ValueError, match=r"narrow_oval.*s = ") as error:
        minimum_curvature_line(track, margin=0.4)
    assert "x = -10" in str(error.value) or "x = -9" in str(error.value)
    minimum_curvature_line(track, margin=0.25)  # a smaller margin fits
