"""Headless GLSL renders with MaterialX's GlslRenderer under Xvfb (Mesa llvmpipe)."""

import numpy as np
import pytest

from pipeline.core.exr import write_exr
from pipeline.core.shading import materialx as mtx
from pipeline.core.synthetic import make_truth

ROWS, COLS = 12, 16  # non-square: a transpose cannot pass


@pytest.fixture(scope="module")
def renderer():
    from pipeline.render.glsl import GlslRender, virtual_display

    display = virtual_display()  # no X server is a failure here, not a skip
    display.__enter__()
    render = GlslRender(ROWS, COLS, oversample=5)
    yield render
    render.close()
    display.__exit__(None, None, None)


def map_material(folder, image):
    """An unlit material showing ``image`` through an ND_staf_image_float node (D = image,
    A = 0): the factor-map read published materials use, under ordinary sampling."""
    import MaterialX as mx

    zeros = np.zeros_like(image)
    files = {"A": zeros, "D": image, "R": zeros + 1.0, "O": zeros}
    doc = mx.createDocument()
    doc.importLibrary(mtx.staf_library())
    node = doc.addNode("staf_image", "maps", "float")
    for factor, data in files.items():
        write_exr(folder / f"{factor}.exr", {"Y": data.astype(np.float32)})
        node.setInputValue(factor, str(folder / f"{factor}.exr"), "filename")
    write_exr(folder / "phi.exr", {"Y": np.ones((1, 2), np.float32)})
    node.setInputValue("phi", str(folder / "phi.exr"), "filename")
    node.setInputValue("phi_samples", 2, "integer")
    color = doc.addNode("convert", "color", "color3")
    color.addInput("in", "float").setConnectedNode(node)
    shader = doc.addNode("surface_unlit", "unlit", "surfaceshader")
    shader.addInput("emission_color", "color3").setConnectedNode(color)
    return doc, doc.addMaterialNode("M", shader)


def test_unlit_render_reads_an_asymmetric_exr_the_right_way_round(renderer, tmp_path):
    """Row r, column c of the EXR (top row first) comes back at [r, c]: no flip, no
    transpose, no blur (a single bright texel stays a single texel), with the driver's
    ordinary mip-mapped anisotropic sampling."""
    rows, cols = np.mgrid[0:ROWS, 0:COLS]
    ramp = (rows * 100 + cols).astype(np.float32)
    ramp[3, 5] = 5000.0
    _doc, material = map_material(tmp_path, ramp)  # _doc: keeps it alive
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


@pytest.mark.parametrize("t", [-0.5, 0.3, 0.7, 1.4])
def test_flattened_network_renders_like_the_library_where_filtering_cannot_matter(renderer,
                                                                                   tmp_path, t):
    """The stdlib-only fallback (flatten) reads its maps and curve through ordinary image
    nodes, which the driver filters: llvmpipe's anisotropic filter mixes about 11% of each
    neighbouring texel into a lookup even at a texel centre. On constant factor maps only
    the curve lookup is left to that, so the fallback equals the library's GLSL at every
    time (curve clamping outside J included) within 12% of a step between neighbouring
    curve samples, times the amplitude."""
    from pipeline.core.synthetic import static_sample

    truth = make_truth("rusting", (ROWS, COLS), seed=3)
    flat_maps = static_sample(np.zeros((ROWS, COLS, 5)))
    model = type(truth)(flat_maps.A + truth.A.mean((0, 1)), flat_maps.D + truth.D.mean((0, 1)),
                        flat_maps.R + truth.R.mean((0, 1)), flat_maps.O + truth.O.mean((0, 1)),
                        truth.phi, truth.time)
    textures = mtx.bake_textures(model, tmp_path)
    reference = model.evaluate(t)
    for group, ks in GROUPS.items():
        doc, material = mtx.material_document(textures, time=t, unlit=group)
        flat = mtx.flatten(doc)
        custom = renderer.unlit(material)[..., :len(ks)]
        flattened = renderer.unlit(flat.getNode(material.getName()))[..., :len(ks)]
        np.testing.assert_allclose(custom, reference[..., ks], rtol=0, atol=1e-5)
        steps = max(np.abs(np.diff(model.phi[k].samples)).max() * abs(model.A[0, 0, k])
                    for k in ks)
        np.testing.assert_allclose(flattened, custom, rtol=0, atol=0.12 * steps + 1e-5)


