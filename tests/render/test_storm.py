"""Hydra Storm (OpenUSD 26.03 from the bpy wheel) renders published assets and shots.

Storm reads the USD stages itself in its own process, with its ordinary texture
filtering: these tests check what a studio's Storm would show, against the
simulator-free references (the model evaluated exactly, Mitsuba's exact BSDF).
"""

import json
import subprocess
import sys

import numpy as np
import pytest

from pipeline.core.errors import StafError
from pipeline.core.exr import read_exr_channels
from pipeline.core.shading.usd_material import read_asset
from pipeline.core.synthetic import make_truth, static_sample
from pipeline.publish.asset import publish
from pipeline.render.texel_check import interpolated_parameters

ROWS, COLS = 16, 24
GROUPS = {"Kd": [0, 1, 2], "Ks": [3], "sigma": [4]}


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    root = tmp_path_factory.mktemp("storm")
    model = make_truth("rusting", (ROWS, COLS), seed=3)  # textured, non-monotonic phi
    model.write(root / "model")
    layer = publish(root / "model", "rust", root / "assets")
    # What the renderers must show exactly is the asset as published (its textures'
    # encodings are checked against the model in tests/publish/test_encoding.py).
    return layer, read_asset(layer)


@pytest.fixture(scope="module")
def storm():
    from pipeline.render.storm import StormRenderer

    with StormRenderer() as renderer:
        yield renderer


def _rgba(path):
    return read_exr_channels(path, tuple("RGBA")).astype(np.float64)


def test_storm_runs_bpys_own_pxr_with_ordinary_sampling(monkeypatch, storm):
    from pipeline.render.storm import SAMPLING_OVERRIDES, storm_pxr_path, worker_environment

    for name in SAMPLING_OVERRIDES:  # Mesa's switches that would make sampling exact
        monkeypatch.setenv(name, "set by the caller")
    env = worker_environment(":0")
    assert len(SAMPLING_OVERRIDES) == 2 and not set(SAMPLING_OVERRIDES) & set(env)
    assert env["PYTHONPATH"].split(":")[0] == str(storm_pxr_path())
    assert (storm_pxr_path() / "pxr" / "UsdImagingGL").is_dir()
    assert env["PXR_MTLX_PLUGIN_SEARCH_PATHS"].split(":")[0].endswith("mtlx")
    assert storm.version.startswith("26.") and "llvmpipe" in storm.gl.lower()


def _unit_plane_shot(tmp_path, layer, *, light: str,
                     time_samples="{ 0: 0, 10: 1, 12.5: 1.25 }",
                     binding="</World/Rust/mtl/STAF>", name="shot.usda", distance=5.0):
    """A shot as a user writes it by hand: the asset referenced for its material, bound to
    a board; an orthographic camera ``distance`` units in front of it and one distant
    light (UsdLux attributes verbatim)."""
    text = f"""#usda 1.0
(
    defaultPrim = "World"
    startTimeCode = 0
    endTimeCode = 10
    metersPerUnit = 1
    upAxis = "Y"
)

def Xform "World"
{{
    def "Rust" (
        prepend references = @{layer}@
    )
    {{
        over "mtl"
        {{
            over "STAF"
            {{
                float inputs:staf:time.timeSamples = {time_samples}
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
        rel material:binding = {binding}
    }}

    def DistantLight "Sun"
    {{
{light}
        float3 xformOp:rotateXYZ = (-35, 25, 0)
        uniform token[] xformOpOrder = ["xformOp:rotateXYZ"]
    }}

    def Camera "Camera"
    {{
        token projection = "orthographic"
        float horizontalAperture = 20
        float verticalAperture = 13.3333
        float2 clippingRange = (0.1, 1000)
        double3 xformOp:translate = (0, 0, {distance})
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }}
}}
"""
    path = tmp_path / name
    path.write_text(text)
    return path


SUN_SOLID_ANGLE = 2 * np.pi * (1 - np.cos(np.radians(0.53) / 2))


