"""The exact time-varying BSDF in Mitsuba 3 against the numpy BRDF (DESIGN.md section 2)."""

import numpy as np
import pytest

from pipeline.core.brdf import rho_normalized
from pipeline.core.synthetic import make_truth

ROWS, COLS = 12, 16


def _flat_scene(mi_, model, wi):
    """The model on a plane filling an orthographic view (one pixel per texel), a sun."""
    from pipeline.render.mitsuba_bsdf import model_key

    T = mi_.ScalarTransform4f
    return mi_.load_dict({
        "type": "scene",
        "integrator": {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0},
        "sensor": {"type": "orthographic",
                   "to_world": T().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": COLS, "height": ROWS,
                            "rfilter": {"type": "box"}, "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": 4}},
        "plane": {"type": "rectangle", "to_world": T().scale([1, ROWS / COLS, 1]),
                  "bsdf": {"type": "staf", "model": model_key(model), "filter_type": "nearest"}},
        "sun": {"type": "directional", "direction": (-wi).tolist(),
                "irradiance": {"type": "rgb", "value": 1.0}},
    })


@pytest.fixture(scope="module")
def scene_and_model():
    from pipeline.render.mitsuba_bsdf import _mi, register

    mi_ = _mi()
    register()
    model = make_truth("rusting", (ROWS, COLS), seed=3)  # non-monotonic Kd phi, textured
    wi = np.array([np.sin(np.radians(35)), 0.2, np.cos(np.radians(35))])
    wi /= np.linalg.norm(wi)
    return mi_, _flat_scene(mi_, model, wi), model, wi


@pytest.mark.parametrize("t", [-0.2, 0.45, 1.3])
def test_flat_plane_matches_the_exact_brdf(scene_and_model, t):
    """Must show: a flat textured plane, orthographic camera, directional light.

    With a delta light and texel-sized pixels there is no Monte Carlo noise left
    (every sample of a pixel sees the same texel and the same directions), so the
    tolerance is float32 rounding."""
    mi_, scene, model, wi = scene_and_model
    bsdf = scene.shapes()[0].bsdf()
    bsdf.set_time(t)
    image = np.array(mi_.render(scene))
    p = model.evaluate(t)
    wo = np.broadcast_to([0.0, 0.0, 1.0], (ROWS, COLS, 3))
    exact = rho_normalized(p[..., :3], p[..., 3], p[..., 4], np.broadcast_to(wi, wo.shape),
                           wo) / np.pi * wi[2]
    np.testing.assert_allclose(image, exact, rtol=1e-5, atol=1e-6)
    assert np.abs(image[::-1] - exact).max() > 1e-3  # orientation matters: a flip fails


def _uniform_key(kd, ks, sigma):
    from pipeline.core.synthetic import static_sample
    from pipeline.render.mitsuba_bsdf import model_key

    p = np.zeros((2, 2, 5))
    p[..., :3], p[..., 3], p[..., 4] = kd, ks, sigma
    return model_key(static_sample(p))


@pytest.mark.parametrize("kd, ks, sigma", [(0.4, 1.0, 0.2), (0.2, 5.0, 0.1), (0.5, 0.0, 0.3),
                                           (0.1, 20.0, 0.5), (0.2, 5.0, 0.05)])
def test_importance_sampling_passes_the_chi_square_test(scene_and_model, kd, ks, sigma):
    """For sigma 0.05 the test's own PDF quadrature (4 points per cell side by default)
    cannot integrate the narrow lobe (its PDF sum reads 1.12): 16 per side."""
    from mitsuba import chi2

    sample, pdf = chi2.BSDFAdapter("staf", f'<string name="model" '
                                           f'value="{_uniform_key(kd, ks, sigma)}"/>')
    test = chi2.ChiSquareTest(domain=chi2.SphericalDomain(), sample_func=sample, pdf_func=pdf,
                              sample_dim=3, ires=16 if sigma < 0.1 else 4)
    assert test.run()


