"""TimedPath: the one-search sample() against numpy's own interpolation, and shifted()."""

from __future__ import annotations

import numpy as np
import pytest

from ballbot_control.reference.trajectory import TimedPath, delayed, from_waypoints


def _interp_states(path: TimedPath, s: np.ndarray) -> np.ndarray:
    """The reference states the definition gives: np.interp positions, the active segment's
    slope inside [times[0], times[-1]) and 0 outside."""
    out = np.zeros((s.size, 10))
    out[:, 0] = np.interp(s, path.times, path.points[:, 0])
    out[:, 1] = np.interp(s, path.times, path.points[:, 1])
    out[:, 4] = path.yaw
    for k, tk in enumerate(s):
        seg = np.nonzero((path.times[:-1] <= tk) & (tk < path.times[1:]))[0]
        if seg.size:
            i = seg[-1]
            out[k, 5:7] = (path.points[i + 1] - path.points[i]) / (path.times[i + 1] - path.times[i])
    return out


@pytest.mark.parametrize("seed", range(5))
def test_sample_matches_the_interpolation_inside_outside_and_on_the_knots(seed):
    rng = np.random.default_rng(seed)
    k = int(rng.integers(2, 9))
    times = np.cumsum(rng.uniform(0.05, 2.0, k)) - 1.0
    path = TimedPath(times, rng.uniform(-5, 5, (k, 2)), yaw=float(rng.uniform(-3, 3)))
    s = np.concatenate([rng.uniform(times[0] - 2, times[-1] + 2, 200), times,
                        [times[0] - 1e-9, times[-1] + 1e-9]])
    np.testing.assert_allclose(path.sample(s), _interp_states(path, s), rtol=0, atol=1e-12)
    assert path.sample(1.0).shape == (1, 10)


def test_a_one_point_path_holds_it():
    path = TimedPath([2.0], [[1.0, -1.0]], yaw=0.5)
    np.testing.assert_array_equal(path.sample([0.0, 2.0, 9.0])[:, [0, 1, 4, 5, 6]],
                                  [[1.0, -1.0, 0.5, 0.0, 0.0]] * 3)


def test_shifted_is_the_path_built_later_and_refuses_a_non_finite_delay():
    path = from_waypoints([[0, 0], [3, 3], [3, 5]], 0.6, start_time=1.0, yaw=0.2)
    later = delayed(path, 0.37)
    built = TimedPath(path.times + 0.37, path.points, path.yaw)
    s = np.linspace(0.0, 15.0, 301)
    np.testing.assert_allclose(later.sample(s), built.sample(s), rtol=0, atol=1e-12)
    assert delayed(path, 0.0) is path
    with pytest.raises(ValueError, match="finite"):
        path.shifted(float("nan"))