@pytest.fixture(scope="module")
def lit_results(renderer):
    """Lit GLSL renders of ND_staf_surface_surfaceshader against the exact BRDF, per pixel.

    A 48x48 perspective view of the flat unit patch from its mirror direction (so the
    pixels span the specular lobe: half angles 0 to ~15 degrees) under one directional
    light at each incidence; Kd 0.5, Ks 1. Returns {(incidence, sigma): (mean rel err of
    the library's GLSL, of the flattened stdlib fallback against the portable lobe it is
    (ggx.portable_rho), of that lobe against the exact BRDF)}.
    """
    import MaterialX as mx

    from pipeline.core.brdf import rho_normalized
    from pipeline.core.shading.ggx import portable_rho
    from pipeline.render.glsl import LitRender

    lib = mtx.staf_library()
    out = {}
    for incidence in (0, 30, 60):
        lit = LitRender.mirror_view(48, incidence)
        wi, wo = lit.wi, lit.view_directions()
        on = np.isfinite(wo).all(-1)
        for sigma in (0.05, 0.1, 0.2):
            doc = mx.createDocument()
            doc.importLibrary(lib)
            shader = doc.addNode("staf_surface", "s", "surfaceshader")
            shader.setInputValue("Kd", mx.Color3(0.5, 0.5, 0.5))
            shader.setInputValue("Ks", 1.0)
            shader.setInputValue("sigma", sigma)
            material = doc.addMaterialNode("S", shader)
            image = lit.render(material)[..., 0]
            flat = mtx.flatten(doc)
            ggx = lit.render(flat.getNode(material.getName()))[..., 0]
            # Radiance of a unit directional light: f = rho_n / pi, times cos(theta_i).
            exact = rho_normalized(np.full(3, 0.5), 1.0, sigma, np.broadcast_to(wi, wo.shape),
                                   wo)[..., 0] / np.pi * wi[2]
            lobe = portable_rho(np.full(3, 0.5), 1.0, sigma, np.broadcast_to(wi, wo.shape),
                                wo)[..., 0] / np.pi * wi[2]
            out[incidence, sigma] = (float(np.mean(np.abs(image[on] / exact[on] - 1))),
                                     float(np.mean(np.abs(ggx[on] / lobe[on] - 1))),
                                     float(np.mean(np.abs(lobe[on] / exact[on] - 1))))
            assert on.sum() > 500
        lit.close()
    return out


def test_lit_surface_evaluates_the_exact_brdf(lit_results):
    """The library's GLSL evaluates the paper's Gaussian lobe itself: float32 rounding
    only. The stdlib fallback (NG_staf_bsdf, flattened) is the portable lobe, to float32
    rounding; that lobe is within its floor of the exact one (printed: 1-6% here, near
    the mirror direction)."""
    for (incidence, sigma), (err, fallback, lobe) in sorted(lit_results.items()):
        print(f"incidence {incidence:2d} deg, sigma {sigma:.2f}: mean relative error "
              f"{err:.2e} (stdlib fallback against its lobe {fallback:.2e}, the lobe "
              f"against the exact {lobe:.2%})")
        assert err < 1e-4, (incidence, sigma, err)
        assert fallback < 5e-4, (incidence, sigma, fallback)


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


def test_lit_surface_clamps_parameters_below_the_physical_range(renderer):
    """Issue 16: the surface node evaluates Kd, Ks >= 0 and sigma >= 1e-4 whatever its
    inputs (an extrapolated model's): Kd.R -0.2, Ks -1 and sigma -0.1 render as
    Kd.R 0 with no lobe, the Lambertian of (0, 0.5, 0.8), and no negative pixel."""
    import MaterialX as mx

    from pipeline.render.glsl import LitRender

    lit = LitRender(24, (0.5, 0.5, 1.5), (0.0, 0.0, -1.0))
    doc = mx.createDocument()
    doc.importLibrary(mtx.staf_library())
    shader = doc.addNode("staf_surface", "s", "surfaceshader")
    shader.setInputValue("Kd", mx.Color3(-0.2, 0.5, 0.8))
    shader.setInputValue("Ks", -1.0)
    shader.setInputValue("sigma", -0.1)
    image = lit.render(doc.addMaterialNode("S", shader))
    on = np.isfinite(lit.positions()).all(-1)
    expected = np.broadcast_to(np.array([0.0, 0.5, 0.8]) / np.pi, image[on].shape)
    np.testing.assert_allclose(image[on], expected, rtol=1e-4, atol=1e-6)
    assert (image[on] >= 0).all()
    lit.close()