def test_a_hand_written_shot_renders_alike_in_storm_and_mitsuba_with_any_normalize(asset,
                                                                                  tmp_path):
    """Must show: the same shot in Storm and Mitsuba with a sun of angle 0.53 and normalize
    off (intensity 1 / its solid angle), and with normalize on (intensity 1): equal
    brightness, at t = 0, 0.5, 1 and 1.25 and with no Storm error for the material. Also:
    no black streak (the asset's proxy card casts no shadow)."""
    from pipeline.render.shot import render

    layer, _ = asset
    lights = {"off": f"        float inputs:angle = 0.53\n"
                     f"        float inputs:intensity = {1 / SUN_SOLID_ANGLE:.6f}",
              "on": "        float inputs:angle = 0.53\n        float inputs:intensity = 1\n"
                    "        bool inputs:normalize = true"}
    means = {}
    for key, light in lights.items():
        shot = _unit_plane_shot(tmp_path, layer, light=light, name=f"shot_{key}.usda")
        for renderer in ("storm", "mitsuba"):
            report = render(shot, tmp_path / f"{key}_{renderer}", [0.0, 5.0, 10.0, 12.5],
                            renderer=renderer, spp=16, resolution=(96, 64))
            assert report["warnings"] == [], report["warnings"]
            images = [_rgba(tmp_path / f"{key}_{renderer}" / f["file"])
                      for f in report["frames"]]
            means[key, renderer] = np.array([im[..., :3].mean() for im in images])
            if key == "on":
                storm_or_mitsuba = np.stack(images)[..., :3]
                means[renderer] = storm_or_mitsuba
    np.testing.assert_allclose(means["off", "storm"], means["on", "storm"], rtol=2e-3)
    np.testing.assert_allclose(means["off", "mitsuba"], means["on", "mitsuba"], rtol=1e-3)
    # Storm shades each pixel's centre, Mitsuba averages 16 samples over the pixel: where
    # the rust front crosses the board that alone is about 1% (the goal: 2% mean, 5% p95).
    np.testing.assert_allclose(means["on", "storm"], means["on", "mitsuba"], rtol=0.02)
    ratio = means["storm"] / np.maximum(means["mitsuba"], 1e-6)
    lit = means["mitsuba"] > 0.02
    assert np.abs(ratio[lit] - 1).mean() < 0.02  # per pixel, not only on average
    assert np.percentile(np.abs(ratio[lit] - 1), 95) < 0.05
    assert means["mitsuba"].min() > 0.01  # every pixel of the board is lit: no streak
    assert not np.allclose(means["on", "storm"][0], means["on", "storm"][2])  # time moves
    assert not np.allclose(means["on", "storm"][2], means["on", "storm"][3])  # past 1 too


def _unlit_shots(tmp_path, layer, time_samples):
    """Per parameter group, a hand-written board shot whose material shows that group's
    ``staf_image`` output unlit (the library network's own node, as Storm compiles it)."""
    from pxr import Sdf, Usd, UsdShade

    shot = _unit_plane_shot(tmp_path, layer, light="        float inputs:intensity = 0",
                            time_samples=time_samples)
    stage = Usd.Stage.Open(str(shot))
    material = stage.GetPrimAtPath("/World/Rust/mtl/STAF")
    variant = stage.GetPrimAtPath("/World/Rust/mtl/STAF").GetVariantSet("stafNetwork")
    assert variant.GetVariantSelection() == "portable"  # the asset's default
    variant.SetVariantSelection("library")  # as a studio with the library opts in
    shots = {}
    for group, channels in (("Kd", 3), ("Ks", 1), ("sigma", 1)):
        unlit = UsdShade.Shader.Define(stage, material.GetPath().AppendChild(f"Unlit{group}"))
        unlit.CreateIdAttr("ND_surface_unlit")
        source = UsdShade.Shader(stage.GetPrimAtPath(material.GetPath().AppendChild(
            f"{group}_staf")))
        if channels == 1:
            convert = UsdShade.Shader.Define(stage, material.GetPath().AppendChild(
                f"{group}AsColor"))
            convert.CreateIdAttr("ND_convert_float_color3")
            convert.CreateInput("in", Sdf.ValueTypeNames.Float).ConnectToSource(
                source.ConnectableAPI(), "out")
            convert.CreateOutput("out", Sdf.ValueTypeNames.Color3f)
            source = convert
        unlit.CreateInput("emission_color", Sdf.ValueTypeNames.Color3f).ConnectToSource(
            source.ConnectableAPI(), "out")
        unlit.CreateOutput("out", Sdf.ValueTypeNames.Token)
        UsdShade.Material(material).CreateSurfaceOutput("mtlx").ConnectToSource(
            unlit.ConnectableAPI(), "out")
        path = tmp_path / f"unlit_{group}.usda"
        stage.GetRootLayer().Export(str(path))
        shots[group] = path, channels
    return shots


