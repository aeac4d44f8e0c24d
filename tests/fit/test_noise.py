"""The noise level of a STAF fit: the capture's sensor model where it measured one, else
the model-free estimate from the data; RMS/noise per degree of freedom."""

import dataclasses

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.core.params import PARAMETER_NAMES
from pipeline.fit.options import FitOptions
from pipeline.fit.staf_fit import fit_staf


def with_measured_noise(tsv, sigma):
    meta = {**tsv.metadata, "measurement_noise": {
        "model": "sensor", "sigma": dict(zip(PARAMETER_NAMES, map(float, sigma), strict=True))}}
    return dataclasses.replace(tsv, metadata=meta)


@pytest.mark.parametrize("frames", [12, 30])
def test_measured_noise_is_used_and_rms_over_noise_is_one_per_degree_of_freedom(sample,
                                                                                  frames):
    """With the true noise level given (as ``staf fit brdf`` writes the sensor model's),
    the fit uses it, and a model that explains the data leaves a residual of one noise
    variance per degree of freedom: RMS/noise 1 within 5% (48 x 48 x 12 frames leave
    ~18,000 degrees of freedom per parameter, a 0.5% standard error; the rest is the
    model's own misfit), where the raw RMS of 12 frames is sqrt(8/12) = 0.82 of it."""
    s = sample("drying", size=48, frames=frames)
    _, report = fit_staf(with_measured_noise(s.tsv, s.noise_sigma), FitOptions())
    for k, p in enumerate(report.parameters):
        assert p.noise_source == "measurement"
        assert p.noise_sigma == pytest.approx(s.noise_sigma[k], rel=1e-6)
        assert p.rms_over_noise == pytest.approx(1.0, abs=0.05), p.name
        assert p.rms / s.noise_sigma[k] < (0.9 if frames == 12 else 1.0), p.name
        # The model-free estimate is kept beside it, and bounds the noise from above.
        assert p.noise_sigma_residuals > 0.9 * s.noise_sigma[k]


def test_without_a_measurement_the_noise_comes_from_the_residuals(sample):
    s = sample("drying", size=48, frames=12)
    _, report = fit_staf(s.tsv, FitOptions())
    for p in report.parameters:
        assert p.noise_source == "residuals"
        assert p.noise_sigma == p.noise_sigma_residuals > 0


@pytest.mark.parametrize("sigma", [{"Kd.R": -1.0}, {"Kd.R": float("nan")}, {"albedo": 0.1},
                                   {"Ks": "0.1"}, [0.1]])
def test_bad_measured_noise_is_refused_naming_the_entry(sample, sigma):
    s = sample("drying", size=16, frames=6)
    tsv = dataclasses.replace(s.tsv, metadata={**s.tsv.metadata,
                                               "measurement_noise": {"sigma": sigma}})
    with pytest.raises(InputError, match="measurement_noise"):
        fit_staf(tsv, FitOptions())


def test_measured_noise_from_a_partial_measurement_leaves_the_others_estimated(sample):
    s = sample("drying", size=32, frames=12)
    tsv = dataclasses.replace(s.tsv, metadata={**s.tsv.metadata, "measurement_noise": {
        "sigma": {"Ks": float(s.noise_sigma[3])}}})
    _, report = fit_staf(tsv, FitOptions())
    assert [p.noise_source for p in report.parameters] == \
        ["residuals"] * 3 + ["measurement", "residuals"]
    assert np.isfinite([p.rms_over_noise for p in report.parameters]).all()
