"""The TSV-BRDF estimator (section 4.2) on exact and noisy synthetic observations."""

import numpy as np
import pytest

from pipeline.core.brdf import half_angle, rho_normalized
from pipeline.fit.brdf_fit import BrdfOptions, fit_specular, frontal_diffuse


def hemisphere(n, rng, min_z=0.15):
    v = rng.normal(size=(n, 3))
    v[:, 2] = np.abs(v[:, 2])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return v[v[:, 2] >= min_z]


def observations(kd, ks, sigma, rng, pairs=1200, noise=0.0):
    """(T, P, 3) rho_n of texels with (kd (T,3), ks (T,), sigma (T,)) under random pairs.

    Half the pairs are drawn near the mirror configuration so narrow lobes are sampled.
    """
    T = len(ks)
    wi = hemisphere(4 * pairs, rng)[:pairs]
    wo = hemisphere(4 * pairs, rng)[:pairs]
    # Near-mirror pairs: the view is the light mirrored, jittered by a few degrees.
    m = pairs // 2
    jitter = rng.normal(0, 0.06, (m, 3))
    wo[:m] = np.array([-1, -1, 1]) * wi[:m] + jitter
    wo[:m, 2] = np.abs(wo[:m, 2]) + 0.15
    wo[:m] /= np.linalg.norm(wo[:m], axis=1, keepdims=True)
    rho = rho_normalized(kd[:, None, :], ks[:, None], sigma[:, None], wi[None], wo[None])
    rho = rho + noise * rng.standard_normal(rho.shape) * np.maximum(rho, 0.05)
    theta = np.broadcast_to(half_angle(wi, wo), (T, pairs))
    inv4cc = np.broadcast_to(1 / (4 * wi[:, 2] * wo[:, 2]), (T, pairs))
    return rho.astype(np.float32), theta, inv4cc


@pytest.fixture
def texels():
    rng = np.random.default_rng(0)
    T = 60
    kd = rng.uniform(0.05, 0.9, (T, 3))
    ks = np.concatenate([rng.uniform(0.5, 30.0, T - 4), [0.0, 0.0, 30.0, 30.0]])
    sigma = np.concatenate([np.geomspace(0.03, 0.5, T - 4), [0.1, 0.3, 0.03, 0.5]])
    return kd, ks, sigma


def test_exact_observations_give_the_parameters(texels):
    kd, ks, sigma = texels
    rng = np.random.default_rng(1)
    rho, theta, inv4cc = observations(kd, ks, sigma, rng)
    fit = fit_specular(rho, theta, inv4cc, np.ones(theta.shape, bool), BrdfOptions().sigma_grid)
    lobe = ks > 0
    np.testing.assert_allclose(fit.kd, kd, rtol=2e-3, atol=1e-3)
    np.testing.assert_allclose(fit.ks[lobe], ks[lobe], rtol=0.01)
    np.testing.assert_allclose(fit.sigma[lobe], sigma[lobe], rtol=0.01)
    assert (fit.ks[~lobe] < 1e-3).all()  # no lobe: Ks 0 (clamped, never negative)
    assert (fit.lobe_samples[lobe] >= 3).all()
    assert (fit.ks_rel_se[lobe] < 1e-3).all() and (fit.sigma_rel_se[~lobe] > 1).all()


def test_noisy_observations_within_ten_percent_where_determined(texels):
    kd, ks, sigma = texels
    rng = np.random.default_rng(2)
    rho, theta, inv4cc = observations(kd, ks, sigma, rng, noise=0.02)
    fit = fit_specular(rho, theta, inv4cc, np.ones(theta.shape, bool), BrdfOptions().sigma_grid)
    opts = BrdfOptions()
    determined = (fit.lobe_samples >= 3) & (fit.ks_rel_se <= opts.max_rel_se) & \
        (fit.sigma_rel_se <= opts.max_rel_se)
    assert determined.sum() >= 40
    assert not determined[ks == 0].any()
    np.testing.assert_allclose(fit.ks[determined], ks[determined], rtol=0.1)
    np.testing.assert_allclose(fit.sigma[determined], sigma[determined], rtol=0.1)


def test_missing_saturated_and_grazing_are_excluded_not_averaged(texels):
    kd, ks, sigma = texels
    rng = np.random.default_rng(3)
    rho, theta, inv4cc = observations(kd, ks, sigma, rng)
    valid = np.ones(theta.shape, bool)
    spoiled = rho.copy()
    spoiled[:, ::7] = np.nan          # saturated in every exposure / missing
    spoiled[:, 1::7] = 1e6            # garbage, but flagged unusable
    valid[:, 1::7] = False
    fit = fit_specular(spoiled, theta, inv4cc, valid, BrdfOptions().sigma_grid)
    lobe = ks > 0
    np.testing.assert_allclose(fit.kd, kd, rtol=2e-3, atol=1e-3)
    np.testing.assert_allclose(fit.ks[lobe], ks[lobe], rtol=0.01)
    assert (fit.observations == valid.shape[1] - len(range(0, valid.shape[1], 7))
            - len(range(1, valid.shape[1], 7))).all()