@pytest.mark.parametrize("sigma", [0.02, 0.05, 0.2])
def test_the_sampling_pdf_integrates_to_one_over_the_hemisphere(scene_and_model, sigma):
    """Midpoint quadrature, 3000 x 2000 cells: 1 at normal incidence; below 1 towards
    grazing, by the share of lobe samples that fall under the horizon (given zero weight)."""
    import drjit as dr

    mi_ = scene_and_model[0]
    bsdf = mi_.load_dict({"type": "staf", "model": _uniform_key(0.2, 5.0, sigma)})
    th = (np.arange(3000) + 0.5) / 3000 * (np.pi / 2)
    ph = (np.arange(2000) + 0.5) / 2000 * 2 * np.pi
    T, P = np.meshgrid(th, ph, indexing="ij")
    wo = [np.ravel(c).astype(np.float32) for c in (np.sin(T) * np.cos(P),
                                                   np.sin(T) * np.sin(P), np.cos(T))]
    area = (np.pi / 2 / 3000) * (2 * np.pi / 2000) * np.sin(T).ravel()
    totals = []
    for incidence in (0.0, 45.0, 80.0):
        si = dr.zeros(mi_.SurfaceInteraction3f)
        si.uv = mi_.Point2f(0.5, 0.5)
        a = np.radians(incidence)
        si.wi = mi_.Vector3f(float(np.sin(a)), 0.0, float(np.cos(a)))
        pdf = np.array(bsdf.pdf(mi_.BSDFContext(), si, mi_.Vector3f(*wo)), np.float64)
        totals.append(float((pdf * area).sum()))
    assert totals[0] == pytest.approx(1.0, abs=2e-3)
    assert totals[2] <= totals[1] + 1e-3 <= 1.0 + 2e-3


def test_grazing_angles_and_sigma_near_zero_stay_finite(scene_and_model):
    mi_ = scene_and_model[0]
    import drjit as dr

    key = _uniform_key(0.3, 30.0, 1e-7)  # below the floor: sigma is clamped to 1e-4
    bsdf = mi_.load_dict({"type": "staf", "model": key})
    si = dr.zeros(mi_.SurfaceInteraction3f)
    si.uv = mi_.Point2f(0.5, 0.5)
    angles = np.radians([0.0, 89.999, 90.0])
    for a in angles:
        si.wi = mi_.Vector3f(float(np.sin(a)), 0.0, float(np.cos(a)))
        for b in angles:
            wo = mi_.Vector3f(float(-np.sin(b)), 0.0, float(np.cos(b)))
            ctx = mi_.BSDFContext()
            value = np.array(bsdf.eval(ctx, si, wo))
            pdf = np.array(bsdf.pdf(ctx, si, wo))
            assert np.isfinite(value).all() and np.isfinite(pdf).all(), (a, b)
            sampled, weight = bsdf.sample(ctx, si, 0.7, mi_.Point2f(0.3, 0.6))
            assert np.isfinite(np.array(weight)).all()
            assert np.isfinite(np.array(sampled.wo)).all() and np.isfinite(sampled.pdf)


def test_changing_the_time_does_not_recompile(scene_and_model):
    import drjit as dr

    mi_, scene, _, _ = scene_and_model
    bsdf = scene.shapes()[0].bsdf()
    bsdf.set_time(0.1)
    first = np.array(mi_.render(scene))
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        images = []
        for t in (0.5, 0.9):
            bsdf.set_time(t)
            images.append(np.array(mi_.render(scene)))
            misses = [h for h in dr.kernel_history() if h.get("type") == dr.KernelType.JIT
                      and not h.get("cache_hit", True)]
            assert not misses, f"time {t}: {len(misses)} kernels compiled"
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert np.abs(images[0] - first).max() > 1e-4  # and the time did change the image


