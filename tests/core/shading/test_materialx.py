"""The MaterialX library: validation, documentation, flattening, code generation."""

import shutil
import subprocess

import numpy as np
import pytest

from pipeline.core.exr import read_exr
from pipeline.core.shading import materialx as mtx
from pipeline.core.shading.library import GENERATED
from pipeline.core.shading.paths import DEFS_FILE, NG_FILE
from pipeline.core.synthetic import make_truth

NODEDEFS = ("ND_staf_float", "ND_staf_color3", "ND_staf_image_float", "ND_staf_image_color3",
            "ND_staf_label_float", "ND_staf_bsdf", "ND_staf_surface_surfaceshader")
# The nodes with a GLSL source implementation beside their stdlib nodegraph.
SOURCE = NODEDEFS[:-1]


@pytest.fixture(scope="module")
def textures(tmp_path_factory):
    model = make_truth("rusting", (6, 9), seed=2)  # non-square, non-monotonic phi
    return model, mtx.bake_textures(model, tmp_path_factory.mktemp("tex"))


def test_library_validates_and_documents_every_input():
    lib = mtx.staf_library()
    stdlib_only = mtx.staf_library(source_implementations=False)
    for name in NODEDEFS:
        nd = lib.getNodeDef(name)
        assert nd is not None and nd.getImplementation() is not None, name
        # Every node has a stdlib nodegraph (other targets, flattening); the GLSL target
        # gets source where the library has it.
        assert stdlib_only.getNodeDef(name).getImplementation().isA(mx_nodegraph()), name
        glsl = nd.getImplementation("genglsl")
        assert glsl.isA(mx_nodegraph()) != (name in SOURCE), name
        assert nd.getAttribute("doc"), name
        for inp in nd.getInputs():
            assert inp.getAttribute("doc"), f"{name}.{inp.getName()} has no doc"
            assert inp.getAttribute("uiname"), f"{name}.{inp.getName()} has no uiname"
    for name in ("ND_staf_float", "ND_staf_image_float", "ND_staf_label_float"):
        assert lib.getNodeDef(name).getNodeGroup() == "texture2d"
    # No namespace attribute: OpenUSD prefixes node names whenever one exists (even
    # namespace=""), and Storm then finds no nodedef.
    for path in (DEFS_FILE, NG_FILE, DEFS_FILE.parent / "genglsl" / "staf_genglsl_impl.mtlx"):
        assert "namespace" not in path.read_text(), path
    # Time is a plain input, never MaterialX's <time> node (Storm does not drive it).
    assert "<time " not in NG_FILE.read_text() and "<time " not in DEFS_FILE.read_text()


def mx_nodegraph():
    import MaterialX as mx

    return mx.NodeGraph


def test_generated_library_files_are_what_the_generator_writes():
    for path, text in GENERATED.items():
        assert path.read_text() == text(), \
            f"{path} is stale: run python -m pipeline.core.shading.library"


def test_baked_textures_keep_orientation_and_phi_samples(textures):
    model, tex = textures
    kd_a = read_exr(tex["Kd"]["A"])
    np.testing.assert_array_equal(kd_a["G"], model.A[..., 1])
    assert kd_a["G"].shape == (6, 9)
    phi = read_exr(tex["Ks"]["phi"])["Y"]
    np.testing.assert_array_equal(phi[0], np.asarray(model.phi[3].samples, np.float32))
    assert tex["Kd"]["j_min"][0] == pytest.approx(model.phi[0].domain[0])


def test_material_validates_and_flattens_to_stdlib_only(textures):
    _, tex = textures
    doc, _ = mtx.material_document(tex, time=1.3)
    categories = {n.getCategory() for n in doc.getNodes()}
    assert {"staf_image", "staf_surface"} <= categories
    flat = mtx.flatten(doc)
    categories = {n.getCategory() for n in flat.getNodes()}
    assert not any(c.startswith("staf") for c in categories)
    assert {"image", "clamp", "generalized_schlick_bsdf", "oren_nayar_diffuse_bsdf"} <= categories
    # The flattened document needs no STAF library: it validates against stdlib alone.
    import MaterialX as mx

    alone = mx.createDocument()
    alone.copyContentFrom(flat)
    alone.importLibrary(mtx.standard_libraries())
    assert alone.validate()[0]


