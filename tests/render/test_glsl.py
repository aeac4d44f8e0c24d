"""Headless GLSL renders with MaterialX's GlslRenderer under Xvfb (Mesa llvmpipe)."""

import numpy as np
import pytest

from pipeline.core.errors import StafError
from pipeline.core.exr import write_exr
from pipeline.render import materialx as mtx

ROWS, COLS = 6, 8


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
    transpose. A linear ramp so that the renderer's texture filtering cannot blur it
    (interior texels; the outer ring is excluded: see the module's docstring)."""
    rows, cols = np.mgrid[0:ROWS, 0:COLS]
    ramp = (rows * 10 + cols).astype(np.float32)
    write_exr(tmp_path / "ramp.exr", {"Y": ramp})
    _doc, material = image_material(tmp_path / "ramp.exr")  # _doc: keeps it alive
    out = renderer.unlit(material)[..., 0]
    inner = (slice(1, -1), slice(1, -1))
    np.testing.assert_allclose(out[inner], ramp[inner], atol=1e-3)
    assert np.abs(out[::-1][inner] - ramp[inner]).max() > 5  # a flip would show
    np.testing.assert_allclose(out, renderer.unlit(material)[..., 0])  # repeatable