def test_no_observations_and_degenerate_lobes_give_nan_or_finite_never_inf():
    T, P = 3, 50
    rho = np.full((T, P, 3), 0.5, np.float32)
    theta = np.zeros((T, P), np.float32)        # every pair exactly at the mirror
    inv4cc = np.full((T, P), 1e3, np.float32)   # grazing: 1 / (4 cos cos) huge
    valid = np.ones((T, P), bool)
    valid[0] = False
    fit = fit_specular(rho, theta, inv4cc, valid, np.geomspace(1e-4, 1.0, 9))
    assert np.isnan(fit.kd[0]).all() and np.isnan(fit.ks[0]) and fit.observations[0] == 0
    for arr in (fit.kd[1:], fit.ks[1:], fit.sigma[1:], fit.rms[1:]):
        assert np.isfinite(arr).all()


def test_frontal_diffuse_is_robust_and_subtracts_the_lobe():
    rng = np.random.default_rng(4)
    T, L = 20, 60
    kd = rng.uniform(0.1, 0.8, (T, 3))
    spec = rng.uniform(0, 2.0, (T, L))
    rho = kd[:, None] + spec[..., None] + 0.01 * rng.standard_normal((T, L, 3))
    rho[:, :5] += 10.0   # a few stray highlights: outliers
    rho[:, 5:8] = np.nan
    allowed = np.ones((T, L), bool)
    allowed[:, -10:] = False
    out, count, stderr = frontal_diffuse(rho, spec, allowed)
    assert (count == L - 3 - 10).all()
    np.testing.assert_allclose(out, kd, atol=0.01)
    assert np.isinf(stderr).all()  # no noise model given
    none, zero, _ = frontal_diffuse(rho, spec, np.zeros((T, L), bool))
    assert np.isnan(none).all() and (zero == 0).all()


def replicas(n, kd, ks, sigma, rng, pairs=600):
    """``n`` texels of one BRDF under one set of pairs: exact rho, theta, inv4cc."""
    rho, theta, inv4cc = observations(np.tile(kd, (n, 1)), np.full(n, ks), np.full(n, sigma),
                                      rng, pairs=pairs)
    theta, inv4cc = np.broadcast_to(theta[:1], theta.shape), np.broadcast_to(inv4cc[:1],
                                                                              inv4cc.shape)
    return rho.astype(np.float64), theta, inv4cc


@pytest.mark.parametrize(("ks", "sigma"), [(1.0, 0.05), (5.0, 0.2), (30.0, 0.5)])
def test_standard_errors_are_the_scatter_of_the_estimates(ks, sigma):
    """Over 800 noisy replicas of one texel the estimates scatter by their standard errors
    (the sensor model's, ``stderr``): the ratio of the spread to the RMS standard error
    is 1 within 3 standard errors of a sample deviation (3 / sqrt(2 * 800) = 7.5%),
    plus 5% for the linearization of sigma. A noise model that overstates the variance
    (``variance`` twice ``noise_variance``, as the white standard's share does) changes
    the weights, not what ``stderr`` propagates."""
    rng = np.random.default_rng(5)
    n = 800
    clean, theta, inv4cc = replicas(n, np.array([0.3, 0.5, 0.2]), ks, sigma, rng)
    noise_var = (0.01 * np.maximum(clean, 0.05)) ** 2
    rho = clean + rng.standard_normal(clean.shape) * np.sqrt(noise_var)
    valid = np.ones(theta.shape, bool)
    for variance in (noise_var, 2 * noise_var):
        fit = fit_specular(rho, theta, inv4cc, valid, BrdfOptions().sigma_grid, variance,
                           noise_var)
        estimates = np.column_stack([fit.kd, fit.ks, fit.sigma])
        spread = estimates.std(axis=0)
        rms_se = np.sqrt(np.mean(fit.stderr**2, axis=0))
        np.testing.assert_allclose(spread / rms_se, 1.0, atol=0.125)


def test_frontal_standard_error_is_that_of_the_weighted_mean():
    rng = np.random.default_rng(6)
    T, L = 4000, 40
    kd = np.full((T, 3), 0.4)
    noise_var = rng.uniform(0.5, 2.0, (1, L, 3)) * 1e-4 * np.ones((T, 1, 1))
    rho = kd[:, None] + rng.standard_normal((T, L, 3)) * np.sqrt(noise_var)
    allowed = np.ones((T, L), bool)
    out, _, stderr = frontal_diffuse(rho, np.zeros((T, L)), allowed, 1.5 * noise_var,
                                     noise_var)
    # Inverse-variance weights: the mean's variance is 1 / sum(1 / var) (up to the
    # 4-sigma clip, which keeps 99.99% of Gaussian observations).
    np.testing.assert_allclose(stderr, np.sqrt(1 / (1 / noise_var).sum(1)), rtol=1e-3)
    np.testing.assert_allclose(out.std(0) / stderr.mean(0), 1.0, atol=0.05)


