"""USD stage -> scene description: geometry, subsets, what is left out, lights, cameras."""

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdRender, UsdShade, Vt

import pipeline.publish  # noqa: F401  (registers the schema before USD's registry starts)
from pipeline.core.errors import InputError
from pipeline.render.usd_scene import read_scene


def _stage(tmp_path, name="shot.usda"):
    stage = Usd.Stage.CreateNew(str(tmp_path / name))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    cam = UsdGeom.Camera.Define(stage, "/cam")
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(24.0)
    return stage


def _material(stage, path, color=(0.5, 0.5, 0.5)):
    material = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/pbr")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*color))
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return material


def _quad_and_triangle(stage, path="/geo/m"):
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0, 0)])
    mesh.CreateFaceVertexCountsAttr([4, 3])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3, 1, 4, 2])
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                 UsdGeom.Tokens.faceVarying)
    st.Set([(0, 0), (1, 0), (1, 1), (0, 1), (0.1, 0.1), (0.2, 0.1), (0.1, 0.2)])
    return mesh


def test_meshes_are_triangulated_in_world_space_with_face_varying_st(tmp_path):
    stage = _stage(tmp_path)
    mesh = _quad_and_triangle(stage)
    mesh.AddTranslateOp().Set(Gf.Vec3d(10, 0, 0))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    desc = read_scene(stage)
    [m] = desc.meshes
    assert m.positions.shape == (9, 3)  # quad -> 2 triangles, + 1
    np.testing.assert_allclose(m.positions[:3], [[10, 0, 0], [11, 0, 0], [11, 1, 0]])
    np.testing.assert_allclose(m.uvs[:3], [[0, 0], [1, 0], [1, 1]])
    np.testing.assert_allclose(m.uvs[6:], [[0.1, 0.1], [0.2, 0.1], [0.1, 0.2]], atol=1e-7)
    assert m.normals is None  # subdivisionScheme none, no normals: faceted
    assert m.material == "" and desc.materials[""].kind == "default"
    tri = m.positions.reshape(-1, 3, 3)
    winding = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert (winding[:, 2] > 0).all()  # counter-clockwise seen from +z (rightHanded)

    mesh.CreateOrientationAttr(UsdGeom.Tokens.leftHanded)
    tri = read_scene(stage).meshes[0].positions.reshape(-1, 3, 3)
    assert (np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, 2] < 0).all()


def test_subdivision_meshes_without_normals_get_smooth_normals(tmp_path):
    stage = _stage(tmp_path)
    _quad_and_triangle(stage)
    [m] = read_scene(stage).meshes
    np.testing.assert_allclose(m.normals, np.tile([0, 0, 1.0], (9, 1)), atol=1e-6)


def test_geom_subsets_split_the_mesh_by_bound_material(tmp_path):
    stage = _stage(tmp_path)
    mesh = _quad_and_triangle(stage)
    red, blue = _material(stage, "/mtl/red", (1, 0, 0)), _material(stage, "/mtl/blue", (0, 0, 1))
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(blue)
    subset = UsdShade.MaterialBindingAPI(mesh).CreateMaterialBindSubset(
        "tri", Vt.IntArray([1]), UsdGeom.Tokens.face)
    UsdShade.MaterialBindingAPI.Apply(subset.GetPrim()).Bind(red)
    desc = read_scene(stage)
    by_material = {m.material: m for m in desc.meshes}
    assert len(by_material["/mtl/blue"].positions) == 6  # the quad
    assert len(by_material["/mtl/red"].positions) == 3
    assert desc.materials["/mtl/red"].params["diffuseColor"] == (1.0, 0.0, 0.0)


