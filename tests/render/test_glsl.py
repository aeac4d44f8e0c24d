"""Headless GLSL renders with MaterialX's GlslRenderer under Xvfb (Mesa llvmpipe)."""

import numpy as np
import pytest

from pipeline.core.errors import StafError
from pipeline.core.exr import write_exr
from pipeline.core.shading import materialx as mtx
from pipeline.core.synthetic import make_truth

ROWS, COLS = 12, 16  # non-square: a transpose cannot pass


@pytest.fixture(scope="module")
def renderer():
    from pipeline.render.glsl import GlslRender, virtual_display

    try:
        display = virtual_display()
        display.__enter__()
    except StafError as exc:
        pytest.skip(f"no X server can be started here: {exc}")
    render = GlslRender(ROWS, COLS, oversample=5)
    yield render
    render.close()
    display.__exit__(None, None, None)


def image_material(path):
    import MaterialX as mx

    doc = mx.createDocument()
    doc.importLibrary(mtx.standard_libraries())
    img = doc.addNode("image", "img", "float")
    img.setInputValue("file", str(path), "filename")
    img.setInputValue("uaddressmode", "clamp")
    img.setInputValue("vaddressmode", "clamp")
    color = doc.addNode("convert", "color", "color3")
    color.addInput("in", "float").setConnectedNode(img)
    shader = doc.addNode("surface_unlit", "unlit", "surfaceshader")
    shader.addInput("emission_color", "color3").setConnectedNode(color)
    return doc, doc.addMaterialNode("M", shader)


def test_unlit_render_reads_an_asymmetric_exr_the_right_way_round(renderer, tmp_path):
    """Row r, column c of the EXR (top row first) comes back at [r, c]: no flip, no
    transpose, no blur (a single bright texel stays a single texel)."""
    rows, cols = np.mgrid[0:ROWS, 0:COLS]
    ramp = (rows * 100 + cols).astype(np.float32)
    ramp[3, 5] = 5000.0
    write_exr(tmp_path / "ramp.exr", {"Y": ramp})
    _doc, material = image_material(tmp_path / "ramp.exr")  # _doc: keeps it alive
    out = renderer.unlit(material)[..., 0]
    # A texel centre lands within ~1e-6 texel in float32, so a neighbour leaks in by
    # about that fraction of the jump to it.
    np.testing.assert_allclose(out, ramp, atol=2e-6 * np.abs(ramp).max())
    np.testing.assert_array_equal(out, renderer.unlit(material)[..., 0])  # repeatable


@pytest.fixture(scope="module")
def model_and_textures(tmp_path_factory):
    model = make_truth("rusting", (ROWS, COLS), seed=3)
    # Rust reddens then darkens: some phi is not monotonic (the case the paper's
    # smooth-monotonic assumption breaks).
    assert any((np.diff(p.samples) > 0).any() and (np.diff(p.samples) < 0).any()
               for p in model.phi)
    return model, mtx.bake_textures(model, tmp_path_factory.mktemp("textures"))


GROUPS = {"Kd": [0, 1, 2], "Ks": [3], "sigma": [4]}


@pytest.mark.parametrize("t", [-0.3, 0.0, 0.45, 1.0, 1.6])
def test_unlit_staf_nodes_match_staf_eval_within_1e3(renderer, model_and_textures, t):
    """Must show: the ND_staf_* nodes rendered by GLSL against StafModel.evaluate (what
    `staf eval` writes) at every texel, inside and outside [0, 1] (clamped to J)."""
    model, textures = model_and_textures
    reference = model.evaluate(t)
    for group, ks in GROUPS.items():
        _doc, material = mtx.material_document(textures, time=t, unlit=group)
        got = renderer.unlit(material)[..., :len(ks)]
        err = np.abs(got - reference[..., ks]).max()
        assert err <= 1e-3, (group, t, err)


