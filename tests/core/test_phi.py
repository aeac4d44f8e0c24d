import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.core.phi import PhiCurve


def cubic(s):
    return 2.2 * s - 2.5 * s**2 + 0.6 * s**3


def test_interpolates_samples_exactly_and_linearly_between():
    phi = PhiCurve((-0.5, 1.5), [0.0, 1.0, 3.0, 2.0, 5.0])
    grid = phi.grid()
    np.testing.assert_allclose(phi(grid), phi.samples, atol=1e-12)
    mid = 0.5 * (grid[1:] + grid[:-1])
    np.testing.assert_allclose(phi(mid), 0.5 * (phi.samples[1:] + phi.samples[:-1]), atol=1e-12)


def test_clamps_effective_time_to_domain_and_derivative_is_zero_outside():
    phi = PhiCurve.from_function(cubic, (-0.2, 1.4), 64)
    assert phi(-10.0) == pytest.approx(phi.samples[0])
    assert phi(10.0) == pytest.approx(phi.samples[-1])
    assert phi.derivative(np.array([-1.0, 2.0])).tolist() == [0.0, 0.0]
    s = 0.5 * (phi.grid()[1:] + phi.grid()[:-1])[::9]  # between samples: no kinks
    h = 1e-6
    numeric = (phi(s + h) - phi(s - h)) / (2 * h)
    np.testing.assert_allclose(phi.derivative(s), numeric, rtol=1e-4)


def test_nan_effective_time_gives_nan_not_garbage():
    phi = PhiCurve((0.0, 1.0), [0.0, 1.0])
    out = phi(np.array([0.5, np.nan]))
    assert out[0] == pytest.approx(0.5)
    assert np.isnan(out[1])


def test_reparametrization_is_exact():
    phi = PhiCurve.from_function(cubic, (-0.3, 1.6), 100)
    a, d, r, c = 1.7, -0.3, 0.8, 0.25
    new = phi.reparametrized(a, d, r, c)
    s = np.linspace(new.domain[0] - 0.5, new.domain[1] + 0.5, 301)
    np.testing.assert_allclose(new(s), a * phi(r * s + c) + d, atol=1e-12)


def test_polynomial_and_json_round_trip():
    phi = PhiCurve.from_polynomial([0.6, -2.5, 2.2, 0.0], (0.0, 1.0), 32)
    back = PhiCurve.from_json(phi.to_json())
    assert back.domain == phi.domain and back.poly == phi.poly
    np.testing.assert_array_equal(back.samples, phi.samples)
    np.testing.assert_allclose(phi(0.5), cubic(0.5), atol=2e-3)


@pytest.mark.parametrize(
    ("domain", "samples", "match"),
    [((1.0, 1.0), [0, 1], "domain"), ((0.0, 1.0), [1.0], "2 samples"),
     ((0.0, 1.0), [0.0, np.nan], "non-finite"), ((0.0, np.inf), [0, 1], "domain")],
)
def test_invalid_curves_are_refused(domain, samples, match):
    with pytest.raises(InputError, match=match):
        PhiCurve(domain, samples)


def test_the_float32_interpolant_is_the_curve_to_float32_rounding():
    """Inside J, at its ends, outside it and exactly on the samples."""
    phi = PhiCurve.from_polynomial([0.6, -2.5, 2.2, 0.0], (-0.3, 1.7), 64)
    s = np.concatenate([np.linspace(-1.0, 2.5, 1001), phi.grid()]).astype(np.float32)
    out = phi.at_float32(s)
    assert out.dtype == np.float32
    scale = np.abs(phi.samples).max()
    np.testing.assert_allclose(out, phi(s), rtol=0, atol=8 * np.finfo(np.float32).eps * scale)
    assert out[0] == np.float32(phi.samples[0]) and out[1000] == np.float32(phi.samples[-1])


def _breakpoint_error(phi, s, values):
    """The largest difference between the breakpoint curve and phi, measured densely and at
    every sample (independently of the argument breakpoints() relies on)."""
    grid = np.linspace(0, 1, phi.n_samples)
    x = np.union1d(np.linspace(0.0, 1.0, 20001), grid)
    return float(np.abs(np.interp(x, s, values) - np.interp(x, grid, phi.samples)).max())


@pytest.mark.parametrize("curve", [
    cubic,                                              # smooth, non-monotonic
    lambda s: 1 / (1 + np.exp(-(s - 0.4) / 0.01)),      # stiff: a step within 1% of J
    lambda s: np.where(s < 0.6, 0.0, 1.0),              # a true step between two samples
    lambda s: np.exp(-s / 0.05),                        # fast decay at the start
])
def test_breakpoints_stay_within_the_tolerance_with_few_knots(curve):
    phi = PhiCurve.from_function(curve, (-0.3, 1.2), 1024)
    tolerance = 1e-3 * np.ptp(phi.samples)
    s, values, error = phi.breakpoints(tolerance, 64)
    assert s[0] == 0.0 and s[-1] == 1.0 and np.all(np.diff(s) > 0)
    assert error <= tolerance
    # The error it reports is the error there is (both curves are linear between the
    # union of their points), to float rounding.
    assert _breakpoint_error(phi, s, values) == pytest.approx(error, rel=1e-6, abs=1e-12)
    assert len(s) <= 48  # far fewer than the 1024 samples


def test_breakpoints_of_a_flat_curve_and_a_cap_that_cannot_be_met():
    flat = PhiCurve((0.0, 1.0), np.full(50, 0.3))
    s, values, error = flat.breakpoints(1e-12, 64)
    assert s.tolist() == [0.0, 1.0] and values.tolist() == pytest.approx([0.3, 0.3])
    assert error == pytest.approx(0.0, abs=1e-15)
    noisy = PhiCurve((0.0, 1.0), np.random.default_rng(0).random(500))
    s, values, error = noisy.breakpoints(1e-6, 8)
    assert len(s) == 8 and error > 1e-6  # the best 8 reach, reported, not claimed
    assert _breakpoint_error(noisy, s, values) == pytest.approx(error, rel=1e-6)
    with pytest.raises(ValueError, match="at least 2"):
        noisy.breakpoints(1e-3, 1)
