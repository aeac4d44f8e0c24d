"""The section 5.3 fit against simulator ground truth."""

import json

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.core.params import PARAMETER_NAMES
from pipeline.core.synthetic import PROCESSES, synthesize
from pipeline.fit import FitOptions, fit_staf
from pipeline.fit.report import compare_to_truth, format_fit_table

# With F frames and 4 unknowns per pixel, the least-squares residual of a correct
# model is sigma * sqrt((F - 4) / F) ~ 0.93 sigma (F = 30); the error against the
# noise-free stack is sigma * sqrt(4 / F) ~ 0.37 sigma. The bounds leave room
# for phi being estimated too, nothing more.
RESIDUAL_BOUND = 1.05
CLEAN_BOUND = 0.6


def errors_of(sample, model):
    return compare_to_truth(model, sample.truth, sample.clean, sample.tsv.values,
                            sample.tsv.valid, sample.tsv.time.times)


@pytest.mark.parametrize("process", PROCESSES)
def test_reconstruction_is_at_the_noise_level(process):
    s = synthesize(process, (64, 64), 30, noise=0.01, seed=1)
    model, report = fit_staf(s.tsv)
    err = errors_of(s, model)
    for k, name in enumerate(PARAMETER_NAMES):
        sigma = s.noise_sigma[k]
        assert err[name]["rms_observed"] <= RESIDUAL_BOUND * sigma, (name, err[name])
        assert err[name]["rms_clean"] <= CLEAN_BOUND * sigma, (name, err[name])
        assert np.isfinite(model.A[..., k]).all() and np.isfinite(model.O[..., k]).all()
        assert report.parameters[k].noise_sigma == pytest.approx(sigma, rel=0.2)


def test_rate_and_offset_are_recovered_where_identifiable():
    s = synthesize("drying", (64, 64), 30, noise=0.01, seed=2)
    model, _ = fit_staf(s.tsv)
    err = errors_of(s, model)
    for name in PARAMETER_NAMES:
        assert err[name]["identifiable"] > 0.8
        # Standard errors of log R below 0.1 bound the typical rate error at ~0.1 R.
        assert err[name]["rate_error"] < 0.1
        assert err[name]["offset_error"] < 0.05


def test_identifiable_pixels_come_in_regions():
    """A slow change seen by few frames: R and O are not determined, and the pixels
    whose tests pass by chance are scattered. Only those inside a 3x3 block of passing
    pixels stay marked, so every marked pixel has a whole identifiable block around it."""
    from pipeline.core.synthetic import render_tsv, stiff_truth
    from pipeline.fit.grid import box3_count

    truth = stiff_truth((32, 32), 10, timescale=30.0, position="between", seed=3)
    sample = render_tsv(truth, np.linspace(0.0, 1.0, 10), noise=0.01, seed=3)
    model, _ = fit_staf(sample.tsv)
    for k in range(len(PARAMETER_NAMES)):
        ident = model.identifiable[..., k]
        core = box3_count(ident) == 9
        assert not (ident & (box3_count(core) == 0)).any(), PARAMETER_NAMES[k]
    # and where the change is fast and well sampled, most pixels are in such regions
    s = synthesize("drying", (32, 32), 30, noise=0.01, seed=2)
    assert fit_staf(s.tsv)[0].identifiable.mean() > 0.8


def test_few_frames_fit_goes_on_from_the_subset_iterate_that_explains_them_best():
    """Rusting seen by 6 frames: its curve rises, falls and rises again, and the subset
    iteration's RMS wanders between 1.3 and 1.8 noise sigmas; the last iterate fitted
    Kd 3.7 sigmas from the truth (seed 2). Its best iterate, judged by its smooth phi,
    gets within 2 (4 factors on 6 frames leave sqrt(4 / 6) = 0.8 of the noise)."""
    s = synthesize("rusting", (64, 64), 6, noise=0.01, seed=2)
    model, report = fit_staf(s.tsv)
    err = errors_of(s, model)
    for k, name in enumerate(PARAMETER_NAMES):
        assert err[name]["rms_clean"] <= 2.0 * s.noise_sigma[k], (name, err[name])
    moved = [p for p in report.parameters if p.iterate < len(p.trace) - 1]
    assert moved, "no parameter went on from an earlier iterate"
    for p in moved:
        rms = [r for _, r in p.trace]
        assert rms[p.iterate] == min(rms)


