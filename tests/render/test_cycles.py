"""Blender's USD importer and Cycles (the bpy wheel): a renderer that has none of our files.

Blender converts UsdPreviewSurface only: what an artist who imports an asset or a shot
gets is the fallback the publish bakes. Cycles' OSL backend runs MaterialX's OSL of the
portable network. Both are compared with Mitsuba (the exact model) and with the lobe
the portable network is fitted to.
"""

import json
import subprocess
import sys

import numpy as np
import pytest

from pipeline.core.exr import read_exr_channels
from pipeline.core.synthetic import make_truth, static_sample
from pipeline.publish.asset import publish
from pipeline.render.shot import render

#: Run under bpy with the importer's default options: what each import brings.
_IMPORT = """
import json, sys, bpy
out = {}
for path in sys.argv[1:]:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=path)
    meshes = {o.name: [s.material.name for s in o.material_slots if s.material]
              for o in bpy.data.objects if o.type == "MESH"}
    materials = {}
    for m in bpy.data.materials:
        nodes = m.node_tree.nodes if m.node_tree else []
        principled = [n for n in nodes if n.bl_idname == "ShaderNodeBsdfPrincipled"]
        linked = {}
        for n in principled:
            for i in n.inputs:
                if i.is_linked:
                    linked[i.name] = i.links[0].from_node.bl_idname
        images = [n.image.filepath for n in nodes if n.bl_idname == "ShaderNodeTexImage"
                  and n.image]
        materials[m.name] = {"nodes": sorted({n.bl_idname for n in nodes}), "linked": linked,
                             "images": images}
    out[path] = {"meshes": meshes, "materials": materials}
print("JSON" + json.dumps(out))
"""