def test_every_staf_node_reads_the_time_the_geometrys_primvars_move(textures):
    """t' = staf_timeScale t + staf_timeOffset (defaults 1 and 0), in the library network
    and in its flattened copy; names without ':' so that they make GLSL identifiers."""
    _, tex = textures
    doc, _ = mtx.material_document(tex, time=0.7)
    for document in (doc, mtx.flatten(doc)):
        props = {n.getInputValue("geomprop"): n.getInputValue("default")
                 for n in document.getNodes() if n.getCategory() == "geompropvalue"}
        assert props == {mtx.TIME_SCALE_PRIMVAR: 1.0, mtx.TIME_OFFSET_PRIMVAR: 0.0}
        assert all(":" not in name for name in props)
        scaled = document.getNode("scaled_time")
        assert scaled.getInputValue("in1") == pytest.approx(0.7)
        assert scaled.getInput("in2").getConnectedNode().getInputValue("geomprop") == \
            mtx.TIME_SCALE_PRIMVAR
    stafs = [n for n in doc.getNodes() if n.getCategory() == "staf_image"]
    assert len(stafs) == 3
    assert {n.getInput("time").getConnectedNode().getName() for n in stafs} == \
        {"effective_global_time"}
    source = "\n".join(mtx.generate(doc.getNode("STAF"), "genglsl").values())
    assert f"i_geomprop_{mtx.TIME_SCALE_PRIMVAR}" in source


@pytest.mark.parametrize("target", mtx.TARGETS)
def test_code_generates_for_every_target(textures, target):
    _, tex = textures
    doc, material = mtx.material_document(tex, time=0.4)
    flat = mtx.flatten(doc)
    for m in (material, flat.getNode(material.getName())):
        stages = mtx.generate(m, target)
        assert stages and all(len(src) > 1000 for src in stages.values())
        # The time input reaches the shader as a uniform, not the <time> node.
        joined = "\n".join(stages.values())
        assert "time" in joined


def test_generated_glsl_compiles(textures, tmp_path):
    assert shutil.which("glslangValidator"), ("glslangValidator is not installed (Debian "
                                              "glslang-tools; make's set-up installs it as root)")
    _, tex = textures
    doc, material = mtx.material_document(tex, time=0.4)
    flat = mtx.flatten(doc)  # keep it alive: MaterialX elements hold their document weakly
    for m in (material, flat.getNode(material.getName())):
        for stage, src in mtx.generate(m, "genglsl").items():
            path = tmp_path / f"{stage}.{'vert' if stage == 'vertex' else 'frag'}"
            path.write_text(src)
            done = subprocess.run(["glslangValidator", str(path)], capture_output=True,
                                  text=True)
            assert done.returncode == 0, done.stdout[-2000:]


def test_unlit_documents_and_bad_groups(textures):
    _, tex = textures
    for group in ("Kd", "Ks", "sigma"):
        doc, _ = mtx.material_document(tex, time=-0.5, unlit=group)
        categories = {n.getCategory() for n in doc.getNodes()}
        assert categories >= {"staf_image", "surface_unlit"}
        # Drawn in texture space, with no geometry to carry primvars: the global time.
        assert "geompropvalue" not in categories
        assert doc.getNode("global_time").getInputValue("value") == pytest.approx(-0.5)
        assert len([n for n in doc.getNodes() if n.getCategory() == "staf_image"]) == 1
    with pytest.raises(Exception, match="unknown parameter group"):
        mtx.material_document(tex, unlit="Kx")