@pytest.mark.parametrize("t", [-0.4, 0.35, 1.3])
def test_staf_value_nodes_of_earlier_assets_read_the_curve_exactly(renderer, model_and_textures,
                                                                   t):
    """ND_staf_float / ND_staf_color3 (factor values as inputs: the networks published
    before ND_staf_image) keep their interface, and their GLSL reads the curve at level 0:
    with factor values given, the result is A phi(R t - O) + D to float32 rounding."""
    import MaterialX as mx

    model, textures = model_and_textures
    factors = {"A": 1.7, "D": -0.2, "R": 1.3, "O": 0.25}
    for group, ks, typ in (("Kd", [0, 1, 2], "color3"), ("sigma", [4], "float")):
        doc = mx.createDocument()
        doc.importLibrary(mtx.staf_library())
        node = doc.addNode("staf", "value", typ)
        vector = typ == "color3"
        for name, v in factors.items():
            kind = ("color3" if name in "AD" else "vector3") if vector else "float"
            value = {"color3": mx.Color3(v, v, v), "vector3": mx.Vector3(v, v, v)}.get(kind, v)
            node.setInputValue(name, value, kind)
        curve = textures[group]
        node.setInputValue("phi", curve["phi"], "filename")
        node.setInputValue("phi_samples", curve["samples"], "integer")
        lo, hi = curve["j_min"], curve["j_max"]
        node.setInputValue("j_min", mx.Vector3(*lo) if vector else lo[0])
        node.setInputValue("j_max", mx.Vector3(*hi) if vector else hi[0])
        node.setInputValue("time", t)
        value = node
        if not vector:
            value = doc.addNode("convert", "c", "color3")
            value.addInput("in", "float").setConnectedNode(node)
        shader = doc.addNode("surface_unlit", "u", "surfaceshader")
        shader.addInput("emission_color", "color3").setConnectedNode(value)
        got = renderer.unlit(doc.addMaterialNode("M", shader))[..., :len(ks)]
        tp = factors["R"] * t - factors["O"]
        expected = [factors["A"] * model.phi_values(k, np.array(tp)) + factors["D"] for k in ks]
        np.testing.assert_allclose(got, np.broadcast_to(np.ravel(expected), got.shape),
                                   rtol=0, atol=1e-5)


def _addressed_bilinear(image, st, mode):
    """Reference: bilinear interpolation of a top-row-first image at texture coordinates
    ``st`` ((0, 0) bottom-left) under a MaterialX address mode, both axes."""
    rows, cols = image.shape
    if mode == "constant":
        outside = ((st < 0) | (st > 1)).any(-1)

    def index(i, n):
        if mode == "periodic":
            return np.mod(i, n)
        if mode == "mirror":
            m = np.mod(i, 2 * n)
            return np.where(m < n, m, 2 * n - 1 - m)
        return np.clip(i, 0, n - 1)

    x = st[..., 0] * cols - 0.5
    y = (1.0 - st[..., 1]) * rows - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    value = 0.0
    for dx, wx in ((0, 1 - fx), (1, fx)):
        for dy, wy in ((0, 1 - fy), (1, fy)):
            value = value + wx * wy * image[index(y0 + dy, rows), index(x0 + dx, cols)]
    return np.where(outside, 0.0, value) if mode == "constant" else value


@pytest.mark.parametrize("mode", ["constant", "clamp", "periodic", "mirror"])
def test_factor_maps_follow_their_address_mode_outside_the_unit_square(renderer, tmp_path,
                                                                        mode):
    """staf_image with texcoord = 3 uv - 1 reads its maps over [-1, 2]^2: each address mode
    as MaterialX defines it, done in the shader (whatever the sampler's wrap)."""
    import MaterialX as mx

    rows, cols = np.mgrid[0:ROWS, 0:COLS]
    ramp = (rows * 7.0 + cols * 0.5 + (rows * cols) % 5).astype(np.float32)
    doc, material = map_material(tmp_path, ramp)
    node = doc.getNode("maps")
    for axis in ("uaddressmode", "vaddressmode"):
        node.setInputValue(axis, mode, "string")
    uv = doc.addNode("texcoord", "uv", "vector2")
    scaled = doc.addNode("multiply", "scaled", "vector2")
    scaled.addInput("in1", "vector2").setConnectedNode(uv)
    scaled.setInputValue("in2", mx.Vector2(3.0, 3.0))
    shifted = doc.addNode("subtract", "shifted", "vector2")
    shifted.addInput("in1", "vector2").setConnectedNode(scaled)
    shifted.setInputValue("in2", mx.Vector2(1.0, 1.0))
    node.addInput("texcoord", "vector2").setConnectedNode(shifted)
    got = renderer.unlit(material)[..., 0]
    u = (np.arange(COLS) + 0.5) / COLS
    v = 1.0 - (np.arange(ROWS) + 0.5) / ROWS
    st = np.stack(np.meshgrid(3 * u - 1, 3 * v - 1), -1)
    expected = _addressed_bilinear(ramp.astype(np.float64), st, mode)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-3)