def test_fitted_model_is_in_the_paper_gauge():
    s = synthesize("rusting", (40, 40), 20, seed=3)
    model, _ = fit_staf(s.tsv)
    for k in range(5):
        v = model.valid[..., k]
        assert model.A[..., k][v].mean() == pytest.approx(1.0, abs=1e-5)
        assert model.D[..., k][v].mean() == pytest.approx(0.0, abs=1e-5)
        assert model.R[..., k][v].mean() == pytest.approx(1.0, abs=1e-5)
        assert model.O[..., k][v].mean() == pytest.approx(0.0, abs=1e-5)
        j0, j1 = model.phi[k].domain
        assert j0 < 0.1 and j1 > 0.9


def test_full_size_sample_reconstructs_within_1_2x_noise():
    """The issue's figure: 400x400, 30 frames, all 5 parameters, 1% noise."""
    s = synthesize("drying", (400, 400), 30, noise=0.01, seed=0)
    _, report = fit_staf(s.tsv)
    for k, p in enumerate(report.parameters):
        assert p.rms <= 1.2 * s.noise_sigma[k], p.name
    assert report.rms <= 1.2 * np.sqrt(np.mean(s.noise_sigma**2))


def test_report_json_has_rms_timings_and_trace(sample):
    s = sample("drying", size=32, frames=12)
    _, report = fit_staf(s.tsv, FitOptions(iterations=4, max_iterations=4))
    data = json.loads(json.dumps(report.to_json()))
    assert set(data["parameters"]) == set(PARAMETER_NAMES)
    assert data["rms"] > 0 and data["wall_s"] > 0
    for p in data["parameters"].values():
        assert len(p["trace"]) == 4 and 0 <= p["iterate"] < 4
        times = [t for t, _ in p["trace"]]
        assert times == sorted(times)
        assert {"prepare", "subset_iteration", "phi_fit", "full_resolution"} <= set(
            p["timings_s"])
    assert "overall RMS" in format_fit_table(report)


def test_fit_is_deterministic(sample):
    s = sample("charring", size=24, frames=10)
    a, _ = fit_staf(s.tsv)
    b, _ = fit_staf(s.tsv)
    np.testing.assert_array_equal(a.R, b.R)


def test_single_parameter_fit_leaves_the_others_flat(sample):
    s = sample("drying", size=24, frames=10)
    model, report = fit_staf(s.tsv, FitOptions(parameters=("Ks",)))
    assert [p.flat for p in report.parameters] == [True, True, True, False, True]
    np.testing.assert_allclose(model.evaluate(0.3)[..., 0], s.tsv.values[..., 0].mean(0),
                               atol=1e-5)


@pytest.mark.parametrize(("option", "value"), [("subset_size", 0), ("iterations", -1),
                                               ("bandwidth", -0.1), ("parameters", ("Kd",))])
def test_invalid_options_are_refused(option, value):
    with pytest.raises(InputError, match=option):
        FitOptions(**{option: value})


def test_step_like_pixels_are_those_that_jump_within_one_frame_interval():
    """The subset iteration's test: the largest change between consecutive observations
    (in time order, across missing frames) above half the range and three times an even
    spread's; never with three frames, nor without two observations."""
    from pipeline.fit.staf_fit import _step_like

    times = np.linspace(0.0, 1.0, 12)[::-1].copy()  # any order: the test sorts by time
    t = times[:, None].T
    step = (t > 0.4).astype(float)
    ramp = t.copy()
    sigmoid = 1 / (1 + np.exp(-(t - 0.5) / 0.1))
    gap = step.copy()  # the step across two missing frames still counts once
    values = np.vstack([step, ramp, sigmoid, gap, np.zeros_like(t), step])
    weights = np.ones_like(values)
    weights[3, [5, 6]] = 0.0
    values[3, [5, 6]] = np.nan  # not read where the weight is 0
    weights[5, 1:] = 0.0  # one observation
    np.testing.assert_array_equal(_step_like(values, weights, times),
                                  [True, False, False, True, False, False])
    three = np.array([[0.0, 0.1, 1.0]])
    assert not _step_like(three, np.ones_like(three), np.array([0.0, 0.5, 1.0])).any()