def test_only_visible_active_loaded_render_prims_and_their_materials_are_read(tmp_path):
    payload = Usd.Stage.CreateNew(str(tmp_path / "payload.usda"))
    _quad_and_triangle(payload, "/p/m")
    payload.SetDefaultPrim(payload.GetPrimAtPath("/p"))
    payload.GetRootLayer().Save()
    stage = _stage(tmp_path)
    _quad_and_triangle(stage, "/keep")
    UsdGeom.Imageable(_quad_and_triangle(stage, "/hidden")).MakeInvisible()
    UsdGeom.Imageable(_quad_and_triangle(stage, "/guide")).CreatePurposeAttr(
        UsdGeom.Tokens.guide)
    _quad_and_triangle(stage, "/off").GetPrim().SetActive(False)
    stage.DefinePrim("/heavy").GetPayloads().AddPayload("./payload.usda")
    # A STAF-looking material whose textures do not exist: never read, since nothing
    # visible binds it (the hidden mesh does).
    unused = UsdShade.Material.Define(stage, "/mtl/broken")
    from pipeline.core.shading.schema import API_NAME

    unused.GetPrim().ApplyAPI(API_NAME)
    UsdShade.MaterialBindingAPI.Apply(stage.GetPrimAtPath("/hidden")).Bind(unused)
    stage.GetRootLayer().Save()

    loaded = Usd.Stage.Open(str(tmp_path / "shot.usda"), Usd.Stage.LoadAll)
    assert sorted(m.path.split(":")[0] for m in read_scene(loaded).meshes) == \
        ["/heavy/m", "/keep"]
    assert "/mtl/broken" not in read_scene(loaded).materials
    unloaded = Usd.Stage.Open(str(tmp_path / "shot.usda"), Usd.Stage.LoadNone)
    assert [m.path.split(":")[0] for m in read_scene(unloaded).meshes] == ["/keep"]

    UsdGeom.Imageable(loaded.GetPrimAtPath("/hidden")).MakeVisible()
    with pytest.raises(InputError, match=r"/mtl/broken.*staf:Kd:A does not resolve"):
        read_scene(loaded)


@pytest.mark.parametrize("counts, indices, message", [
    ([4], [0, 1, 2, 9], "outside the 4 points"),
    ([4, 3], [0, 1, 2, 3], "sum to 7"),
    ([2, 2], [0, 1, 2, 3], "face 0 has 2 vertices"),
])
def test_malformed_meshes_are_refused_naming_the_prim(tmp_path, counts, indices, message):
    stage = _stage(tmp_path)
    mesh = UsdGeom.Mesh.Define(stage, "/bad")
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)])
    mesh.CreateFaceVertexCountsAttr(counts)
    mesh.CreateFaceVertexIndicesAttr(indices)
    with pytest.raises(InputError, match=f"/bad: .*{message}"):
        read_scene(stage)


def test_nan_points_are_refused(tmp_path):
    stage = _stage(tmp_path)
    mesh = _quad_and_triangle(stage)
    mesh.GetPointsAttr().Set([(0, 0, 0), (1, 0, 0), (1, float("nan"), 0), (0, 1, 0), (2, 0, 0)])
    with pytest.raises(InputError, match="/geo/m: points hold NaN"):
        read_scene(stage)


def test_lights_carry_direction_radiance_and_normalization(tmp_path):
    stage = _stage(tmp_path)
    sun = UsdLux.DistantLight.Define(stage, "/sun")
    sun.CreateIntensityAttr(2.0)
    sun.CreateExposureAttr(1.0)
    sun.CreateColorAttr(Gf.Vec3f(1, 0.5, 0.25))
    sun.AddRotateXOp().Set(-90.0)  # -z turns to -y: the sun shines straight down
    ball = UsdLux.SphereLight.Define(stage, "/ball")
    ball.CreateRadiusAttr(0.5)
    ball.CreateIntensityAttr(3.0)
    ball.CreateNormalizeAttr(True)
    ball.AddScaleOp().Set(Gf.Vec3f(2, 2, 2))
    rect = UsdLux.RectLight.Define(stage, "/rect")
    rect.CreateWidthAttr(2.0)
    rect.CreateHeightAttr(0.5)
    rect.CreateIntensityAttr(4.0)
    UsdLux.DomeLight.Define(stage, "/dome").CreateIntensityAttr(0.25)
    lights = {light.path: light for light in read_scene(stage).lights}
    s = lights["/sun"]
    assert s.kind == "distant"
    np.testing.assert_allclose(s.to_world[:3, :3] @ [0, 0, -1], [0, -1, 0], atol=1e-12)
    # UsdLux: without normalize, the illuminance is the radiance times the sun's solid
    # angle (the schema's fallback angle, 0.53 degrees: 6.7e-5 sr).
    solid = 2 * np.pi * (1 - np.cos(np.radians(0.53) / 2))
    assert solid == pytest.approx(6.72e-5, rel=1e-3)
    np.testing.assert_allclose(s.color, np.array([4, 2, 1]) * solid, rtol=1e-6)  # float32 angle
    assert s.size == pytest.approx((0.53,))
    b = lights["/ball"]
    assert b.kind == "sphere" and b.size == pytest.approx((1.0,))  # radius x scale
    np.testing.assert_allclose(b.color, 3.0 / (4 * np.pi))  # normalized by the area
    assert lights["/rect"].size == (2.0, 0.5) and lights["/rect"].color[0] == 4.0
    assert lights["/dome"].kind == "dome" and lights["/dome"].texture is None


