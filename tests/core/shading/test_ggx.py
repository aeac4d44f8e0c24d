"""The Gaussian lobe in MaterialX's standard library: the floor, the portable lobe's fit.

The fit and the floor are computed here afresh and compared with what
``mtlx/staf_ggx_mapping.json`` (the network's coefficients) says; the numpy mirror
of MaterialX's BSDF they rest on is checked against MaterialX's own GLSL in
``test_portable.py``.
"""

import json

import numpy as np
import pytest

from pipeline.core.brdf import rho_normalized
from pipeline.core.shading import ggx
from pipeline.core.shading.paths import GGX_GLSL_FILE, LIBRARY_DIR


@pytest.fixture(scope="module")
def committed():
    return json.loads((LIBRARY_DIR / "staf_ggx_mapping.json").read_text())


def test_the_committed_mapping_is_a_fresh_fit(committed):
    """python -m pipeline.core.shading.ggx writes what the network reads: refit, the same
    coefficients and errors (about 40 s: the floor at 99 points, twice)."""
    fresh = ggx.fit_mapping()
    np.testing.assert_allclose(committed["coefficients"], fresh["coefficients"], atol=2e-6)
    for old, new in zip(committed["grid"], fresh["grid"], strict=True):
        assert (old["sigma"], old["k"]) == (new["sigma"], new["k"])
        for key in ("floor_rms", "floor_mean", "portable"):
            for stat in ("rms", "mean", "p95", "over_25"):
                assert old[key][stat] == pytest.approx(new[key][stat], rel=1e-4, abs=1e-7)


def test_the_portable_lobe_is_within_the_goal_of_the_floor_everywhere(committed):
    """Over sigma 0.02-0.6 and Ks / Kd 0.1-1000: the fitted polynomials' lobe within 1.25x
    of the best single GGX lobe chosen for each point alone (in fact within 2%); where the
    lobe is wide its Fresnel shaping and view weight beat that floor."""
    ratios = np.array([row["portable"]["ratio_to_floor"] for row in committed["grid"]])
    assert ratios.max() <= 1.25 and ratios.max() == pytest.approx(
        committed["worst_ratio_to_floor"])
    assert ratios.max() < 1.02
    wide = [r["portable"]["ratio_to_floor"] for r in committed["grid"] if r["sigma"] > 0.4]
    assert max(wide) < 0.95
    # The floor grows with the lobe's width and with Ks against Kd (the tails GGX cannot
    # lose): no single lobe is exact.
    floor = {(r["sigma"], r["k"]): r["floor_mean"]["mean"] for r in committed["grid"]}
    sigmas, ks = ggx.grid()
    assert all(floor[sigmas[i], ks[4]] < floor[sigmas[i + 1], ks[4]] for i in range(8))
    assert all(floor[sigmas[5], ks[j]] < floor[sigmas[5], ks[j + 1]] for j in range(8))
    assert floor[sigmas[5], ks[0]] < 1e-3 < floor[sigmas[5], ks[-1]]


def test_the_floor_is_a_minimum():
    pairs = ggx.measure(0.1)
    best = ggx.floor_lobe(0.1, 10.0, pairs)
    for scale_w, scale_a in ((1.05, 1.0), (0.95, 1.0), (1.0, 1.05), (1.0, 0.95)):
        def rms(w, a):
            lobe = w * ggx.mx_specular(pairs[0], pairs[1], a, 1.0, 1.0, 1.0)
            e, f = ggx._dir_albedo(np.clip(pairs[1][:, 2], 1e-7, 1), a)
            lobe = lobe / (1 + (1 - (e + f)) / (e + f))
            return np.sqrt(np.sum(ggx._relative_residuals(0.1, 10.0, pairs, lobe) ** 2))
        assert rms(best["weight"] * scale_w, best["alpha"] * scale_a) > best["rms"]


