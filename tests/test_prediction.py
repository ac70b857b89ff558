"""Constant-velocity prediction and the least-squares velocity estimator, against analytic truths."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ballbot_obstacles.prediction import (EstimatorConfig, SlidingWindowEstimator,
                                          fit_constant_velocity, predict_positions)


def test_prediction_is_exact_on_straight_lines():
    c = np.array([[1.0, 1.2], [0.0, 1.0], [2.0, 0.0]])
    v = np.array([[0.0, 0.0], [0.23, -0.09], [-0.04, 0.25]])
    stamp = 3.0
    times = np.array([3.0, 3.5, 4.0, 10.0])
    out = predict_positions(c, v, stamp, times)
    assert out.shape == (3, 4, 2)
    for i in range(3):
        for j, t in enumerate(times):
            np.testing.assert_allclose(out[i, j], c[i] + v[i] * (t - stamp), rtol=0, atol=1e-15)
    # eq. (28) obstacle 1 from its t = 0 state: O(t) = O(0) + O_dot t
    np.testing.assert_allclose(predict_positions([[0, 1]], [[0.23, -0.09]], 0.0, 5.0)[0, 0],
                               [1.15, 0.55], atol=1e-15)


def test_fit_recovers_exact_line_without_noise():
    t = np.array([0.0, 0.013, 0.05, 0.051, 0.2])
    p = np.array([0.5, -1.0]) + np.outer(t, [0.3, 0.7])
    fit = fit_constant_velocity(t, p)
    np.testing.assert_allclose(fit.velocity[0], [0.3, 0.7], atol=1e-12)
    np.testing.assert_allclose(fit.position[0], p[-1], atol=1e-12)
    assert fit.sigma[0] < 1e-12


@pytest.mark.parametrize("seed", range(5))
def test_estimator_recovers_velocity_from_noisy_uneven_dropped_samples(seed):
    rng = np.random.default_rng(seed)
    sigma = 0.02
    v_true = np.array([[0.23, -0.09], [-0.04, 0.25], [0.0, 0.0]])
    p0 = np.array([[0.0, 1.0], [2.0, 0.0], [1.0, 1.2]])
    est = SlidingWindowEstimator(3, EstimatorConfig(window=1.0, max_samples=40, sigma=sigma))
    t = 0.0
    for _ in range(200):
        t += rng.uniform(0.005, 0.04)            # uneven spacing
        if rng.random() < 0.3:                   # 30 % dropped
            continue
        est.add(t, p0 + v_true * t + rng.normal(0, sigma, (3, 2)))
    fit = est.estimate()
    times, _ = est.samples()
    assert times[-1] - times[0] <= 1.0 and len(times) <= 40
    # the bound from the design matrix and sigma: se = sigma / sqrt(sum (t - t_bar)^2)
    se = sigma / math.sqrt(np.sum((times - times.mean()) ** 2))
    np.testing.assert_allclose(fit.velocity_std_error, se, rtol=1e-12)
    assert np.all(np.abs(fit.velocity - v_true) < 4 * se)


def test_standard_error_matches_the_spread_over_many_trials():
    rng = np.random.default_rng(1)
    sigma = 0.05
    t = np.sort(rng.uniform(0, 0.8, 25))
    v_true = np.array([0.4, -0.2])
    est = np.array([fit_constant_velocity(t, np.outer(t, v_true) + rng.normal(0, sigma, (25, 2))
                                          ).velocity[0] for _ in range(2000)])
    se = sigma / math.sqrt(np.sum((t - t.mean()) ** 2))
    np.testing.assert_allclose(est.mean(axis=0), v_true, atol=4 * se / math.sqrt(2000))
    np.testing.assert_allclose(est.std(axis=0), se, rtol=0.08)
    # the residual-based sigma estimate is consistent too
    fit = fit_constant_velocity(t, np.outer(t, v_true) + rng.normal(0, sigma, (25, 2)))
    assert 0.6 * sigma < fit.sigma[0] < 1.4 * sigma


def test_window_by_time_and_count_and_refusals():
    est = SlidingWindowEstimator(1, EstimatorConfig(window=0.5, max_samples=4))
    assert est.estimate() is None
    assert est.add(0.0, [[0.0, 0.0]])
    assert est.estimate() is None                  # one sample is not a velocity
    assert not est.add(0.0, [[1.0, 1.0]])          # not newer
    assert not est.add(0.1, [[math.nan, 0.0]])     # not finite
    for k in range(1, 10):
        assert est.add(0.1 * k, [[0.1 * k, 0.0]])
    times, _ = est.samples()
    np.testing.assert_allclose(times, [0.6, 0.7, 0.8, 0.9])   # count limit
    est2 = SlidingWindowEstimator(1, EstimatorConfig(window=0.25, max_samples=50))
    for k in range(10):
        est2.add(0.1 * k, [[0.0, 0.2 * k]])
    np.testing.assert_allclose(est2.samples()[0], [0.7, 0.8, 0.9])  # time window
    np.testing.assert_allclose(est2.estimate().velocity[0], [0.0, 2.0], atol=1e-12)
