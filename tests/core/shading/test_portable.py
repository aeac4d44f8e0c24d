"""The portable network: standard-library nodes only, and what it evaluates.

Its curves are rendered by MaterialX's own GLSL renderer in texture space and checked
against the model (``StafModel.evaluate``); its lobe is rendered lit and checked
against :func:`pipeline.core.shading.ggx.portable_rho`, the numpy mirror the floor and
the fit are computed with.
"""

import numpy as np
import pytest

from pipeline.core.params import PARAMETER_GROUPS as GROUPS
from pipeline.core.shading import ggx
from pipeline.core.shading import materialx as mtx
from pipeline.core.shading.portable import CURVE_TOLERANCE, curve_breakpoints, portable_document
from pipeline.core.synthetic import make_truth

ROWS, COLS = 6, 9


def _constant_maps(model):
    """``model`` with every factor map its mean: on constant maps no texture filter can
    mix texels, so what is left to check is the network's own arithmetic."""
    shape = model.A.shape
    maps = [np.broadcast_to(getattr(model, f).mean((0, 1)), shape).copy() for f in "ADRO"]
    return type(model)(*maps, model.phi, model.time)


@pytest.fixture(scope="module")
def rusting(tmp_path_factory):
    model = make_truth("rusting", (ROWS, COLS), seed=2).texture_gauge()
    return model, mtx.bake_textures(model, tmp_path_factory.mktemp("tex"))


def test_the_network_needs_the_standard_libraries_only(rusting):
    model, textures = rusting
    doc, _material, report = portable_document(model, textures, time=0.4)
    stdlib = mtx.standard_libraries()
    nodes = [n for n in doc.getNodes() if n.getCategory() != "surfacematerial"]
    assert len(nodes) > 50
    for node in nodes:
        nodedef = node.getNodeDef()
        assert nodedef is not None and stdlib.getNodeDef(nodedef.getName()), node.getName()
        assert not node.getCategory().startswith("staf")
    # Nothing samples a texture at a coordinate computed from data: every image node reads
    # the geometry's own texture coordinate.
    images = [n for n in nodes if n.getCategory() == "image"]
    assert len(images) == 12 and all(n.getInput("texcoord") is None for n in images)
    # One curve per parameter, each within the tolerance of its range.
    assert {(r["group"], r["channel"]) for r in report} == {
        (g, c) for g, ks in GROUPS.items() for c in range(len(ks))}
    assert all(r["relative_error"] <= CURVE_TOLERANCE for r in report)


def test_paths_through_the_network_stay_few(rusting):
    """hdMtlx walks a network once per path from its terminal (see portable.py): every
    parameter's value is read a handful of times, not once per node downstream."""
    model, textures = rusting
    doc, _material, _ = portable_document(model, textures)
    paths = {}
    order = []

    def visit(node, seen=set()):  # noqa: B006 - one traversal
        if node.getName() in seen:
            return
        seen.add(node.getName())
        for inp in node.getInputs():
            if inp.getConnectedNode() is not None:
                visit(inp.getConnectedNode())
        order.append(node)

    visit(doc.getNode("surface"))
    paths["surface"] = 1
    for node in reversed(order):
        for inp in node.getInputs():
            upstream = inp.getConnectedNode()
            if upstream is not None:
                paths[upstream.getName()] = paths.get(upstream.getName(), 0) + \
                    paths[node.getName()]
    for value in ("Kd_value", "Ks_value", "sigma_value"):
        assert paths[value] <= 8, (value, paths[value])
    assert sum(paths.values()) < 6000


@pytest.fixture(scope="module")
def renderer():
    from pipeline.render.glsl import GlslRender, virtual_display

    with virtual_display():
        r = GlslRender(ROWS, COLS)
        yield r
        r.close()


@pytest.mark.parametrize("t", [-0.4, 0.0, 0.35, 0.8, 1.0, 1.6])
def test_curves_evaluate_the_model_within_their_tolerance(renderer, tmp_path, t):
    """phi from math nodes at every time, J's clamping outside [0, 1] included: the model
    to the breakpoints' tolerance (of each curve's range, times its amplitude)."""
    truth = make_truth("rusting", (ROWS, COLS), seed=2).texture_gauge()
    model = _constant_maps(truth)
    textures = mtx.bake_textures(model, tmp_path)
    reference = model.evaluate(t, clamp=False)
    for group, ks in GROUPS.items():
        _doc, material, _report = portable_document(model, textures, time=t, unlit=group)
        got = renderer.unlit(material)[..., :len(ks)]
        for c, k in enumerate(ks):
            knots = curve_breakpoints(model.phi[k])
            bound = knots["error"] * abs(model.A[0, 0, k]) + 1e-5
            assert np.abs(got[..., c] - reference[..., k]).max() <= bound, (group, c, t)


def test_two_curve_sets_are_masked_by_their_labels(renderer, tmp_path):
    from pipeline.core.synthetic import step_and_bump_truth

    model = step_and_bump_truth((ROWS, COLS))
    maps = _constant_maps(model)
    model = type(model)(maps.A, maps.D, maps.R, maps.O, model.phi, model.time,
                        labels=model.labels, extra_phi=model.extra_phi)
    textures = mtx.bake_textures(model, tmp_path)
    for t in (0.2, 0.7):
        reference = model.evaluate(t, clamp=False)
        for group, ks in GROUPS.items():
            _doc, material, _ = portable_document(model, textures, time=t, unlit=group)
            got = renderer.unlit(material)[..., :len(ks)]
            span = max(np.ptp(c[k].samples) * abs(model.A[0, 0, k])
                       for c in model.curve_sets for k in ks)
            assert np.abs(got - reference[..., ks]).max() <= CURVE_TOLERANCE * span + 1e-5


def test_the_lit_network_is_the_lobe_the_fit_describes(renderer):
    """MaterialX's GLSL of the portable BRDF against ggx.portable_rho per pixel, over the
    lobe (a flat patch seen from the mirror direction): float32 rounding. The numpy mirror
    the floor and the fit use is what the network renders."""
    import MaterialX as mx

    from pipeline.core.shading.portable import _Builder, _surface
    from pipeline.render.glsl import LitRender

    library = mtx.standard_libraries()
    for incidence in (0, 45, 70):
        lit = LitRender.mirror_view(48, incidence)
        wi, wo = lit.wi, lit.view_directions()
        on = np.isfinite(wo).all(-1)
        for kd, ks, sigma in ((0.3, 1.0, 0.05), (0.3, 10.0, 0.2), (0.5, 0.2, 0.5),
                              (0.0, 3.0, 0.1)):
            doc = mx.createDocument()
            doc.importLibrary(library)
            b = _Builder(doc, library)
            shader = _surface(b, b.node("ND_constant_color3", "kd", value=kd),
                              b.node("ND_constant_float", "ks", value=ks),
                              b.node("ND_constant_float", "sigma", value=sigma))
            image = lit.render(doc.addMaterialNode("P", shader))[..., 0]
            rho = ggx.portable_rho(np.full(3, kd), ks, sigma, np.broadcast_to(wi, wo.shape),
                                   wo)[..., 0]
            expected = rho / np.pi * wi[2]
            rel = np.abs(image[on] / expected[on] - 1)
            assert rel.mean() < 5e-4 and rel.max() < 2e-3, (incidence, kd, ks, sigma,
                                                             rel.mean(), rel.max())
        lit.close()
