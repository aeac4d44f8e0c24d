"""The smooth phi's cubic B-splines against scipy.interpolate.BSpline, which the fit no
longer imports, and the fit of a known curve."""

import numpy as np
from scipy.interpolate import BSpline

from pipeline.fit.phi_estimate import _basis, _evaluate, _knots, _normal_equations, fit_smooth_phi


def test_basis_is_scipys_design_matrix_at_every_point_and_knot():
    domain = (-0.3, 1.7)
    knots = _knots(domain, 16)
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(*domain, 2000), knots[3:-3]])  # the ends and every knot
    cols, values = _basis(x, knots)
    dense = np.zeros((x.size, knots.size - 4))
    np.put_along_axis(dense, cols, values, axis=1)
    np.testing.assert_array_equal(dense, BSpline.design_matrix(x, knots, 3).toarray())
    np.testing.assert_allclose(values.sum(axis=1), 1.0, rtol=1e-15)  # a partition of unity
    coef = rng.normal(size=knots.size - 4)
    np.testing.assert_array_equal(_evaluate(cols, values, coef),
                                  BSpline(knots, coef, 3, extrapolate=False)(x))


def test_normal_equations_are_the_design_matrixs():
    knots = _knots((0.0, 1.0), 8)
    rng = np.random.default_rng(1)
    x, w, y = rng.random(500), rng.random(500), rng.normal(size=500)
    gram, rhs = _normal_equations(*_basis(x, knots), w, y, knots.size - 4)
    B = BSpline.design_matrix(x, knots, 3).toarray()
    # Sums in another order: a few roundings of values of order 500.
    np.testing.assert_allclose(gram, B.T @ (w[:, None] * B), rtol=0, atol=1e-12)
    np.testing.assert_allclose(rhs, B.T @ (w * y), rtol=0, atol=1e-12)


def test_fit_smooth_phi_recovers_a_smooth_curve_from_noisy_samples():
    rng = np.random.default_rng(2)
    x = rng.uniform(-0.2, 1.4, 6000)
    truth = lambda s: 1 / (1 + np.exp(-(s - 0.5) / 0.12))  # noqa: E731
    y = truth(x) + rng.normal(0, 0.01, x.size)
    phi, _ = fit_smooth_phi(x, y, np.ones_like(x), (-0.2, 1.4), n_segments=64)
    grid = np.linspace(-0.2, 1.4, 200)
    # 6000 samples of noise 0.01 over ~20 effective degrees of freedom: ~0.01 * sqrt(20 /
    # 6000) = 6e-4 RMS; 3e-3 leaves the ends' larger variance room.
    assert np.max(np.abs(phi(grid) - truth(grid))) < 3e-3
