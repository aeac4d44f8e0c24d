import numpy as np
import pytest

from pipeline.fit.smoothing import default_bandwidth, gasser_mueller_weights, smooth_curves


def test_weights_sum_to_one_and_reproduce_constants():
    t = np.sort(np.random.default_rng(0).uniform(0, 1, 17))
    K = gasser_mueller_weights(t, np.linspace(0, 1, 50), 0.05)
    np.testing.assert_allclose(K.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(K >= 0)


def test_reproduces_a_line_away_from_the_ends():
    t = np.linspace(0, 1, 31)
    v = (0.3 + 2.0 * t)[None, :]
    tau = np.linspace(0.2, 0.8, 13)
    out = smooth_curves(v, np.ones_like(v), t, tau, bandwidth=0.03)
    np.testing.assert_allclose(out[0], 0.3 + 2.0 * tau, atol=1e-6)


def test_duplicate_times_share_their_cell():
    t = np.array([0.0, 0.5, 0.5, 1.0])
    K = gasser_mueller_weights(t, np.array([0.5]), 0.01)
    assert K[0, 1] == pytest.approx(K[0, 2])
    assert K[0, 1] + K[0, 2] == pytest.approx(1.0, abs=1e-6)


def test_missing_observations_are_renormalized_not_treated_as_zero():
    t = np.linspace(0, 1, 11)
    v = np.full((1, 11), 5.0)
    w = np.ones_like(v)
    v[0, 4:7] = np.nan
    w[0, 4:7] = 0
    out = smooth_curves(v, w, t, np.linspace(0, 1, 21), bandwidth=0.1)
    np.testing.assert_allclose(out, 5.0, atol=1e-9)
    none = smooth_curves(v, np.zeros_like(w), t, np.array([0.5]))
    assert np.isnan(none).all()


def test_default_bandwidth_is_the_median_spacing_of_distinct_times():
    assert default_bandwidth(np.array([0.0, 0.1, 0.1, 0.2, 1.0])) == pytest.approx(0.1)


def test_kernel_weights_use_the_normal_cdf_to_the_last_digits():
    """The cells' normal CDF (math.erfc, not scipy.special) agrees with scipy's ndtr to
    a few units in the last place (1e-13 relative down to 1e-300), and the infinite end
    cells are exact."""
    from scipy.special import ndtr

    from pipeline.fit.smoothing import _normal_cdf

    z = np.concatenate(([-np.inf, np.inf], np.linspace(-37.0, 9.0, 4001)))
    np.testing.assert_allclose(_normal_cdf(z).astype(float), ndtr(z), rtol=1e-13, atol=0)
    times = np.linspace(0.0, 1.0, 30)
    w = gasser_mueller_weights(times, np.linspace(-0.2, 1.2, 57), 1 / 29)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, rtol=0, atol=1e-14)
