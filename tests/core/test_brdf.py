import numpy as np
import pytest

from pipeline.core.brdf import brdf, half_angle, rho_normalized


def unit(v):
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def direction(theta, phi=0.0):
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                     np.cos(theta)], axis=-1)


def test_white_lambertian_reads_one_and_integrates_to_albedo():
    wi = direction(0.3)
    # Monte Carlo-free check: integrate f cos over the hemisphere on a grid.
    t = np.linspace(0, np.pi / 2, 400)[:-1] + np.pi / 4 / 399
    p = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    T, P = np.meshgrid(t, p, indexing="ij")
    wo = direction(T, P)
    f = brdf(1.0, 0.0, 0.1, wi, wo)
    integral = np.sum(f * np.cos(T) * np.sin(T)) * (np.pi / 2 / 399) * (2 * np.pi / 200)
    assert integral == pytest.approx(1.0, rel=5e-3)
    assert rho_normalized(1.0, 0.0, 0.1, wi, direction(1.0)) == pytest.approx(1.0)


def test_specular_peak_in_the_mirror_direction():
    theta = 0.4
    wi, wo = direction(theta, 0.0), direction(theta, np.pi)
    expected = 0.2 + 5.0 / (4 * np.cos(theta) ** 2)
    assert rho_normalized(0.2, 5.0, 0.1, wi, wo) == pytest.approx(expected, rel=1e-12)
    off = rho_normalized(0.2, 5.0, 0.1, wi, direction(theta + 0.1, np.pi))
    # theta_h = 0.05 off the mirror direction: exp(-(0.05 / 0.1)^2) of the lobe.
    assert off == pytest.approx(0.2 + 5.0 * np.exp(-0.25) / (
        4 * np.cos(theta) * np.cos(theta + 0.1)), rel=1e-9)


def test_half_angle_is_accurate_near_the_normal():
    eps = 1e-9
    wi, wo = direction(eps, 0.0), direction(eps, 0.0)
    assert half_angle(wi, wo) == pytest.approx(eps, rel=1e-6)  # acos would return 0 or ~1e-8
    assert half_angle(unit([1, 0, 0]), unit([-1, 0, 0])) == pytest.approx(np.pi / 2)


def test_grazing_angles_and_tiny_sigma_stay_finite():
    thetas = np.array([0.0, 1.0, np.pi / 2 - 1e-12, np.pi / 2, np.pi / 2 + 0.1])
    wi = direction(thetas[:, None], 0.0)
    wo = direction(thetas[None, :], np.pi)
    for sigma in (1e-12, 0.01, 0.5):
        rho = rho_normalized(np.array([0.1, 0.2, 0.3]), 30.0, sigma, wi, wo)
        assert rho.shape == (5, 5, 3)
        assert np.isfinite(rho).all()
        hidden = (np.cos(thetas[:, None]) <= 0) | (np.cos(thetas[None, :]) <= 0)
        assert (rho[hidden] == 0).all()
    # sigma = 0: a lobe that is 1 exactly at theta_h = 0 and 0 elsewhere, never NaN.
    normal = direction(0.0)
    assert rho_normalized(0.0, 1.0, 0.0, normal, normal) == pytest.approx(0.25)
    assert rho_normalized(0.0, 1.0, 0.0, direction(0.2), direction(0.3, np.pi)) == 0.0


def test_rgb_albedo_broadcasts_against_directions():
    wi = direction(np.array([0.1, 0.2]))
    rho = rho_normalized(np.array([[0.1, 0.2, 0.3], [0.3, 0.2, 0.1]]), np.array([1.0, 2.0]),
                         0.2, wi, direction(0.3, np.pi))
    assert rho.shape == (2, 3)
    np.testing.assert_allclose(rho[:, 1] - rho[:, 0], [0.1, -0.1])