def test_storm_shows_the_model_per_texel_without_driver_filtering(asset, storm, tmp_path):
    """The factor maps and curve read by the library's GLSL under Storm's ordinary mip-mapped
    anisotropic sampling: the flat board seen head-on at 4 pixels per texel matches the
    model evaluated from bilinearly interpolated factors (what the maps define between
    texel centres) to half-float precision, at t = 0, 0.5, 1 and 1.25."""
    layer, model = asset
    shots = _unlit_shots(tmp_path, layer, "{ 0: 0, 5: 0.5, 10: 1, 12.5: 1.25 }")
    for group, (path, channels) in shots.items():
        for code, t in ((0.0, 0.0), (5.0, 0.5), (10.0, 1.0), (12.5, 1.25)):
            got = storm.render(path, "/World/Camera", (4 * COLS, 4 * ROWS), code)[..., :channels]
            expected = interpolated_parameters(model, t, 4)[..., GROUPS[group]]
            tolerance = 2.0**-10 * np.abs(expected).max() + 1e-4  # half-float frames
            np.testing.assert_allclose(got, expected, rtol=0, atol=tolerance)


def test_storm_decodes_lossy_textures_as_publish_measured_them(tmp_path, storm):
    """An asset whose textures took lossy encodings (DWAB, half floats with fewer bits):
    Storm's own OpenEXR decodes them to what OpenImageIO read back when publish measured
    their error (``read_asset``), per texel to half-float precision."""
    model = make_truth("rusting", (4 * ROWS, 4 * COLS), seed=3)
    model.write(tmp_path / "model")
    layer = publish(tmp_path / "model", "rust", tmp_path / "assets", display_budget=4.0)
    report = json.loads((layer.parent / "report.json").read_text())["encoding"]["textures"]
    assert any(e["compression"].startswith("dwab") for e in report.values())
    stored = read_asset(layer)
    shots = _unlit_shots(tmp_path, layer, "{ 0: 0, 10: 1 }")
    for group, (path, channels) in shots.items():
        for code, t in ((0.0, 0.0), (10.0, 1.0)):
            got = storm.render(path, "/World/Camera", (8 * COLS, 8 * ROWS), code)[..., :channels]
            expected = interpolated_parameters(stored, t, 2)[..., GROUPS[group]]
            tolerance = 2.0**-10 * np.abs(expected).max() + 1e-4  # half-float frames
            np.testing.assert_allclose(got, expected, rtol=0, atol=tolerance)


