"""Timed waypoints to sampled references (lqtjax.paths.waypoints), against np.interp and by hand."""

import numpy as np
import pytest

from lqtjax.paths import waypoints as wp

POINTS = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]])


def test_sample_is_np_interp_with_holds():
    times = np.array([0.3, 1.0, 1.8])
    got = wp.sample(times, POINTS, 0.1, 25)
    t = 0.1 * np.arange(26)
    for j in range(2):  # np.interp holds the end values outside [times[0], times[-1]]
        np.testing.assert_allclose(got[:, j], np.interp(t, times, POINTS[:, j]), atol=1e-15)


def test_speed_timing():
    """Timing from a speed: segment durations are length / speed (lengths 1 and 2 here)."""
    times, points = wp.knots(wp.WaypointPath(POINTS), speed=0.5)
    np.testing.assert_allclose(times, [0.0, 2.0, 6.0])
    got = wp.sample(times, points, 0.5, 14)
    np.testing.assert_allclose(got[[2, 8, 14]], [[0.5, 0.0], [1.0, 1.0], [1.0, 2.0]])


def test_dwell_stays_and_shifts_later_waypoints():
    path = wp.WaypointPath(POINTS, t=np.array([0.0, 1.0, 2.0]))
    times, points = wp.knots(path, dwell=0.5)  # at every waypoint after the first
    np.testing.assert_allclose(times, [0.0, 1.0, 1.5, 2.5, 3.0])
    np.testing.assert_array_equal(points, POINTS[[0, 1, 1, 2, 2]])
    per_waypoint = wp.WaypointPath(POINTS, t=np.array([0.0, 1.0, 2.0]), dwell=np.array([0.2, 0, 0]))
    times, _ = wp.knots(per_waypoint, dwell=5.0)  # the column wins over the default
    np.testing.assert_allclose(times, [0.0, 0.2, 1.2, 2.2])
    ref = wp.sample(times, _, 0.1, 30)
    np.testing.assert_array_equal(ref[:3], np.zeros((3, 2)))  # still at the start until 0.2 s


def test_references_pad_with_last_point_and_mask():
    short = wp.WaypointPath(POINTS[:2], t=np.array([0.0, 0.55]))
    long = wp.WaypointPath(POINTS, t=np.array([0.0, 1.0, 2.0]))
    batch = wp.references([short, long], 0.1, hold=0.25)
    # own lengths: ceil(0.55/0.1) + 1 = 7 and 2.0/0.1 + 1 = 21 samples; hold adds ceil(2.5) = 3
    np.testing.assert_array_equal(batch.length, [7, 21])
    assert batch.reference.shape == (2, 24, 2) and batch.mask.shape == (2, 24)
    np.testing.assert_array_equal(batch.mask.sum(axis=1), batch.length)
    np.testing.assert_array_equal(batch.reference[0, 6:], np.broadcast_to(POINTS[1], (18, 2)))
    np.testing.assert_array_equal(batch.reference[1, 20:], np.broadcast_to(POINTS[2], (4, 2)))
    np.testing.assert_allclose(batch.end, [0.55, 2.0])


def test_steps_for_whole_durations():
    assert wp.steps_for(1.0, 0.1) == 10  # 1.0 / 0.1 = 10.000000000000002 in floats
    assert wp.steps_for(1.01, 0.1) == 11
    assert wp.steps_for(0.0, 0.1) == 1


def test_any_number_of_coordinates_and_one_waypoint():
    one = wp.WaypointPath(np.array([[1.0, 2.0, 3.0, 4.0, 5.0]]), t=np.array([0.0]))
    batch = wp.references([one], 0.1)
    assert batch.reference.shape == (1, 2, 5)
    np.testing.assert_array_equal(batch.reference[0], [[1, 2, 3, 4, 5]] * 2)


@pytest.mark.parametrize("kwargs, match", [
    (dict(paths=[]), "at least one path"),
    (dict(dt=0.0), "dt must be"),
    (dict(hold=-1.0), "hold must be"),
    (dict(paths=[wp.WaypointPath(POINTS)]), "speed must be a positive number"),
    (dict(paths=[wp.WaypointPath(POINTS, np.zeros(3)),
                 wp.WaypointPath(np.zeros((2, 3)), np.arange(2.0))]), "same number of coord"),
])
def test_bad_arguments(kwargs, match):
    args = dict(paths=[wp.WaypointPath(POINTS, np.arange(3.0))], dt=0.1) | kwargs
    with pytest.raises(ValueError, match=match):
        wp.references(args.pop("paths"), args.pop("dt"), **args)
