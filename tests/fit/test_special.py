"""The fit's chi-square quantile against scipy.special's, which the fit does not import."""

import numpy as np
import pytest
from scipy.special import chdtri

from pipeline.fit.special import chi2_isf


@pytest.mark.parametrize("q", [1e-3, 1e-8, 0.05, 0.5])
def test_chi2_isf_matches_scipy_over_integer_degrees_of_freedom(q):
    dof = np.arange(1, 3001)
    # Newton stops at 1e-14 relative; the series and fraction hold ~1e-15 each.
    np.testing.assert_allclose(chi2_isf(q, dof), chdtri(dof, q), rtol=1e-12)


def test_chi2_isf_matches_scipy_at_fractional_degrees_of_freedom():
    dof = np.array([0.3, 1.5, 2.5, 77.7, 1234.5])
    np.testing.assert_allclose(chi2_isf(1e-3, dof), chdtri(dof, 1e-3), rtol=1e-12)


def test_chi2_isf_refuses_what_it_does_not_compute():
    with pytest.raises(ValueError, match=r"\(0, 0.5\]"):
        chi2_isf(0.9, np.array([3]))
    with pytest.raises(ValueError, match="positive"):
        chi2_isf(1e-3, np.array([0, 3]))
