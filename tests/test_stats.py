"""Confidence intervals use the t quantile for n - 1 degrees of freedom, and skip NaN seeds."""

from __future__ import annotations

import numpy as np

from pgsd_jax import stats


def test_t_quantiles_are_the_tabulated_values():
    # Two-sided 95%: t_{0.975, 9} = 2.262, t_{0.975, 19} = 2.093 (standard tables).
    assert abs(stats.t_quantile(10) - 2.2622) < 1e-4
    assert abs(stats.t_quantile(20) - 2.0930) < 1e-4
    assert np.isnan(stats.t_quantile(1))


def test_inside_ci_compares_one_curves_bin_means_with_the_others_band():
    y = np.array([[0.0, 0.0, 10.0, 10.0], [2.0, 2.0, 12.0, 12.0]])  # bins: mean 1 and 11
    half = 12.7062 * np.sqrt(2.0) / np.sqrt(2.0)  # t_{0.975, 1} * sd / sqrt(n), sd = sqrt(2)
    x = np.array([[1.0 + half - 0.1] * 2 + [11.0 + half + 0.1] * 2] * 3)
    np.testing.assert_array_equal(stats.inside_ci(x, y, 2), [True, False])


def test_mean_ci_by_hand_and_nan_seeds_left_out():
    x = np.array([[1.0, 10.0], [2.0, np.nan], [4.0, 14.0], [5.0, 12.0]])
    mean, lo, hi = stats.mean_ci(x)
    col0 = x[:, 0]
    half0 = 3.182446 * col0.std(ddof=1) / 2.0  # t_{0.975, 3}
    np.testing.assert_allclose(mean[0], 3.0)
    np.testing.assert_allclose([lo[0], hi[0]], [3.0 - half0, 3.0 + half0], rtol=1e-5)
    col1 = np.array([10.0, 14.0, 12.0])
    half1 = 4.302653 * col1.std(ddof=1) / np.sqrt(3)  # t_{0.975, 2}, the NaN seed dropped
    np.testing.assert_allclose(
        [mean[1], lo[1], hi[1]], [12.0, 12.0 - half1, 12.0 + half1], rtol=1e-5
    )


def test_binned_means():
    x = np.arange(10.0).reshape(1, 10)
    np.testing.assert_allclose(stats.binned(x, 3), [[1.0, 4.0, 7.0]])
