"""The smooth phi's cubic B-splines against scipy.interpolate.BSpline, which the fit no
longer imports, its banded solves against dense ones, and the fit of known curves."""

import numpy as np
from scipy.interpolate import BSpline

from pipeline.fit.phi_estimate import (
    _band,
    _banded_cholesky,
    _banded_inverse,
    _banded_solve,
    _basis,
    _evaluate,
    _flat_ends,
    _knots,
    _normal_equations,
    fit_smooth_phi,
)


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


def test_the_banded_solves_are_the_dense_ones():
    knots = _knots((0.0, 1.0), 30)
    n = knots.size - 4
    rng = np.random.default_rng(3)
    gram, rhs = _normal_equations(*_basis(rng.random(400), knots), rng.random(400),
                                  rng.normal(size=400), n)
    second = np.diff(np.eye(n), n=2, axis=0)
    ends = np.zeros((n, n))
    ends[np.ix_([0, 1], [0, 1])] = ends[np.ix_([-2, -1], [-2, -1])] = [[1, -1], [-1, 1]]
    np.testing.assert_array_equal(_band(ends, 3), _flat_ends(n))
    matrices = [gram + lam * second.T @ second + ends + 1e-9 * np.eye(n)
                for lam in (1e-6, 1e-2, 10)]
    U, ok = _banded_cholesky(np.stack([_band(m, 3) for m in matrices], axis=1))
    assert ok.all()
    solutions, inverses = _banded_solve(U, rhs), _banded_inverse(U)
    for i, m in enumerate(matrices):
        upper = np.linalg.cholesky(m).T
        for d in range(4):
            np.testing.assert_allclose(U[d, i, : n - d], np.diagonal(upper, d), rtol=1e-10,
                                       atol=1e-12 * np.abs(upper).max())
            np.testing.assert_allclose(inverses[d, i, : n - d], np.diagonal(np.linalg.inv(m), d),
                                       rtol=1e-8, atol=1e-10 * np.abs(np.linalg.inv(m)).max())
        np.testing.assert_allclose(solutions[i], np.linalg.solve(m, rhs), rtol=1e-8,
                                   atol=1e-10 * np.abs(solutions[i]).max())
    not_definite = _band(-np.eye(n), 3)[:, None, :]
    assert not _banded_cholesky(not_definite)[1].any()


def test_a_step_the_observations_leave_a_gap_across_does_not_ring():
    """What the subset iteration hands over when every pixel steps between two of 8
    frames: flat observations up to a gap of 4 segments, then the aligned step as a
    steep ramp of a few thousandths, then flat again. The least-penalized curve that
    cross-validation liked bridged the gap with a swing to 14x the step, below every
    observation; the curve kept is the best that stays near their range."""
    rng = np.random.default_rng(4)
    left, ramp = rng.uniform(-0.4, 0.23, 1400), rng.uniform(0.317, 0.319, 80)
    right = rng.uniform(0.319, 2.1, 1700)
    x = np.concatenate([left, ramp, right])
    y = np.concatenate([np.full(left.size, 0.2), 0.48 + 10 * (ramp - 0.317),
                        np.full(right.size, 0.5)]) + rng.normal(0, 0.003, x.size)
    phi, _ = fit_smooth_phi(x, y, np.ones_like(x), (-0.4, 2.1))
    low, high = np.percentile(y, [0.1, 99.9])
    margin = 0.25 * (high - low)
    assert low - margin <= phi.samples.min() and phi.samples.max() <= high + margin
    grid = phi.grid()
    away = (grid < 0.2) | (grid > 0.35)
    np.testing.assert_allclose(phi.samples[away], np.where(grid[away] > 0.3, 0.5, 0.2),
                               atol=0.01)