def test_storm_minifies_with_the_published_fitted_mip_levels(asset, storm, tmp_path):
    """Seen at 2 texels per pixel, Storm reads MIP level 1 as published (Hgi keeps authored
    levels whose sizes follow its chain): each pixel shows the fitted level's texel
    evaluated, to half-float precision, where box-filtered factors (what regenerated
    levels hold) would differ by more. The lod crosses 1 between pixels here (it is
    1 +- 1e-4), so the levels' reads also cover pixels of one SIMD group on different
    levels (Mesa's llvmpipe gets textureSize(tex, level) wrong there)."""
    from pipeline.core.downsample import box_downsampled, mip_levels

    layer, model = asset
    fitted = mip_levels(model)[0]
    box = box_downsampled(model, fitted.shape)
    assert fitted.shape == (ROWS // 2, COLS // 2)
    shots = _unlit_shots(tmp_path, layer, "{ 0: 0, 5: 0.5, 10: 1, 12.5: 1.25 }")
    box_apart = []
    for group, (path, channels) in shots.items():
        for code, t in ((0.0, 0.0), (5.0, 0.5), (10.0, 1.0), (12.5, 1.25)):
            got = storm.render(path, "/World/Camera", (COLS // 2, ROWS // 2),
                               code)[..., :channels].astype(np.float64)
            expected = fitted.evaluate(t, clamp=False)[..., GROUPS[group]]
            tolerance = 2.0**-10 * np.abs(expected).max() + 1e-4  # half-float frames
            np.testing.assert_allclose(got, expected, rtol=0, atol=tolerance)
            boxed = box.evaluate(t, clamp=False)[..., GROUPS[group]]
            box_apart.append(np.abs(boxed - expected).max() / tolerance)
    assert max(box_apart) > 3  # regenerated levels would fail this test


def test_a_storm_with_none_of_the_projects_files_renders_the_asset_as_referenced(asset,
                                                                                 tmp_path):
    """The shot as written (the asset's default network, portable): a Storm with no schema
    plugin and no mtlx/ on any path renders it, and the material changes with time; the
    library network (a studio opting in) does not compile there and ends the render in
    one line; with the project's files Storm draws the exact lobe. The portable network
    stays within its lobe's error of the exact one."""
    from pxr import Usd

    from pipeline.render.storm import StormRenderer, worker_environment

    env = worker_environment(":0", project_files=False)
    assert "PXR_MTLX_PLUGIN_SEARCH_PATHS" not in env and "mtlx" not in str(env)
    assert "usd_schemas" not in env.get("PXR_PLUGINPATH_NAME", "")
    layer, _ = asset
    shot = _unit_plane_shot(tmp_path, layer, light="        float inputs:intensity = 1\n"
                                                    "        bool inputs:normalize = true",
                            distance=80.0)
    stage = Usd.Stage.Open(str(shot))
    stage.GetPrimAtPath("/World/Rust/mtl/STAF").GetVariantSet("stafNetwork") \
        .SetVariantSelection("library")
    library_shot = tmp_path / "library.usda"
    stage.GetRootLayer().Export(str(library_shot))
    with StormRenderer(project_files=False) as bare:
        portable = [bare.render(shot, "/World/Camera", (96, 64), code) for code in (0.0, 5.0)]
        with pytest.raises(StafError, match="Storm could not render"):
            bare.render(library_shot, "/World/Camera", (96, 64), 5.0)  # the library's nodes
    with StormRenderer() as full:
        library = full.render(shot, "/World/Camera", (96, 64), 5.0)
    lit = library[..., :3] > 0.02
    assert lit.mean() > 0.9
    assert np.abs(portable[1][..., :3] / np.maximum(portable[0][..., :3], 1e-6) - 1)[
        lit].mean() > 0.05  # the time reaches the portable network
    rel = np.abs(portable[1][..., :3][lit] / library[..., :3][lit] - 1)
    assert 0 < rel.mean() < 0.05  # the lobe and the driver's filtering, nothing more


def test_a_material_storm_cannot_compile_ends_the_render_in_one_line(asset, tmp_path):
    layer, _ = asset
    shot = _unit_plane_shot(tmp_path, layer, light="        float inputs:intensity = 1",
                            binding="</World/Looks/Broken>")
    text = shot.read_text().replace('    def DistantLight "Sun"', '''    def Scope "Looks"
    {
        def Material "Broken"
        {
            token outputs:mtlx:surface.connect = </World/Looks/Broken/Surface.outputs:out>

            def Shader "Surface"
            {
                uniform token info:id = "ND_no_such_surface"
                token outputs:out
            }
        }
    }

    def DistantLight "Sun"''')
    shot.write_text(text)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "pipeline", "render", str(shot), "--out",
                           str(out), "--renderer", "storm", "--time", "0", "--res", "48x32"],
                          capture_output=True, text=True)
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Storm could not render" in lines[0], proc.stderr
    assert not out.exists()  # nothing half-written


@pytest.mark.parametrize("layout", ["full", "sphere"])
def test_storm_renders_the_lookdev_scene_at_the_issue_times(asset, tmp_path, layout):
    """Must show: Storm renders of a published asset in the lookdev scene at t = 0, 0.5,
    1 and 1.25 with no Storm error, and the frames change with time."""
    from pipeline.render.shot import render

    layer, _ = asset
    report = render(layer, tmp_path / layout, [0.0, 0.5, 1.0, 1.25], renderer="storm",
                    resolution=(160, 100), layout=layout)
    assert report["renderer"].startswith("storm (OpenUSD 26.")
    assert report["warnings"] == []
    frames = [_rgba(tmp_path / layout / f["file"]) for f in report["frames"]]
    assert all(np.isfinite(f).all() for f in frames)
    lit = [f[..., :3].mean() for f in frames]
    assert min(lit) > 0.02  # the key light and (full layout) the dome light reach it
    assert np.abs(frames[0] - frames[2]).max() > 0.05  # time moves the material
    assert (tmp_path / layout / "contact_sheet.png").is_file()
    assert json.loads((tmp_path / layout / "render.json").read_text())["frames"][3][
        "time_code"] == 1.25