def test_several_curve_sets_render_each_texel_with_its_own_curve(scene_and_model):
    """A two-process model on the same flat plane: exact per texel, both curve sets used."""
    from pipeline.core.synthetic import step_and_bump_truth

    mi_, _, _, wi = scene_and_model
    model = step_and_bump_truth((ROWS, COLS))
    assert 0 < model.labels.mean() < 1
    scene = _flat_scene(mi_, model, wi)
    bsdf = scene.shapes()[0].bsdf()
    wo = np.broadcast_to([0.0, 0.0, 1.0], (ROWS, COLS, 3))
    for t in (0.5, 1.0):
        bsdf.set_time(t)
        image = np.array(mi_.render(scene))
        p = model.evaluate(t)
        exact = rho_normalized(p[..., :3], p[..., 3], p[..., 4], np.broadcast_to(wi, wo.shape),
                               wo) / np.pi * wi[2]
        np.testing.assert_allclose(image, exact, rtol=1e-5, atol=1e-6)


def test_parameters_below_the_physical_range_render_clamped(scene_and_model):
    """Issue 16: where the model extrapolates below zero (Kd.B and Ks shifted down here)
    the BSDF evaluates Kd, Ks >= 0 and sigma >= 1e-4, as ``staf eval`` writes them: the
    exact BRDF of the clamped parameters, no negative pixel."""
    from pipeline.render.mitsuba_bsdf import model_key

    mi_, _, model, wi = scene_and_model
    shifted = make_truth("rusting", (ROWS, COLS), seed=3)
    for k in (2, 3):
        shifted.D[..., k] -= np.median(shifted.evaluate(1.3, clamp=False)[..., k])
    raw = shifted.evaluate(1.3, clamp=False)
    assert (raw[..., 2] < 0).mean() > 0.2 and (raw[..., 3] < 0).mean() > 0.2
    scene = _flat_scene(mi_, shifted, wi)
    scene.shapes()[0].bsdf().set_time(1.3)
    image = np.array(mi_.render(scene))
    p = shifted.evaluate(1.3)
    wo = np.broadcast_to([0.0, 0.0, 1.0], (ROWS, COLS, 3))
    exact = rho_normalized(p[..., :3], p[..., 3], p[..., 4], np.broadcast_to(wi, wo.shape),
                           wo) / np.pi * wi[2]
    assert (image >= 0).all()
    np.testing.assert_allclose(image, exact, rtol=1e-5, atol=1e-6)
    assert model_key(shifted) != model_key(model)


def test_meshes_that_share_a_material_become_one_shape_with_their_times():
    """A PointInstancer's copies join into one Mitsuba mesh per material and kind of
    vertex data; a copy without time primvars gets their defaults there."""
    from pipeline.render.mitsuba_scene import merged_meshes
    from pipeline.render.usd_scene import Mesh

    def mesh(path, material, *, offset=None, normals=True):
        corners = np.arange(9, dtype=np.float32).reshape(3, 3) + len(path)
        return Mesh(path, corners, corners if normals else None,
                    np.zeros((3, 2), np.float32), material,
                    time_offset=None if offset is None else np.full(3, offset, np.float32))

    meshes = [mesh("/a", "/M", offset=0.3), mesh("/b", "/M"), mesh("/c", "/N"),
              mesh("/d", "/M", normals=False), mesh("/e", "/M", offset=-0.2)]
    merged = merged_meshes(meshes)
    assert [m.material for m in merged] == ["/M", "/N", "/M"]
    joined = merged[0]
    np.testing.assert_array_equal(joined.positions, np.concatenate(
        [meshes[k].positions for k in (0, 1, 4)]))
    np.testing.assert_allclose(joined.time_offset, [0.3] * 3 + [0.0] * 3 + [-0.2] * 3)
    assert joined.time_scale is None  # none of them authors it: the BSDF's default
    assert merged[1] is meshes[2] and merged[2] is meshes[3]
