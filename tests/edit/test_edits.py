"""The section 6 edits, each by its defining property (issue 8)."""

from dataclasses import replace

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.core.params import PARAMETER_NAMES
from pipeline.core.phi import PhiCurve
from pipeline.core.staf import StafModel
from pipeline.core.synthetic import make_truth
from pipeline.core.times import TimeInfo
from pipeline.edit import edits
from pipeline.edit.quilting import synthesize


@pytest.fixture(scope="module")
def model():
    return make_truth("rusting", (24, 32), seed=5)  # non-monotonic Kd phi, textured


def _follow_phi(model, t):
    return np.stack([model.A[..., k] * model.phi[k](np.full(model.shape, t)) + model.D[..., k]
                     for k in range(5)], -1)


def test_normalize_makes_every_pixel_follow_phi(model):
    out = edits.normalize(model)
    for t in (-0.3, 0.0, 0.37, 1.0, 1.4):
        np.testing.assert_allclose(out.evaluate(t), _follow_phi(model, t), atol=1e-6)
    np.testing.assert_array_equal(out.A, model.A)  # the appearance is kept
    assert out.metadata["edits"][-1]["edit"] == "normalize"
    assert not np.array_equal(model.R, out.R)  # the input is untouched
    only_ks = edits.normalize(model, ["Ks"])
    np.testing.assert_array_equal(only_ks.R[..., :3], model.R[..., :3])
    assert (only_ks.R[..., 3] == 1).all()
    with pytest.raises(InputError, match="unknown parameter 'Kx'"):
        edits.normalize(model, ["Kx"])


def test_extrapolate_is_the_identity_inside_and_clamps_outside(model):
    same, report = edits.extrapolate(model, 0.0, 1.0)
    for t in np.linspace(0, 1, 7):
        np.testing.assert_allclose(same.evaluate(t), model.evaluate(t), atol=1e-6)
    wide, report = edits.extrapolate(model, -1.0, 2.0)
    for s in np.linspace(0, 1, 9):
        np.testing.assert_allclose(wide.evaluate(s), model.evaluate(-1 + 3 * s), rtol=2e-6,
                                   atol=2e-6)  # float32 maps
    # Far outside, every pixel holds its curve's end value (Eq. 3's clamp).
    ends = np.stack([model.A[..., k] * model.phi[k].samples[-1] + model.D[..., k]
                     for k in range(5)], -1)
    far, far_report = edits.extrapolate(model, 0.0, 1e3)
    np.testing.assert_allclose(far.evaluate(1.0), ends, atol=1e-5)
    assert all(p["clamped_above_at_t1"] == 1.0 for p in far_report["parameters"].values())
    # Clamping starts exactly at the reported time.
    k, (y, x) = 3, (5, 7)
    leaves = far_report["leaves"][y, x, k]
    tp = model.R[y, x, k] * leaves - model.O[y, x, k]
    assert tp == pytest.approx(model.phi[k].domain[1], abs=1e-5)
    assert 0 <= report["parameters"]["Ks"]["clamped_below_at_t0"] <= 1
    assert wide.time.times.min() >= 0 and wide.time.times.max() <= 1
    with pytest.raises(InputError, match="t0 < t1"):
        edits.extrapolate(model, 1.0, 1.0)


def test_control_rates_follow_the_map(model):
    mask = np.zeros(model.shape, bool)
    mask[10:14, 4:8] = True  # a footprint
    field = edits.rates_from_mask(mask, scale=3.0)
    out = edits.control_rates(model, field, min_rate=0.2, max_rate=2.0)
    R = out.R[..., 0]
    assert R[11, 5] == pytest.approx(2.0, rel=0.05)  # fastest on the footprint
    from scipy import ndimage

    d = ndimage.distance_transform_edt(~mask)
    # Rates fall with distance from the footprint (Spearman rank correlation ~ -1).
    rank = lambda a: np.argsort(np.argsort(a.ravel()))  # noqa: E731
    assert np.corrcoef(rank(R), rank(d))[0, 1] < -0.95
    assert (out.O[..., 0] == 0).all() and R.min() == pytest.approx(0.2)
    heat = edits.rates_from_heat_source(model.shape, 0.25, 0.75, 0.1)
    y, x = np.unravel_index(np.argmax(heat), heat.shape)
    assert (x + 0.5) / model.shape[1] == pytest.approx(0.25, abs=0.5 / model.shape[1])
    assert 1 - (y + 0.5) / model.shape[0] == pytest.approx(0.75, abs=0.5 / model.shape[0])
    # The rate map really drives the timing: the footprint is further along.
    t = 0.3
    tp = out.effective_time(t)
    assert tp[11, 5, 0] == pytest.approx(2.0 * t, rel=0.05)
    with pytest.raises(InputError, match=r"rate map is \(3, 3\)"):
        edits.control_rates(model, np.ones((3, 3)))
    with pytest.raises(InputError, match="NaN"):
        edits.control_rates(model, np.full(model.shape, np.nan))