def test_the_measure_is_the_uniform_measure_over_pairs():
    """The importance-sampled pairs integrate like uniform ones: the mean of cos_o over the
    cap and a narrow lobe's integral (the Gaussian's, about pi sigma^2 / (4 cos))."""
    mu = np.cos(np.radians(ggx.MAX_POLAR_DEG))
    for sigma in (0.02, 0.3):
        wi, wo, w = ggx.measure(sigma)
        assert w.sum() == pytest.approx(1.0)
        assert np.sum(w * wo[:, 2]) == pytest.approx((1 + mu) / 2, rel=0.01)
        assert np.sum(w * wi[:, 2]) == pytest.approx((1 + mu) / 2, rel=0.01)
    wi, wo, w = ggx.measure(0.02)
    lobe = np.sum(w * np.exp(-(ggx_half(wi, wo) / 0.02) ** 2))
    # Fraction of the cap's solid angle inside the lobe, for lights over the cap.
    expected = np.pi * 0.02**2 * 4 * np.mean(wi[:, 2]) / (2 * np.pi * (1 - mu))
    assert lobe == pytest.approx(expected, rel=0.1)


def ggx_half(wi, wo):
    from pipeline.core.brdf import half_angle

    return half_angle(wi, wo)


def test_portable_rho_at_the_edges():
    """Finite and physical: no lobe without Ks (exactly Lambert), black Kd, HDR Ks, sigma
    at its floor, grazing light and view, below the horizon."""
    wi = np.array([[0.0, 0.0, 1.0], [np.sin(1.5), 0.0, np.cos(1.5)], [0.6, 0.0, 0.8],
                   [0.0, 0.0, -1.0]])
    wo = np.array([[0.0, 0.0, 1.0], [-np.sin(1.55), 0.0, np.cos(1.55)], [-0.6, 0.0, 0.8],
                   [0.0, 0.0, 1.0]])
    for kd, ks, sigma in ((0.3, 0.0, 0.1), (0.0, 5.0, 0.1), (0.3, 30.0, 0.05),
                          (0.3, 1.0, 1e-6), (0.3, 1.0, 2.0)):
        rho = ggx.portable_rho(np.full(3, kd), ks, sigma, wi, wo)
        assert np.isfinite(rho).all() and (rho >= 0).all(), (kd, ks, sigma)
        assert (rho[3] == 0).all()  # light below the surface
        if ks == 0:
            np.testing.assert_allclose(rho[:3], kd)
    # Near the peak the portable lobe is the paper's, within its floor.
    exact = rho_normalized(0.3, 1.0, 0.2, wi[2], wo[2])
    assert ggx.portable_rho(0.3, 1.0, 0.2, wi[2], wo[2]) == pytest.approx(exact, rel=0.3)


def test_preview_parameters_are_a_specular_workflow():
    sigma = np.array([0.02, 0.1, 0.3, 0.6])
    roughness, specular = ggx.preview_parameters(np.full((4, 3), 0.3), np.full(4, 2.0), sigma)
    assert np.all(np.diff(roughness) > 0) and np.all((roughness > 0) & (roughness <= 1))
    q = ggx.lobe_parameters(sigma, 2.0 / 0.3)
    np.testing.assert_allclose(roughness**2, sigma * np.exp(q[:, 1]))
    np.testing.assert_allclose(specular, np.minimum(2.0 * sigma**2 * np.exp(q[:, 0]), 1))
    _, none = ggx.preview_parameters(np.full(3, 0.3), 0.0, 0.1)
    assert none == 0.0
    _, saturated = ggx.preview_parameters(np.full(3, 0.3), 30.0, 0.6)
    assert saturated == 1.0  # clipped (the publish report counts such texels)


def test_dome_light_roughness_constants_are_a_fresh_fit():
    np.testing.assert_allclose(ggx.PREFILTER_ALPHA_COEFFS, ggx.fit_prefilter_roughness(),
                               atol=1e-5)
    glsl = GGX_GLSL_FILE.read_text()  # the dome-light roughness of the GLSL lobe
    assert all(f"{v:.6g}" in glsl for v in ggx.PREFILTER_ALPHA_COEFFS)
