"""Coarse levels that evaluate like the fine ones average (issue 16, item 2)."""

import numpy as np
import pytest

from pipeline.core.downsample import (
    FIT_TIMES,
    box_downsampled,
    downsample_error,
    fit_downsampled,
    footprint_weights,
    mip_levels,
    mip_shapes,
)
from pipeline.core.errors import InputError
from pipeline.core.synthetic import make_truth, static_sample, step_and_bump_truth, synthesize
from pipeline.fit import fit_staf


def test_mip_shapes_halve_rounding_down_to_one_texel():
    assert mip_shapes((32, 32)) == [(16, 16), (8, 8), (4, 4), (2, 2), (1, 1)]
    assert mip_shapes((10, 12)) == [(5, 6), (2, 3), (1, 1)]
    assert mip_shapes((1, 5)) == [(1, 2), (1, 1)]
    assert mip_shapes((1, 1)) == []


@pytest.mark.parametrize(("n_fine", "n_coarse"), [(8, 4), (5, 2), (7, 3), (3, 3), (9, 1)])
def test_footprints_share_texels_by_area(n_fine, n_coarse):
    w = footprint_weights(n_fine, n_coarse).toarray()
    np.testing.assert_allclose(w.sum(1), 1.0)
    # Every fine texel is covered once in all (the footprints tile the map).
    np.testing.assert_allclose(w.sum(0) * n_fine / n_coarse, 1.0)
    # Texels are cells: the footprint's mean of a cell-wise signal, summed finely.
    values = np.random.default_rng(n_fine).random(n_fine)
    fine = np.repeat(values, 3000)
    expected = fine.reshape(n_coarse, -1).mean(1)
    np.testing.assert_allclose(w @ values, expected, rtol=1e-12)


@pytest.fixture(scope="module")
def rust():
    """A rusting sample's truth (non-monotonic Kd curves, offsets varying across the
    texture: neighbours change at different times), 64 x 48."""
    return make_truth("rusting", (48, 64), seed=3)


def _errors(model, levels):
    return [(downsample_error(model, lv), downsample_error(model, box_downsampled(model,
                                                                                lv.shape)))
            for lv in levels]


def test_fitted_levels_predict_the_average_better_than_box_filtered_factors(rust):
    """Relative to each parameter's range over texels and the check times (t = 0, 0.5, 1,
    1.25), on the truth of a rusting sample: never worse than averaging the factors, below
    0.5% at level 1 (at the coarsest levels a footprint holds texels changing at quite
    different times, whose average no single shifted curve follows: a few %)."""
    levels = mip_levels(rust)
    assert [lv.shape for lv in levels] == mip_shapes(rust.shape)
    for level, (fit, box) in enumerate(_errors(rust, levels), start=1):
        for name in fit:
            assert fit[name]["rms"] <= 1.05 * box[name]["rms"] + 1e-6, (level, name)
            if level == 1:
                assert fit[name]["rms"] < 0.005, (name, fit[name])


def test_fitted_levels_of_a_fitted_model_gain_most():
    """A fitted model's factors vary from texel to texel more than the truth's (noise,
    the gauge each texel settled in): averaging them misses more. Levels 1 and 2 of a
    coherent fit of a noisy rusting sample: within 0.5% of the range, and at least 3x
    better than box-filtered factors on the parameter box filtering misses most."""
    sample = synthesize("rusting", (48, 48), 30, noise=0.01, seed=1)
    model, _ = fit_staf(sample.tsv)
    for fit, box in _errors(model, mip_levels(model)[:2]):
        assert max(e["rms"] for e in fit.values()) < 0.005
        assert max(box[n]["rms"] / fit[n]["rms"] for n in fit) > 3


def test_a_uniform_footprint_keeps_its_factors(rust):
    """Where every fine texel of a footprint is the same, the coarse texel is that texel:
    the fit starts there and nothing is better."""
    p = np.zeros((8, 8, 5))
    p[..., :3], p[..., 3], p[..., 4] = 0.4, 2.0, 0.2
    flat = static_sample(p)
    coarse = fit_downsampled(flat, [(4, 4), (1, 1)])
    for lv in coarse:
        np.testing.assert_allclose(lv.evaluate(0.3), flat.evaluate(0.3)[:lv.shape[0],
                                                                        :lv.shape[1]],
                                   atol=1e-6)


def test_odd_sizes_and_extrapolated_times(rust):
    odd = make_truth("decay", (13, 7), seed=1)
    levels = mip_levels(odd)
    assert [lv.shape for lv in levels] == [(6, 3), (3, 1), (1, 1)]
    # The levels are least squares over FIT_TIMES, extrapolation included, so
    # over those times no box average can do better (up to the solver's
    # tolerance); at the extrapolated ends alone they stay within the range's 5%.
    for lv in levels:
        fit = downsample_error(odd, lv, times=FIT_TIMES)
        box = downsample_error(odd, box_downsampled(odd, lv.shape), times=FIT_TIMES)
        ends = downsample_error(odd, lv, times=(-0.25, 1.25))
        for name in fit:
            assert fit[name]["rms"] <= 1.05 * box[name]["rms"] + 1e-6, (lv.shape, name)
            assert ends[name]["rms"] <= 0.05, (lv.shape, name)


@pytest.mark.parametrize("shape", [(64, 48), (13, 7)])
def test_levels_fitted_in_bands_are_the_levels_fitted_whole(monkeypatch, shape):
    """Bands of a few coarse rows, from the fine model a few rows at a time (what keeps a
    4K model's fit within memory), give the same maps, bit for bit, as one band of the
    whole level from the whole fine model: every texel's fit is its own, and a coarse
    row's footprint average is the same sum wherever its fine rows are cut."""
    import pipeline.core.downsample as downsample

    model = make_truth("rusting", shape, seed=4)
    whole = mip_levels(model)
    # A band of one coarse row of level 1 (half the rows), fewer texels deeper down.
    monkeypatch.setattr(downsample, "BAND_VALUES", (shape[1] // 2) * FIT_TIMES.size)
    assert len(list(downsample._bands(shape[0] // 2, (shape[1] // 2) * FIT_TIMES.size))) \
        == shape[0] // 2
    # Three fine rows at a time: footprints cut across chunks at every level (odd ones
    # partly, 13 rows into 6).
    monkeypatch.setattr(downsample, "FINE_ROWS", 3)
    banded = mip_levels(model)
    for a, b in zip(whole, banded, strict=True):
        for key in "ADRO":
            np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)


def test_several_curve_sets_are_refused_with_a_reason():
    with pytest.raises(InputError, match="curve sets"):
        mip_levels(step_and_bump_truth((8, 8)))
    with pytest.raises(InputError, match="two distinct"):
        fit_downsampled(make_truth("drying", (4, 4), seed=0), [(2, 2)], times=[0.5, 0.5])