def test_the_material_interface_input_is_there_without_the_schema_plugin(asset):
    """inputs:staf:time is authored with its default: a consumer without the schema plugin
    (plain usd-core, no PXR_PLUGINPATH_NAME) sees it and no dangling connection."""
    layer, _ = asset
    code = f"""
from pxr import Usd, UsdShade
stage = Usd.Stage.Open({str(layer)!r})
material = UsdShade.Material(stage.GetPrimAtPath("/rust/mtl/STAF"))
assert not material.GetPrim().HasAPI("StafTimeVaryingMaterialAPI")  # unknown here
inputs = material.GetInterfaceInputs()
assert [i.GetBaseName() for i in inputs] == ["staf:time"], inputs
assert inputs[0].Get() == 0.0
for prim in stage.Traverse():
    for inp in UsdShade.Shader(prim).GetInputs() if prim.IsA(UsdShade.Shader) else []:
        for source in inp.GetConnectedSources()[0]:
            assert source.source.GetPrim().IsValid(), inp.GetFullName()
print("ok")
"""
    env = {"PATH": "/usr/bin:/bin"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr


def test_uniform_materials_in_storm_match_the_exact_brdf(tmp_path, storm):
    """A uniform (time-constant) asset on the board under a normalized sun: Storm's pixels
    against rho_n / pi cos(theta_i) computed from the scene's own geometry."""
    from pipeline.core.brdf import rho_normalized

    p = np.zeros((2, 2, 5))
    p[..., :3], p[..., 3], p[..., 4] = (0.3, 0.4, 0.5), 8.0, 0.1
    static_sample(p).write(tmp_path / "model")
    layer = publish(tmp_path / "model", "uniform", tmp_path / "assets")
    shot = _unit_plane_shot(tmp_path, layer, light="        float inputs:intensity = 1\n"
                                                    "        bool inputs:normalize = true")
    from pipeline.core.usd_stage import open_stage
    from pipeline.render.usd_scene import read_scene

    got = storm.render(shot, "/World/Camera", (90, 60), 0.0)[..., :3]
    [sun] = read_scene(open_stage(shot)).lights
    wi = -(sun.to_world[:3, :3] @ np.array([0.0, 0.0, -1.0]))
    wi /= np.linalg.norm(wi)
    wo = np.array([0.0, 0.0, 1.0])  # orthographic, head-on
    exact = rho_normalized(np.array([0.3, 0.4, 0.5]), 8.0, 0.1, wi, wo) / np.pi * wi[2]
    np.testing.assert_allclose(got, np.broadcast_to(exact, got.shape), rtol=3e-3)  # half floats


def test_dome_lights_light_alike_in_storm_and_mitsuba(tmp_path):
    """A rotated DomeLight with a latitude-longitude texture of four coloured quadrants
    and an exposure, a diffuse sphere: Storm's image-based lighting and Mitsuba's envmap
    agree in orientation (each half of the sphere its own colour mix) and level, within
    Storm's prefiltered irradiance (1.5% low on a constant dome). A dome's colour tint is
    another matter: Storm's MaterialX lighting takes only its brightest channel."""
    from pxr import Usd, UsdGeom, UsdLux, UsdShade

    from pipeline.core.exr import write_exr
    from pipeline.render.lookdev import define_camera, define_mesh, uv_sphere
    from pipeline.render.shot import render

    p = np.zeros((2, 2, 5))
    p[..., :3], p[..., 4] = 0.5, 0.2
    static_sample(p).write(tmp_path / "model")
    layer = publish(tmp_path / "model", "matte", tmp_path / "assets")
    sky = np.zeros((64, 128, 3), np.float32)
    for q, rgb in enumerate([(1.0, 0.2, 0.2), (0.2, 1.0, 0.2), (0.2, 0.2, 1.0), (0.5, 0.5, 0.5)]):
        sky[:, q * 32:(q + 1) * 32] = rgb
    sky[:16] *= 2.0  # a brighter cap: up is up
    write_exr(tmp_path / "sky.exr", {c: sky[..., k] for k, c in enumerate("RGB")})
    stage = Usd.Stage.CreateNew(str(tmp_path / "dome.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.DefinePrim("/W/Matte").GetReferences().AddReference(str(layer))
    material = UsdShade.Material(stage.GetPrimAtPath("/W/Matte/mtl/STAF"))
    define_mesh(stage, "/W/Ball", uv_sphere(0.5, 96, 48), material)
    dome = UsdLux.DomeLight.Define(stage, "/W/Dome")
    dome.CreateTextureFileAttr("./sky.exr")
    dome.CreateTextureFormatAttr(UsdLux.Tokens.latlong)
    dome.CreateExposureAttr(0.5)
    dome.AddRotateYOp().Set(30.0)
    define_camera(stage, "/W/Camera", (0, 0, 3), (0, 0, 0), focal=60.0)
    stage.GetRootLayer().Save()
    images = {}
    for renderer in ("storm", "mitsuba"):
        report = render(tmp_path / "dome.usda", tmp_path / renderer, [0.0], renderer=renderer,
                        spp=256, resolution=(96, 96))
        assert report["warnings"] == [], report["warnings"]
        images[renderer] = _rgba(tmp_path / renderer / "frame_0000.exr")[..., :3]
    y, x = np.mgrid[:96, :96]
    ball = np.hypot(x + 0.5 - 48, y + 0.5 - 48) < 0.45 / 0.6 * 48  # inside the silhouette
    for half in (np.s_[:, :48], np.s_[:, 48:], np.s_[:48], np.s_[48:]):
        storm, mitsuba = (images[r][half][ball[half]].mean(0) for r in ("storm", "mitsuba"))
        np.testing.assert_allclose(storm, mitsuba, rtol=0.03)
    left, right = (images["mitsuba"][:, s][ball[:, s]].mean(0) for s in (np.s_[:48], np.s_[48:]))
    assert np.abs(left / left.sum() - right / right.sum()).max() > 0.05  # orientation shows


def test_storm_warns_that_it_drops_a_dome_lights_tint(tmp_path):
    from pxr import Gf, Usd, UsdLux

    from pipeline.render.shot import render

    p = np.zeros((2, 2, 5))
    p[..., :3], p[..., 4] = 0.5, 0.2
    static_sample(p).write(tmp_path / "model")
    layer = publish(tmp_path / "model", "matte", tmp_path / "assets")
    stage = Usd.Stage.Open(str(_unit_plane_shot(tmp_path, layer, light="")))
    dome = UsdLux.DomeLight.Define(stage, "/World/Dome")
    dome.CreateColorAttr(Gf.Vec3f(1.0, 0.8, 0.6))
    stage.GetRootLayer().Save()
    report = render(tmp_path / "shot.usda", tmp_path / "out", [0.0], renderer="storm",
                    resolution=(48, 32))
    assert any("/World/Dome" in w and "brightest" in w for w in report["warnings"])


def test_storm_says_it_draws_no_shadows_where_a_shot_would_cast_them(asset, tmp_path):
    """A board and a card between it and the sun: Mitsuba casts the card's shadow; Storm
    (FrameRecorder, whose settings have no shadows) would light the board anyway, and its
    report says so. Before, ``"warnings": []``."""
    from pxr import Usd, UsdGeom

    from pipeline.render.shot import render

    layer, _ = asset
    shot = _unit_plane_shot(tmp_path, layer, light="        float inputs:intensity = 1\n"
                                                   "        bool inputs:normalize = true")
    stage = Usd.Stage.Open(str(shot))
    card = UsdGeom.Mesh.Define(stage, "/World/Card")
    card.CreatePointsAttr([(-0.4, -0.4, 0.5), (0.4, -0.4, 0.5), (0.4, 0.4, 0.5),
                           (-0.4, 0.4, 0.5)])
    card.CreateFaceVertexCountsAttr([4])
    card.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    card.CreateDoubleSidedAttr(True)
    stage.GetRootLayer().Save()
    warned = {}
    for renderer in ("storm", "mitsuba"):
        report = render(shot, tmp_path / renderer, [5.0], renderer=renderer, spp=4,
                        resolution=(48, 32))
        warned[renderer] = [w for w in report["warnings"] if "draws no shadows" in w]
    assert len(warned["storm"]) == 1 and warned["mitsuba"] == []
