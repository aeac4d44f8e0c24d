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
    out, count = frontal_diffuse(rho, spec, allowed)
    assert (count == L - 3 - 10).all()
    np.testing.assert_allclose(out, kd, atol=0.01)
    none, zero = frontal_diffuse(rho, spec, np.zeros((T, L), bool))
    assert np.isnan(none).all() and (zero == 0).all()