@pytest.mark.parametrize("t", [0.0, 0.5, 1.2])
def test_several_curve_sets_render_each_texel_with_its_own_curve(renderer, tmp_path, t):
    """Issue 8: a two-process model; the ifequal chain on the label texture picks each
    texel's curve set (the bump inside, the step around it)."""
    from pipeline.core.synthetic import step_and_bump_truth

    model = step_and_bump_truth((ROWS, COLS))
    textures = mtx.bake_textures(model, tmp_path)
    reference = model.evaluate(t)
    for group, ks in GROUPS.items():
        _doc, material = mtx.material_document(textures, time=t, unlit=group)
        got = renderer.unlit(material)[..., :len(ks)]
        assert np.abs(got - reference[..., ks]).max() <= 1e-3, (group, t)
    one = step_and_bump_truth((ROWS, COLS))
    one = type(one)(one.A, one.D, one.R, one.O, one.phi, one.time)  # the step everywhere
    assert np.abs(one.evaluate(0.5) - reference).max() > 0.1  # the label matters


def test_flattened_network_renders_identically(renderer, model_and_textures):
    _, textures = model_and_textures
    for group in GROUPS:
        doc, material = mtx.material_document(textures, time=0.7, unlit=group)
        flat = mtx.flatten(doc)
        custom = renderer.unlit(material)
        flattened = renderer.unlit(flat.getNode(material.getName()))
        np.testing.assert_allclose(flattened, custom, rtol=0, atol=1e-6)


@pytest.fixture(scope="module")
def lit_results(renderer):
    """Lit GLSL renders of ND_staf_surface_surfaceshader against the exact BRDF, per pixel.

    A 48x48 perspective view of the flat unit patch from its mirror direction (so the
    pixels span the specular lobe: half angles 0 to ~15 degrees) under one directional
    light at each incidence; Kd 0.5, Ks 1. Returns {(incidence, sigma): mean rel err}.
    """
    import MaterialX as mx

    from pipeline.core.brdf import rho_normalized
    from pipeline.render.glsl import LitRender

    lib = mtx.staf_library()
    out = {}
    for incidence in (0, 30, 60):
        ti = np.radians(incidence)
        wi = np.array([np.sin(ti), 0.0, np.cos(ti)])
        eye = np.array([0.5, 0.5, 0.0]) + 1.5 * np.array([-np.sin(ti), 0.0, np.cos(ti)])
        lit = LitRender(48, eye, -wi)
        points = lit.positions()
        on = np.isfinite(points).all(-1)
        wo = eye - points
        wo /= np.linalg.norm(wo, axis=-1, keepdims=True)
        for sigma in (0.05, 0.1, 0.2):
            doc = mx.createDocument()
            doc.importLibrary(lib)
            shader = doc.addNode("staf_surface", "s", "surfaceshader")
            shader.setInputValue("Kd", mx.Color3(0.5, 0.5, 0.5))
            shader.setInputValue("Ks", 1.0)
            shader.setInputValue("sigma", sigma)
            image = lit.render(doc.addMaterialNode("S", shader))[..., 0]
            # Radiance of a unit directional light: f = rho_n / pi, times cos(theta_i).
            exact = rho_normalized(np.full(3, 0.5), 1.0, sigma, np.broadcast_to(wi, wo.shape),
                                   wo)[..., 0] / np.pi * np.cos(ti)
            out[incidence, sigma] = float(np.mean(np.abs(image[on] / exact[on] - 1)))
            assert on.sum() > 500
        lit.close()
    return out


def test_lit_surface_matches_the_exact_brdf_within_5_percent(lit_results):
    """Must show: mean relative error under 5% for sigma <= 0.2 at incidence <= 60 deg."""
    for (incidence, sigma), err in sorted(lit_results.items()):
        print(f"incidence {incidence:2d} deg, sigma {sigma:.2f}: mean relative error {err:.2%}")
        assert err < 0.05, (incidence, sigma, err)


def test_lit_surface_without_a_lobe_is_lambertian(renderer):
    import MaterialX as mx

    from pipeline.render.glsl import LitRender

    lit = LitRender(24, (0.5, 0.5, 1.5), (0.0, 0.0, -1.0))
    doc = mx.createDocument()
    doc.importLibrary(mtx.staf_library())
    shader = doc.addNode("staf_surface", "s", "surfaceshader")
    shader.setInputValue("Kd", mx.Color3(0.2, 0.5, 0.8))
    shader.setInputValue("Ks", 0.0)
    image = lit.render(doc.addMaterialNode("S", shader))
    on = np.isfinite(lit.positions()).all(-1)
    expected = np.broadcast_to(np.array([0.2, 0.5, 0.8]) / np.pi, image[on].shape)
    np.testing.assert_allclose(image[on], expected, rtol=1e-4)  # normal incidence: cos 1
    lit.close()