def test_distant_lights_follow_usdlux_normalize_angle_and_colour_temperature(tmp_path):
    from pxr import UsdLux as Lux

    stage = _stage(tmp_path)
    normalized = UsdLux.DistantLight.Define(stage, "/normalized")
    normalized.CreateIntensityAttr(3.0)
    normalized.CreateNormalizeAttr(True)
    normalized.CreateAngleAttr(5.0)  # normalized: the size does not change the light
    pointlike = UsdLux.DistantLight.Define(stage, "/pointlike")
    pointlike.CreateIntensityAttr(3.0)
    pointlike.CreateAngleAttr(0.0)  # a zero solid angle and no normalize: no light
    warm = UsdLux.DistantLight.Define(stage, "/warm")
    warm.CreateIntensityAttr(1.0)
    warm.CreateNormalizeAttr(True)
    warm.CreateEnableColorTemperatureAttr(True)
    warm.CreateColorTemperatureAttr(3000.0)
    dimmed = UsdLux.DistantLight.Define(stage, "/dimmed")
    dimmed.CreateNormalizeAttr(True)
    dimmed.CreateDiffuseAttr(0.5)
    scene = read_scene(stage)
    lights = {light.path: light for light in scene.lights}
    np.testing.assert_allclose(lights["/normalized"].color, [3, 3, 3])
    np.testing.assert_allclose(lights["/pointlike"].color, [0, 0, 0])
    kelvin = np.asarray(Lux.BlackbodyTemperatureAsRgb(3000.0))
    assert kelvin[0] > 1.5 * kelvin[2]  # warm: red over blue, unit luminance
    np.testing.assert_allclose(lights["/warm"].color, kelvin, rtol=1e-6)
    assert any("/dimmed: inputs:diffuse = 0.5 is not translated" in w for w in scene.warnings)


def test_cameras_and_render_settings(tmp_path):
    stage = _stage(tmp_path)
    desc = read_scene(stage)
    assert desc.camera.fov_x_deg == pytest.approx(np.degrees(2 * np.arctan(18 / 50)))
    assert desc.camera.aspect == pytest.approx(1.5) and desc.resolution is None
    ortho = UsdGeom.Camera.Define(stage, "/ortho")
    ortho.CreateProjectionAttr(UsdGeom.Tokens.orthographic)
    ortho.CreateHorizontalApertureAttr(20.0)
    ortho.CreateVerticalApertureAttr(20.0)
    assert read_scene(stage, camera="/ortho").camera.width == pytest.approx(2.0)
    settings = UsdRender.Settings.Define(stage, "/Render/settings")
    settings.CreateCameraRel().SetTargets(["/ortho"])
    settings.CreateResolutionAttr(Gf.Vec2i(320, 240))
    stage.SetMetadata("renderSettingsPrimPath", "/Render/settings")
    desc = read_scene(stage)
    assert desc.camera.path == "/ortho" and desc.resolution == (320, 240)
    with pytest.raises(InputError, match="no camera at /nothing"):
        read_scene(stage, camera="/nothing")


def test_a_stage_without_camera_is_refused(tmp_path):
    stage = Usd.Stage.CreateInMemory()
    _quad_and_triangle(stage)
    with pytest.raises(InputError, match="no camera on the stage"):
        read_scene(stage)


def test_time_varying_transforms_mark_the_scene_animated(tmp_path):
    stage = _stage(tmp_path)
    mesh = _quad_and_triangle(stage)
    assert not read_scene(stage).animated
    op = UsdGeom.Xform.Define(stage, "/geo").AddTranslateOp()
    op.Set(Gf.Vec3d(0, 0, 0), 0.0)
    op.Set(Gf.Vec3d(0, 5, 0), 10.0)
    desc = read_scene(stage, 5.0)
    assert desc.animated and desc.meshes[0].positions[:, 1].min() == pytest.approx(2.5)
    assert mesh  # the mesh itself is static; its parent moves
