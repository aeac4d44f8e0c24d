"""The display error of parameter changes (pipeline/publish/display_error.py, issue 39):
rendered through the BRDF and the OCIO display, and its first-order form."""

import numpy as np
import pytest

from pipeline.core.brdf import rho_normalized
from pipeline.publish import display_error as de


def _parameters(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(0.0, 0.8, n) for _ in range(3)]
                    + [rng.uniform(0.0, 3.0, n), rng.uniform(0.05, 0.5, n)], -1
                    ).astype(np.float32).reshape(n, 1, 5)


def test_directions_are_unit_and_above_the_surface():
    wi, wo = de.directions()
    assert wi.shape == wo.shape == (len(de.DIRECTIONS), 3)
    np.testing.assert_allclose(np.linalg.norm(wi, axis=-1), 1)
    np.testing.assert_allclose(np.linalg.norm(wo, axis=-1), 1)
    assert (wi[:, 2] > 0.1).all() and (wo[:, 2] > 0.1).all()  # grazing, not below


def test_the_rendered_error_is_the_displayed_difference_of_the_brdf():
    """A grey diffuse texel (Ks = 0) whose albedo moves: the error is the largest display
    difference of ``Kd cos_i`` over the directions, through the config's view."""
    from pipeline.core.color import display_view, ocio_config

    exact = np.array([[0.18, 0.18, 0.18, 0.0, 0.2]], np.float32)
    stored = exact + np.array([[0.01, 0.0, 0.0, 0.0, 0.0]], np.float32)
    wi, wo = de.directions()
    import PyOpenColorIO as ocio

    config = ocio_config()
    display, view = display_view(config)
    cpu = config.getProcessor(ocio.DisplayViewTransform(
        src="lin_rec709", display=display, view=view)).getDefaultCPUProcessor()

    def shown(p):
        rgb = (rho_normalized(p[:3], p[3], p[4], wi, wo) * wi[:, 2:3]).astype(np.float32)
        cpu.applyRGB(rgb)
        return np.clip(rgb, 0, 1) * 255

    want = np.abs(shown(stored[0]) - shown(exact[0])).max()
    assert want > 0.5  # a visible change: the test measures something
    np.testing.assert_allclose(de.display_error(exact, stored), [want], rtol=1e-5)
    assert de.display_error(exact, exact).max() == 0


def test_the_first_order_error_is_the_rendered_one_for_small_changes():
    """``sum_k gain_k |delta_k|`` against rendering both: for one parameter moved by 1e-3
    to 2e-3 the remainder is second order (well under 10%), so the ratio stays near 1."""
    params = _parameters(4000)
    sensitivity = de.Sensitivity(params)
    rng = np.random.default_rng(1)
    for k in range(5):
        delta = np.zeros_like(params)
        delta[..., k] = 1e-3 * (1 + rng.random(params.shape[:2]))
        first = sensitivity.error(delta[..., [k]], [k])
        rendered = sensitivity.rendered_error(params + delta)
        np.testing.assert_allclose(rendered, de.display_error(params, params + delta),
                                   rtol=1e-6, atol=1e-6)
        seen = rendered > 0.05
        assert seen.mean() > 0.2  # most texels show the change: the ratio is measured
        ratio = rendered[seen] / first[seen]
        assert 0.9 < np.percentile(ratio, 1) and np.percentile(ratio, 99) < 1.1


def test_summaries_and_bad_input():
    errors = np.linspace(0, 1, 100001)
    summary = de.summary(errors)
    assert summary["max"] == 1 and summary["p99.9"] == pytest.approx(0.999, abs=1e-6)
    assert de.summary(np.array([0.1, np.nan]))["p99.9"] == np.inf
    params = _parameters(3)
    with pytest.raises(ValueError, match="differ"):
        de.display_error(params, params[:2])
    with pytest.raises(ValueError, match="last axis"):
        de.display_error(params[..., :4], params[..., :4])
    sensitivity = de.Sensitivity(params)
    bad = params.copy()
    bad[0, 0, 0] = np.nan
    assert np.isinf(sensitivity.error(bad - params, range(5))[0, 0])
