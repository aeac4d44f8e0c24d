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