def test_control_from_a_mesh_is_fastest_where_it_bends_on_edges(model, tmp_path):
    from pxr import Sdf, Usd, UsdGeom

    from pipeline.edit.mesh_rates import rates_from_mesh

    # A plane with a sharp ridge along u = 0.5: curvature only there.
    n = 33
    u = np.linspace(0, 1, n)
    U, V = np.meshgrid(u, u)
    Z = np.where(np.abs(U - 0.5) < 0.02, 0.2, 0.0)
    points = np.stack([U, V, Z], -1).reshape(-1, 3)
    idx = np.arange(n * n).reshape(n, n)
    quads = np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]], -1).reshape(-1)
    stage = Usd.Stage.CreateNew(str(tmp_path / "ridge.usda"))
    mesh = UsdGeom.Mesh.Define(stage, "/ridge")
    mesh.CreatePointsAttr(points.tolist())
    mesh.CreateFaceVertexCountsAttr([4] * ((n - 1) ** 2))
    mesh.CreateFaceVertexIndicesAttr(quads.tolist())
    UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                            UsdGeom.Tokens.vertex).Set(
        np.stack([U, V], -1).reshape(-1, 2).tolist())
    stage.GetRootLayer().Save()
    flat = edits.normalize(model)  # an even first frame: the edge map does not decide
    flat = StafModel(np.ones_like(flat.A) * 0.1, np.full_like(flat.D, 0.5), flat.R, flat.O,
                     flat.phi, flat.time)
    field = rates_from_mesh(flat, tmp_path / "ridge.usda")
    cols = field.mean(0)
    assert np.argmax(cols) in (model.shape[1] // 2 - 1, model.shape[1] // 2)
    assert cols[0] < 0.2 * cols.max()


def test_transfer_makes_frame_zero_the_new_photograph(model):
    rng = np.random.default_rng(1)
    photo = rng.uniform(0.05, 0.5, (*model.shape, 3))
    out, report = edits.transfer(model, photo, match_brightness=False)
    np.testing.assert_allclose(out.evaluate(0.0)[..., :3], photo, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(out.A[..., 3:], model.A[..., 3:])  # Ks, sigma kept
    assert report["additive_pixels"] == 0
    # The time variation is carried: the ratio of later to first frame is the model's.
    ratio_new = out.evaluate(0.8)[..., :3] / out.evaluate(0.0)[..., :3]
    ratio_old = model.evaluate(0.8)[..., :3] / model.evaluate(0.0)[..., :3]
    np.testing.assert_allclose(ratio_new, ratio_old, rtol=1e-4)
    # A larger photograph is resized; a shifted one is realigned.
    big = np.repeat(np.repeat(photo, 2, 0), 2, 1)
    resized, _ = edits.transfer(model, big, match_brightness=False)
    np.testing.assert_allclose(resized.evaluate(0.0)[..., :3], photo, rtol=1e-4, atol=1e-5)
    first = model.evaluate(0.0)[..., :3].astype(np.float64)
    shifted = np.roll(first, (2, -3), axis=(0, 1))
    _, aligned = edits.transfer(model, shifted, align=True)
    assert aligned["shift_rows_cols"] == pytest.approx([-2.0, 3.0], abs=0.1)
    with pytest.raises(InputError, match="NaN"):
        edits.transfer(model, np.full((*model.shape, 3), np.nan))


def _stationary_model(size=48, seed=0):
    """A stationary texture (tiled random field) with smooth R and O: what quilting is for."""
    from scipy import ndimage

    rng = np.random.default_rng(seed)
    base = ndimage.gaussian_filter(rng.standard_normal((size, size)), 1.5, mode="wrap")
    base = (base - base.min()) / np.ptp(base)
    A = np.stack([0.3 * base, 0.2 * base, 0.1 * base, 2 * base + 0.5, 0.02 + 0 * base], -1)
    D = np.stack([0.2 + 0.1 * base, 0.15 + 0 * base, 0.1 + 0 * base, 0.5 + 0 * base,
                  0.05 + 0.05 * base], -1)
    # Rates and offsets vary smoothly but without a trend across the sample (a trend
    # makes the last frame non-stationary, and quilting then drifts along it).
    slow = ndimage.gaussian_filter(rng.standard_normal((size, size)), 6.0, mode="wrap")
    slow /= np.abs(slow).max()
    R = np.repeat((1.0 + 0.2 * slow)[..., None], 5, -1)
    O = np.repeat((0.05 + 0.05 * slow)[..., None], 5, -1)
    phi = PhiCurve.from_function(lambda s: np.clip(s, 0, 1) ** 2, (-0.2, 1.3), 64)
    return StafModel(A, D, R, O, (phi,) * 5, TimeInfo.uniform(10))


def test_synthesis_matches_the_input_statistics_with_bounded_seams():
    model = _stationary_model()
    out, report = synthesize(model, (96, 112), seed=7)
    assert out.shape == (96, 112)
    for t in (0.0, 1.0):
        a, b = model.evaluate(t).reshape(-1, 5), out.evaluate(t).reshape(-1, 5)
        np.testing.assert_allclose(b.mean(0), a.mean(0), rtol=0.05, atol=1e-3)
        np.testing.assert_allclose(b.std(0), a.std(0), rtol=0.2, atol=1e-3)
    # The recovered factors reproduce the quilted frames: t = 0 and t = 1 are exact.
    assert report["seam_pairs"] > 100
    assert report["seam_jump_ratio"] < 1.5  # seams barely stand out from the texture
    again, _ = synthesize(model, (96, 112), seed=7)
    np.testing.assert_array_equal(again.A, out.A)  # deterministic with a seed
    other, _ = synthesize(model, (96, 112), seed=8)
    assert not np.array_equal(other.A, out.A)
    with pytest.raises(InputError, match="patch"):
        synthesize(model, (96, 112), patch=100)


def test_quilted_timing_copies_every_texel_of_the_input():
    """``timing="quilt"``: every output texel is an input texel, factors and all, so it
    evolves as that texel does at every time, not only at t = 0 and 1."""
    model = _stationary_model()
    out, report = synthesize(model, (80, 72), seed=5, timing="quilt")
    assert report["timing"] == "quilt" and "source_timing_texels" not in report
    flat = {key: getattr(model, key).reshape(-1, 5) for key in "ADRO"}
    texels = out.A.reshape(-1, 5)
    source = np.array([np.flatnonzero((flat["A"] == a).all(-1))[0] for a in texels])
    for key in "ADRO":
        np.testing.assert_array_equal(getattr(out, key).reshape(-1, 5), flat[key][source])
    for t in (-0.25, 0.3, 1.25):
        np.testing.assert_array_equal(out.evaluate(t).reshape(-1, 5),
                                      model.evaluate(t).reshape(-1, 5)[source])
    # The same patches as enlarging: the frames at t = 0 and 1 are the same.
    enlarged, _ = synthesize(model, (80, 72), seed=5)
    for t in (0.0, 1.0):
        np.testing.assert_allclose(enlarged.evaluate(t), out.evaluate(t), atol=1e-5)
    with pytest.raises(InputError, match="timing"):
        synthesize(model, (80, 72), timing="smooth")


def test_enlarged_timing_never_needs_an_amplitude_the_sample_lacks():
    """Enlarged R and O under a texel whose own curve barely moves between its two
    effective times: the quilted change then needs a huge A (and an opposite D) that is
    exact at t = 0 and 1 and wild in between and beyond. Such texels keep their source's
    timing and factors, so no amplitude exceeds the input's, and t = 0 and 1 stay exact."""
    model = _stationary_model()
    # Half the sample changes early (its curve is flat, clamped at 1, by t = 0), half late:
    # the enlarged offsets near the boundary mix the two.
    O = model.O.copy()
    O[:, :24] = -1.5
    model = replace(model, O=O)
    out, report = synthesize(model, (96, 112), seed=7)
    kept = report["source_timing_texels"]
    assert set(kept) == set(PARAMETER_NAMES) and kept["Kd.R"] > 0
    for k in range(5):
        assert np.abs(out.A[..., k]).max() <= np.abs(model.A[..., k]).max()
    quilted, _ = synthesize(model, (96, 112), seed=7, timing="quilt")
    for t in (0.0, 1.0):
        np.testing.assert_allclose(out.evaluate(t), quilted.evaluate(t), atol=1e-5)
    # Between the frames every value stays within the input's range at that time.
    for t in (-0.25, 0.5, 1.25):
        a, b = model.evaluate(t).reshape(-1, 5), out.evaluate(t).reshape(-1, 5)
        span = a.max(0) - a.min(0)
        assert (b.max(0) <= a.max(0) + span).all() and (b.min(0) >= a.min(0) - span).all()


def test_edits_keep_each_pixels_own_curve_set():
    from pipeline.core.synthetic import step_and_bump_truth

    model = step_and_bump_truth((12, 12))
    flat = edits.normalize(model)
    labels = model.labels
    for t in (0.2, 0.5, 0.9):
        want = np.stack([model.A[..., k] * np.choose(labels, [c[k](np.full(model.shape, t))
                                                                for c in model.curve_sets])
                         + model.D[..., k] for k in range(5)], -1)
        np.testing.assert_allclose(flat.evaluate(t), want, atol=1e-6)
    wide, report = edits.extrapolate(model, -1.0, 2.0)
    np.testing.assert_allclose(wide.evaluate(0.5), model.evaluate(0.5), atol=2e-6)
    assert wide.n_curves == 2 and report["leaves"].shape == (12, 12, 5)
    with pytest.raises(InputError, match="2 curve sets"):
        synthesize(model, (24, 24))
