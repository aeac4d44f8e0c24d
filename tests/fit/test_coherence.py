"""Factor maps that filter (issue 16): coherent neighbours, valid parameters."""

import numpy as np
import pytest

from pipeline.core.synthetic import synthesize
from pipeline.fit import FitOptions, fit_staf
from pipeline.fit.coherence import reference_fields
from pipeline.fit.staf_fit import coherence_budget
from pipeline.render.texel_check import interpolated_radiance, outside_texel_range, texel_radiance

TIMES = (0.0, 0.5, 1.0, 1.25)


def outside(model, k=4):
    """Share of pixels of a k-pixels-per-texel view outside their four texels' radiance
    range (+-3%), per time: what a renderer interpolating the maps shows."""
    return [outside_texel_range(interpolated_radiance(model, t, k), texel_radiance(model, t), k)
            ["outside"] for t in TIMES]


@pytest.fixture(scope="module")
def fits():
    """Rusting (a non-monotonic Kd curve) and decay (a near-exponential Ks: amplitude and
    offset trade along a valley), 48x48, 30 frames, 1% noise: fitted pixel by pixel and
    with the coherence step."""
    out = {}
    for process in ("rusting", "decay"):
        sample = synthesize(process, (48, 48), 30, noise=0.01, seed=1)
        alone = fit_staf(sample.tsv, FitOptions(coherence=0))
        coherent = fit_staf(sample.tsv)
        out[process] = sample, alone, coherent
    return out


@pytest.mark.parametrize("process", ["rusting", "decay"])
def test_coherent_maps_interpolate_where_pixel_by_pixel_ones_blotch(fits, process):
    """Must show (in numpy, Mitsuba in the benchmark): at most 1% of the pixels outside
    their texels' range at t = 0, 0.5, 1, 1.25, against blotches of the pixel-by-pixel fit;
    and the data's RMS residual within the step's budget (+4.5%)."""
    _sample, (alone, alone_report), (coherent, report) = fits[process]
    before, after = outside(alone), outside(coherent)
    print(process, "outside before", before, "after", after)
    assert max(after) <= 0.01
    assert max(before) > 0.05  # what the step is for: the same data, pixel by pixel
    assert report.rms <= 1.045 * alone_report.rms
    for p, q in zip(report.parameters, alone_report.parameters, strict=True):
        assert p.rms <= 1.045 * q.rms + 1e-12, p.name
        assert p.rms <= 1.045 * p.rms_before_coherence + 1e-12, p.name
        assert "coherence" in p.timings_s or p.flat
        assert q.pixels_cohered == 0 and 0 <= p.pixels_cohered <= p.pixels_valid
    assert sum(p.pixels_cohered for p in report.parameters) > 0


def test_the_coherence_budget_keeps_the_residual_where_few_frames_fit_every_pixel():
    """Three frames: four factors fit every pixel exactly, so any coherent move costs; the
    step takes moves only while each parameter's RMS stays within +4.5% of its own
    full-resolution solve's. (A fit without the step is no reference for the bound: it
    solves to a tighter tolerance, and the step's re-solves often end lower than it.)"""
    moved = 0
    for seed in range(4):
        sample = synthesize("rusting", (24, 24), 3, noise=0.01, seed=seed)
        _, alone = fit_staf(sample.tsv, FitOptions(coherence=0))
        _, coherent = fit_staf(sample.tsv)
        for p, q in zip(coherent.parameters, alone.parameters, strict=True):
            assert q.rms_before_coherence == q.rms
            assert p.rms <= 1.045 * p.rms_before_coherence + 1e-12, (
                seed, p.name, p.rms / max(p.rms_before_coherence, 1e-30))
            moved += p.rms > p.rms_before_coherence
    assert moved  # the budget was spent somewhere: the bound is what held it


def test_the_budget_is_what_the_noise_costs_a_pixel_whose_rate_and_offset_are_given():
    options = FitOptions()
    for frames, expected in ((30, 0.045), (15, np.sqrt(13 / 11) - 1), (10, np.sqrt(8 / 6) - 1),
                             (6, np.sqrt(2) - 1), (4, 0.045), (3, 0.045)):
        n_obs = np.full(100, frames)
        n_obs[:10] = 2  # a few pixels with missing frames do not move the median
        assert coherence_budget(options, n_obs) == pytest.approx(expected)
    assert coherence_budget(FitOptions(coherence_rms_budget=0.5), np.full(9, 10)) == 0.5


def test_ten_frames_of_rust_give_maps_that_interpolate():
    """Ten frames: the step's budget at 30 frames (4.5%) left 10-16% of the pixels of the
    rusting sample outside their texels' range; the noise's own budget at 10 frames
    (15%) brings them within 1%, and the maps no further from the truth than pixel by
    pixel (issue 36; at 6 frames, and on decay's first frame, the maps still blotch)."""
    sample = synthesize("rusting", (48, 48), 10, noise=0.01, seed=0)
    alone, _ = fit_staf(sample.tsv, FitOptions(coherence=0))
    coherent, report = fit_staf(sample.tsv)
    assert max(outside(alone)) > 0.1
    assert max(outside(coherent)) <= 0.01

    def error(model):  # against the truth, per parameter
        diff = model.evaluate_frames(sample.tsv.time.times) - sample.clean
        return np.sqrt(np.mean(diff.reshape(-1, 5) ** 2, axis=0))

    budget = coherence_budget(FitOptions(), np.full(4, 10))
    assert (error(coherent) <= (1 + budget) * error(alone)).all()
    for p in report.parameters:  # the residual to the data: within the budget
        assert p.rms <= (1 + budget) * p.rms_before_coherence + 1e-12, p.name