def _blender_import(*paths):
    from pipeline.render.cycles import worker_environment

    done = subprocess.run([sys.executable, "-c", _IMPORT, *map(str, paths)],
                          env=worker_environment(), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    line = next(ln for ln in done.stdout.splitlines() if ln.startswith("JSON"))
    return json.loads(line[4:])


@pytest.fixture(scope="module")
def rust(tmp_path_factory):
    root = tmp_path_factory.mktemp("cycles")
    make_truth("rusting", (12, 18), seed=3).write(root / "model")
    return publish(root / "model", "rust", root / "assets")


def _shot(path, layer, *, light_angle=0.53, normalize="true", codes=(0, 1)):
    """A shot as written by hand: the asset referenced, its material bound to a board, a
    perspective camera the board fills, a sun (UsdLux attributes verbatim); t = time code."""
    path.write_text(f"""#usda 1.0
(
    defaultPrim = "World"
    startTimeCode = {codes[0]}
    endTimeCode = {codes[-1]}
    metersPerUnit = 1
    upAxis = "Y"
)

def Xform "World"
{{
    def "Asset" (
        prepend references = @{layer}@
    )
    {{
        over "mtl"
        {{
            over "STAF"
            {{
                float inputs:staf:time.timeSamples = {{ {codes[0]}: 0, {codes[-1]}: 1 }}
            }}
        }}
    }}

    def Mesh "Board" (
        prepend apiSchemas = ["MaterialBindingAPI"]
    )
    {{
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
        point3f[] points = [(-1, -0.6667, 0), (1, -0.6667, 0), (1, 0.6667, 0), (-1, 0.6667, 0)]
        normal3f[] normals = [(0, 0, 1), (0, 0, 1), (0, 0, 1), (0, 0, 1)] (
            interpolation = "vertex"
        )
        texCoord2f[] primvars:st = [(0, 0), (1, 0), (1, 1), (0, 1)] (
            interpolation = "vertex"
        )
        uniform token subdivisionScheme = "none"
        rel material:binding = </World/Asset/mtl/STAF>
    }}

    def DistantLight "Sun"
    {{
        float inputs:angle = {light_angle}
        float inputs:intensity = 1
        bool inputs:normalize = {normalize}
        float3 xformOp:rotateXYZ = (-20, 25, 0)
        uniform token[] xformOpOrder = ["xformOp:rotateXYZ"]
    }}

    def Camera "Camera"
    {{
        float focalLength = 50
        float horizontalAperture = 24
        float verticalAperture = 16
        double3 xformOp:translate = (0, 0, 4)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }}
}}
""")
    return path


def test_blender_imports_the_card_and_its_preview_surface_but_a_shot_gets_no_card(rust,
                                                                                 tmp_path):
    """The version and the latest pointer imported alone show the sample on its card, with
    a Principled BSDF whose base colour is the baked diffuse texture; a shot that binds
    the material to its own board imports no card (a reference brings the default prim
    only)."""
    latest = rust.parent.parent / "rust.usda"
    shot = _shot(tmp_path / "shot.usda", rust)
    found = _blender_import(rust, latest, shot)
    for path in (rust, latest):
        meshes, materials = found[str(path)]["meshes"], found[str(path)]["materials"]
        assert list(meshes) == ["card"], (path, meshes)
        material = materials[meshes["card"][0]]
        assert "ShaderNodeBsdfPrincipled" in material["nodes"], material
        assert material["linked"]["Base Color"] == "ShaderNodeTexImage"
        assert {"Roughness", "Specular Tint"} <= set(material["linked"])
        # Blender reads the default file of a time-sampled path: the preview time's maps.
        assert any(p.endswith("preview_diffuse_t0.50.png") for p in material["images"])
    assert list(found[str(shot)]["meshes"]) == ["Board"]


def _uniform_asset(root, kd=(0.4, 0.3, 0.2), ks=0.2, sigma=0.3):
    p = np.zeros((4, 6, 5))
    p[..., :3], p[..., 3], p[..., 4] = kd, ks, sigma
    static_sample(p).write(root / "model")
    return publish(root / "model", "uniform", root / "assets")


def _frames(report, folder):
    return [read_exr_channels(folder / f["file"], tuple("RGB")).astype(np.float64)
            for f in report["frames"]]


def test_cycles_renders_a_hand_written_shot_through_blenders_import(tmp_path):
    """Imported with default options and rendered by Cycles: the fallback within 10% of
    Mitsuba's exact model at the preview time (measured 7.6%: Principled's specular
    layer, a dielectric of F0 0.04 tinted by the baked specular, takes its share of the
    base colour's energy), lit as UsdLux says (the importer's 4x sun is set right and
    reported)."""
    layer = _uniform_asset(tmp_path)
    shot = _shot(tmp_path / "shot.usda", layer)
    frames, reports = {}, {}
    for renderer in ("mitsuba", "cycles"):
        reports[renderer] = render(shot, tmp_path / renderer, [0.5, 1.0], renderer=renderer,
                                   spp=32, resolution=(72, 48))
        frames[renderer] = _frames(reports[renderer], tmp_path / renderer)
    report = reports["cycles"]
    assert report["network"].startswith("UsdPreviewSurface")
    nodes = report["imported"]["materials"]["STAF"]["nodes"]
    assert {"ShaderNodeBsdfPrincipled", "ShaderNodeTexImage"} <= set(nodes)
    assert any("strength 4 where UsdLux says 1" in w for w in report["warnings"])
    inner = (slice(3, -3), slice(3, -3))
    ratio = frames["cycles"][0][inner] / frames["mitsuba"][0][inner]
    assert abs(ratio.mean() - 1) < 0.10 and np.percentile(np.abs(ratio - 1), 95) < 0.15
    # Blender reads one file per path (the preview time's): the frames do not change.
    np.testing.assert_allclose(frames["cycles"][0].mean(), frames["cycles"][1].mean(),
                               rtol=0.02)


def test_cycles_osl_runs_the_portable_network(rust, tmp_path):
    """MaterialX's OSL of the portable network compiles in Cycles and renders the material
    as it changes with time: within 5% of the portable lobe's prediction per pixel on
    average (measured 2.6% on a uniform asset: Cycles' own closures), and on the rusting
    board at t = 0 and 1 the whole image within 12% (measured 2% and 9.5%: Cycles'
    microfacet closure parts from MaterialX's GLSL most where the lobe is wide and its
    Fresnel shaping strong, the rust at t = 1); the image changes by more than 10%."""
    from pipeline.core.usd_stage import open_stage
    from pipeline.render.crosscheck import predicted
    from pipeline.render.usd_scene import read_scene

    layer = _uniform_asset(tmp_path)
    shot = _shot(tmp_path / "uniform.usda", layer)
    report = render(shot, tmp_path / "osl", [0.5], renderer="cycles-osl", spp=32,
                    resolution=(72, 48))
    assert report["network"] == "portable, through OSL"
    [image] = _frames(report, tmp_path / "osl")
    _exact, lobe = predicted(read_scene(open_stage(shot), 0.5), (72, 48), 0.5)
    inner = (slice(3, -3), slice(3, -3))
    assert np.abs(image[inner] / lobe[inner] - 1).mean() < 0.05
    rusting = _shot(tmp_path / "rusting.usda", rust)
    report = render(rusting, tmp_path / "rust_osl", [0.0, 1.0], renderer="cycles-osl",
                    spp=16, resolution=(72, 48))
    means = []
    for code, image in zip((0.0, 1.0), _frames(report, tmp_path / "rust_osl"), strict=True):
        _exact, lobe = predicted(read_scene(open_stage(rusting), code), (72, 48), code)
        assert image[inner].mean() == pytest.approx(lobe[inner].mean(), rel=0.12), code
        means.append(image[inner].mean())
    assert abs(means[1] / means[0] - 1) > 0.1


def test_cycles_osl_refuses_materials_blender_cannot_tell_apart(rust, tmp_path):
    """Two references of the asset: two STAF materials Blender would name STAF and
    STAF.001; which OSL goes to which cannot be told, so the render stops in one line."""
    from pipeline.core.errors import StafError

    shot = _shot(tmp_path / "twice.usda", rust)
    text = shot.read_text().replace('''    def Mesh "Board" (''', f'''    def "Again" (
        prepend references = @{rust}@
    )
    {{
    }}

    def Mesh "Other" (
        prepend apiSchemas = ["MaterialBindingAPI"]
    )
    {{
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
        point3f[] points = [(-1, -1, -1), (1, -1, -1), (1, 1, -1), (-1, 1, -1)]
        texCoord2f[] primvars:st = [(0, 0), (1, 0), (1, 1), (0, 1)] (
            interpolation = "vertex"
        )
        rel material:binding = </World/Again/mtl/STAF>
    }}

    def Mesh "Board" (''')
    shot.write_text(text)
    with pytest.raises(StafError, match="share names"):
        render(shot, tmp_path / "out", [0.0], renderer="cycles-osl", spp=4,
               resolution=(24, 16))
    assert not (tmp_path / "out").exists()