def _closed_form_error(rho, theta, inv4cc, weight, sigma):
    """Weighted squared error of the (Kd, Ks >= 0) solve at one sigma, every lobe value
    kept: float64 sums of the float32 lobe the search forms."""
    lobe = (np.exp(np.float32(-1.0) / np.float32(sigma) ** 2 * theta.astype(np.float32) ** 2)
            * inv4cc.astype(np.float32)).astype(np.float64)[..., None]
    r, w = rho.astype(np.float64), weight.astype(np.float64)
    S_w, S_r, S_rr = w.sum(1), (w * r).sum(1), (w * r * r).sum(1)
    S_g, S_gg, S_gr = (w * lobe).sum(1), (w * lobe**2).sum(1), (w * lobe * r).sum(1)
    var_g = (S_gg - S_g**2 / S_w).sum(-1)
    ks = np.where(var_g > 0, np.clip((S_gr - S_r * S_g / S_w).sum(-1) / var_g, 0, None), 0)
    kd = (S_r - ks[:, None] * S_g) / S_w
    k = ks[:, None]
    return (S_rr - 2 * kd * S_r - 2 * k * S_gr + S_w * kd**2 + 2 * kd * k * S_g
            + k**2 * S_gg).sum(-1), S_rr.sum(-1)


@pytest.mark.parametrize("sigma", [0.01, 0.03, 0.1, 0.3, 1.0])
def test_the_sigma_search_error_is_the_closed_form_solve_with_every_observation(texels,
                                                                                 sigma):
    """The search skips lobe values below e^-50 of their peak (most pairs of a narrow
    lobe): its error at each sigma is still the weighted solve over all observations,
    to the rounding of the float32 lobe values."""
    from pipeline.fit.brdf_fit import _lobe_errors

    kd, ks, sigma_true = texels
    rng = np.random.default_rng(5)
    rho, theta, inv4cc = observations(kd, ks, sigma_true, rng, noise=0.01)
    weight = rng.uniform(0.5, 2.0, rho.shape).astype(np.float32)
    weight[:, ::7] = 0.0  # unusable pairs
    rho = np.where(weight > 0, rho, 0).astype(np.float32)
    th2 = np.ascontiguousarray(theta, np.float32) ** 2
    out = np.empty((len(ks), 1))
    _lobe_errors(th2, np.ascontiguousarray(inv4cc, np.float32), rho, weight,
                 np.full((len(ks), 1), np.float32(-1.0) / np.float32(sigma) ** 2), out)
    expected, scale = _closed_form_error(rho, theta, inv4cc, weight, sigma)
    skipped = (th2 / np.float32(sigma) ** 2 > 50).mean()
    if sigma <= 0.03:
        assert skipped > 0.4  # the cut-off is what the narrow trials run on
    # The kernel's float32 exponential and NumPy's may differ by an ulp (6e-8) in a lobe
    # value; the error, a small difference of large sums, moves by up to ~1e-6 of itself.
    np.testing.assert_allclose(out[:, 0], expected, rtol=2e-6, atol=1e-9 * scale.max())


def test_pair_geometry_is_the_half_angle_and_cosines_of_every_pair():
    """The compiled pair geometry against :func:`half_angle` and the cosines in NumPy, at
    texels under and beside the lights, LEDs near the horizon (cosines about min_cos)
    and one straight opposite a camera (no half vector: pi / 2)."""
    from pipeline.core.brdf import half_angle
    from pipeline.fit.brdf_fit import _pair_geometry

    rng = np.random.default_rng(8)
    points = np.c_[rng.uniform(-0.05, 0.05, (50, 2)), np.zeros(50)]
    points[0] = 0.0
    azimuth = rng.uniform(0, 2 * np.pi, 9)
    elevation = np.r_[np.radians([0.5, 2.0, 2.9, 3.1]), rng.uniform(0.1, 1.5, 5)]
    leds = 0.5 * np.c_[np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                       np.sin(elevation)]
    centers = np.array([[0.0, 0.0, 0.5], [0.3, -0.2, 0.25], [0.1, 0.4, 0.03]])
    leds[0] = 2 * points[0] - centers[1]  # at texel 0, exactly opposite camera 1: wi = -wo
    min_cos = float(np.sin(np.radians(3.0)))
    theta = np.empty((50, 27), np.float32)
    inv, usable = np.empty_like(theta), np.empty(theta.shape, bool)
    _pair_geometry(points, leds, centers, min_cos, theta, inv, usable)
    for c, center in enumerate(centers):
        wo = (center - points) / np.linalg.norm(center - points, axis=-1, keepdims=True)
        for j, led in enumerate(leds):
            wi = (led - points) / np.linalg.norm(led - points, axis=-1, keepdims=True)
            p = c * len(leds) + j
            np.testing.assert_array_equal(theta[:, p], half_angle(wi, wo).astype(np.float32))
            ok = (wi[:, 2] >= min_cos) & (wo[:, 2] >= min_cos)
            np.testing.assert_array_equal(usable[:, p], ok)
            with np.errstate(divide="ignore"):
                ref = np.where(ok, 1 / (4 * wi[:, 2] * wo[:, 2]), 0.0).astype(np.float32)
            np.testing.assert_array_equal(inv[:, p], ref)
    assert theta[0, len(leds)] == np.float32(np.pi / 2)
    assert usable.any() and not usable.all()