def test_reference_fields_take_the_median_of_changing_neighbours_then_the_mean():
    shape = (5, 5)
    u = np.zeros(25)
    u[12] = 9.0  # a pixel on the wrong branch, in the middle
    o = np.arange(25, dtype=float)
    use = np.ones(25, bool)
    use[[0, 1, 2]] = False  # not changing: their values must not vote
    u[[0, 1, 2]] = -50.0
    ru, ro = reference_fields(u, o, use, shape, robust=True)
    assert ru[12] == 0.0  # the outlier does not survive its neighbours' median
    assert ru[6] == 0.0  # nor do the non-changing pixels' values next to it
    ru, ro = reference_fields(u, o, use, shape, robust=False)
    assert ro[12] == pytest.approx(np.mean([o[7], o[17], o[11], o[13]]))
    assert ro[0] == pytest.approx(np.mean([o[0], o[5], o[0], o[1]]))  # edges replicated


@pytest.mark.parametrize("process", ["rusting", "decay"])
def test_evaluated_parameters_are_physical_at_every_time(fits, process):
    """Kd, Ks >= 0 and sigma >= 1e-4 wherever the model is evaluated, extrapolated times
    included; the report counts the texels where the clamp acts."""
    _sample, _alone, (model, report) = fits[process]
    for t in (-0.5, *TIMES, 2.0):
        p = model.evaluate(t)
        assert (p[..., :4] >= 0).all() and (p[..., 4] >= 1e-4).all(), t
        raw = model.evaluate(t, clamp=False)
        np.testing.assert_array_equal(model.clamped(t), (raw < [0, 0, 0, 0, 1e-4]).sum((0, 1)))
    for rep in report.parameters:
        assert set(rep.values_clamped) == {"-0.25", "0", "1", "1.25"}


def test_minority_regions_are_the_pieces_the_seams_cut_off_with_the_majoritys_values():
    """A 12x12 patch on another branch (its O a whole unit off, its inside smooth) in a
    smooth 40x40 field: the patch is selected, as one region, and its references are the
    nearest values of the surrounding field; a smooth front is no seam."""
    from pipeline.fit.coherence import minority_regions

    h = w = 40
    y, x = np.mgrid[0:h, 0:w]
    u = 0.01 * x  # a smooth rate gradient
    o = 0.02 * y + 0.3 * np.tanh((x - 30) / 4.0)  # and a front (steps below the seam)
    patch = (y >= 10) & (y < 22) & (x >= 5) & (x < 17)
    o_patch = np.where(patch, o - 1.0, o)
    use = np.ones(h * w, bool)
    select, _, ref_o, labels = minority_regions(u.ravel(), o_patch.ravel(), use, (h, w),
                                                0.5, 0.1)
    np.testing.assert_array_equal(select, patch.ravel())
    assert np.unique(labels[select]).size == 1
    ring = np.abs(ref_o.reshape(h, w)[patch] - o[patch])
    assert ring.max() <= 0.02 * 7 + 1e-9  # the nearest outside pixel: at most 6-7 rows away
    none, *_ = minority_regions(u.ravel(), o.ravel(), use, (h, w), 0.5, 0.1)
    assert not none.any()


def test_the_coherence_passes_read_and_screen_each_band_once_and_let_it_go(monkeypatch):
    """The passes re-read every band; in one process they reuse the full-resolution solve's
    screened bands (the same fit bit for bit as reading them again), kept for one
    parameter only and not beyond ``SCREENED_BYTES``."""
    from pipeline.fit import staf_fit
    from pipeline.fit.tiles import MemoryTiles

    reads = []

    class CountingTiles(MemoryTiles):
        def block(self, k, y0, y1):
            reads.append((k, y0, y1))
            return super().block(k, y0, y1)

    monkeypatch.setattr(staf_fit, "MemoryTiles", CountingTiles)
    # Four bands of 12 rows, so the passes really go band by band.
    options = FitOptions(tile_pixels=48 * 12)
    sample = synthesize("rusting", (48, 48), 30, noise=0.01, seed=1)
    kept_model, kept = fit_staf(sample.tsv, options)
    assert not staf_fit._SCREENED  # nothing held after the fit
    cohered = [k for k, p in enumerate(kept.parameters) if p.pixels_cohered]
    assert cohered
    bands = [(y, y + 12) for y in (0, 12, 24, 36)]
    for k in cohered:  # the solve read each band once; the passes none again
        assert [r[1:] for r in reads if r[0] == k and r[1:] in bands] == bands

    reads.clear()
    monkeypatch.setattr(staf_fit, "SCREENED_BYTES", 0)  # too large to keep: read again
    model, report = fit_staf(sample.tsv, options)
    for k in cohered:
        assert len([r for r in reads if r[0] == k and r[1:] in bands]) > 4
    assert report.rms == kept.rms
    for key in ("A", "D", "R", "O"):
        np.testing.assert_array_equal(getattr(model, key), getattr(kept_model, key))
