"""Publishing only what a shot needs (--for-scene)."""

import json

import numpy as np
import pytest

import pipeline.publish  # noqa: F401
from pipeline.core.downsample import box_downsampled, downsample_error
from pipeline.core.errors import InputError
from pipeline.core.phi import PhiCurve
from pipeline.core.shading.usd_material import read_asset
from pipeline.core.staf import StafModel
from pipeline.core.synthetic import make_truth
from pipeline.publish.asset import publish, trim, verify, versions
from pipeline.publish.encoding import encoding_bound
from pipeline.publish.trim import scene_times, trim_model


def _latest_reference(pointer):
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(pointer))
    return layer.GetPrimAtPath(f"/{layer.defaultPrim}").referenceList.prependedItems[0].assetPath


def shot(path, asset_layer, times, start=1001):
    """A shot referencing the asset and animating its material's time over its frames."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Y")
    stage.SetStartTimeCode(start)
    stage.SetEndTimeCode(start + len(times) - 1)
    prim = stage.DefinePrim("/plank")
    prim.GetReferences().AddReference(str(asset_layer))
    material = stage.GetPrimAtPath("/plank/mtl/STAF")
    attr = material.GetAttribute("inputs:staf:time")
    for frame, t in enumerate(times, start):
        attr.Set(float(t), frame)
    stage.GetRootLayer().Save()
    return path


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "model"
    make_truth("rusting", (12, 10), seed=4).write(path)
    return path


def test_trimmed_asset_equals_the_full_one_on_the_scene_frames(model_dir, tmp_path):
    full = publish(model_dir, "plank", tmp_path / "assets")
    times = np.linspace(0.2, 0.35, 10)
    scene = shot(tmp_path / "shot.usda", tmp_path / "assets" / "plank" / "plank.usda", times)
    np.testing.assert_allclose(scene_times(scene), times)
    trimmed = publish(model_dir, "plank", tmp_path / "assets", for_scene=scene)
    asset_dir = tmp_path / "assets" / "plank"
    # Beside the asset's version stream, never in it: latest stays the full asset for
    # every other shot that references ROOT/NAME/NAME.usda.
    assert trimmed == asset_dir / "shots" / "shot" / "v001" / "plank.usda"
    assert versions(asset_dir) == [1]
    assert _latest_reference(asset_dir / "plank.usda") == "./v001/plank.usda"
    assert _latest_reference(asset_dir / "shots" / "shot" / "plank.usda") == \
        "./v001/plank.usda"
    assert verify(trimmed.parent)["version"] == "v001"
    a, b = read_asset(full), read_asset(trimmed)
    model = StafModel.read(model_dir)
    for t in times:  # each as close to the model as its texture encodings allow
        expected = model.evaluate(t)
        bound = encoding_bound(model, t) + 8 * np.finfo(np.float32).eps * np.abs(expected).max()
        for asset in (a, b):
            assert (np.abs(asset.evaluate(t) - expected).max(axis=(0, 1)) <= bound).all()
    report = json.loads((trimmed.parent / "report.json").read_text())["trim"]
    assert report["time_range"] == pytest.approx([0.2, 0.35])
    kept = [p["kept_samples"] for p in report["parameters"].values()]
    assert max(kept) < 1024 and report["bytes_left_out"] > 0
    # The error against the full asset on the shot's frames: float32 rounding only.
    error = report["error_against_full"]
    assert error["times"] == 10
    assert max(e["max"] for e in error["parameters"].values()) < 1e-5
    assert (trimmed.parent / "textures" / "Ks_phi.exr").stat().st_size < \
        (full.parent / "textures" / "Ks_phi.exr").stat().st_size


def test_constant_parameters_fold_and_resolution_caps_the_maps(tmp_path):
    model = make_truth("drying", (16, 16), seed=5)
    # Make Ks's curve flat from the middle of J on: late shots see a constant.
    ks = model.phi[3]
    samples = np.array(ks.samples)
    samples[len(samples) // 5:] = samples[len(samples) // 5]
    phi = list(model.phi)
    phi[3] = PhiCurve(ks.domain, samples)
    model = StafModel(model.A, model.D, model.R, model.O, tuple(phi), model.time)
    t_late = np.linspace(1.2, 1.5, 5)
    trimmed, report = trim_model(model, t_late)
    assert report["parameters"]["Ks"]["folded"] and not report["parameters"]["Kd.R"]["folded"]
    assert np.all(trimmed.A[..., 3] == 0)
    for t in t_late:
        np.testing.assert_allclose(trimmed.evaluate(t), model.evaluate(t), rtol=0, atol=1e-6)
    small, report = trim_model(model, t_late, resolution=6)
    assert small.A.shape[:2] == (6, 6) and report["downsampled_by"] == 3
    # Each coarse texel predicts what its 3x3 fine texels average to at the shot's
    # times, at least as well as averaging their factors does.
    fitted = downsample_error(model, small, times=t_late)
    assert report["error_against_full"] == {"times": 5, "parameters": fitted}
    box = downsample_error(model, box_downsampled(model, (6, 6)), times=t_late)
    for name in fitted:
        assert fitted[name]["rms"] <= 1.05 * box[name]["rms"] + 1e-6, name


def test_each_curve_set_keeps_what_its_own_texels_reach(tmp_path):
    from pipeline.core.synthetic import step_and_bump_truth

    model = step_and_bump_truth((8, 10))
    times = np.linspace(0.2, 0.35, 10)
    trimmed, report = trim_model(model, times)
    assert trimmed.n_curves == 2 and len(report["curve_sets"]) == 1
    np.testing.assert_array_equal(trimmed.labels, model.labels)
    for t in times:
        expected = model.evaluate(t)
        np.testing.assert_allclose(trimmed.evaluate(t), expected, rtol=0,
                                   atol=8 * np.finfo(np.float32).eps * np.abs(expected).max())
    for entries in (report["parameters"], *report["curve_sets"]):
        assert all(e["kept_samples"] < e["samples"] for e in entries.values())
    # Set 1's kept range is what set 1's texels reach, not set 0's.
    core = model.labels == 1
    for k, name in ((0, "Kd.R"), (4, "sigma")):
        entry = report["curve_sets"][0][name]
        if entry["folded"]:
            continue
        reached = model.R[core, k][:, None] * times - model.O[core, k][:, None]
        j0, j1 = model.extra_phi[0][k].domain
        lo, hi = np.clip([reached.min(), reached.max()], j0, j1)
        assert entry["J_kept"][0] <= lo + 1e-9 and entry["J_kept"][1] >= hi - 1e-9, name
    # A set that no texel follows keeps nothing; the shot's values are unchanged.
    unused = StafModel(model.A, model.D, model.R, model.O, model.phi, model.time,
                       labels=np.zeros_like(model.labels), extra_phi=model.extra_phi)
    trimmed, report = trim_model(unused, times)
    assert all(e["folded"] and e["kept_samples"] == 2 for e in report["curve_sets"][0].values())
    for t in times:
        np.testing.assert_allclose(trimmed.evaluate(t), unused.evaluate(t), rtol=0, atol=1e-6)
    with pytest.raises(InputError, match=r"2 curve sets.*without --resolution"):
        trim_model(model, times, resolution=4)


def test_a_multi_curve_asset_publishes_trimmed_for_a_shot(tmp_path):
    from pipeline.core.synthetic import step_and_bump_truth

    model = step_and_bump_truth((8, 10))
    model.write(tmp_path / "model")
    full = publish(tmp_path / "model", "apple", tmp_path / "assets")
    times = np.linspace(0.5, 0.75, 6)
    scene = shot(tmp_path / "shot.usda", full.parent.parent / "apple.usda", times)
    trimmed = trim(full.parent, scene)
    back, published = read_asset(trimmed), read_asset(full)
    assert back.n_curves == 2
    for t in times:  # the published values, trimmed without rounding them again
        np.testing.assert_allclose(back.evaluate(t), published.evaluate(t), rtol=0, atol=1e-6)
        assert (np.abs(back.evaluate(t) - model.evaluate(t)).max(axis=(0, 1)) <=
                encoding_bound(model, t) + 1e-6).all()
    report = json.loads((trimmed.parent / "report.json").read_text())["trim"]
    assert report["bytes_left_out"] > 0
    assert max(e["max"] for e in report["error_against_full"]["parameters"].values()) < 1e-5


def test_scene_times_pair_time_primvars_of_different_interpolations(model_dir, tmp_path):
    from pxr import Sdf, Usd, UsdGeom, UsdShade

    publish(model_dir, "plank", tmp_path / "assets")
    times = np.linspace(0.2, 0.35, 4)
    path = shot(tmp_path / "shot.usda", tmp_path / "assets" / "plank" / "plank.usda", times)
    stage = Usd.Stage.Open(str(path))
    # Two quads: scale per vertex (2 on the right one), offset per face (0.4 on the
    # right): the right face reaches 2 t + 0.4.
    strip = UsdGeom.Mesh.Define(stage, "/strip")
    strip.CreatePointsAttr([(x, y, 0) for y in (0, 1) for x in (0, 1, 2)])
    strip.CreateFaceVertexCountsAttr([4, 4])
    strip.CreateFaceVertexIndicesAttr([0, 1, 4, 3, 1, 2, 5, 4])
    UsdShade.MaterialBindingAPI.Apply(strip.GetPrim()).Bind(
        UsdShade.Material(stage.GetPrimAtPath("/plank/mtl/STAF")))
    api = UsdGeom.PrimvarsAPI(strip)
    api.CreatePrimvar("staf_timeScale", Sdf.ValueTypeNames.FloatArray,
                      UsdGeom.Tokens.vertex).Set([1, 1, 2, 1, 1, 2])
    api.CreatePrimvar("staf_timeOffset", Sdf.ValueTypeNames.FloatArray,
                      UsdGeom.Tokens.uniform).Set([0.0, 0.4])
    stage.GetRootLayer().Save()
    reached = scene_times(path)
    # Both faces' values: every (scale, offset) combination, never a silent default.
    assert reached.max() == pytest.approx(2 * 0.35 + 0.4, abs=1e-6)
    assert reached.min() == pytest.approx(0.2, abs=1e-6)  # the plank authors neither
    api.GetPrimvar("staf_timeOffset").Set([0.0, float("nan")])
    stage.GetRootLayer().Save()
    with pytest.raises(InputError, match=r"/strip: primvars:staf_timeOffset holds NaN"):
        scene_times(path)


def test_scenes_that_drive_nothing_are_refused(tmp_path):
    from pxr import Usd

    stage = Usd.Stage.CreateNew(str(tmp_path / "empty.usda"))
    stage.GetRootLayer().Save()
    with pytest.raises(InputError, match="drives no inputs:staf:time"):
        scene_times(tmp_path / "empty.usda")
    with pytest.raises(InputError, match="no such scene"):
        scene_times(tmp_path / "missing.usda")


def test_staf_trim_trims_a_published_version_into_its_shot_stream(model_dir, tmp_path):
    """``staf trim ASSET --scene SHOT.usda``: from the published asset alone (its layer
    and textures), the same package ``publish --for-scene`` writes from the model, as
    the next version of the shot's stream; latest untouched; a trimmed package and a
    missing asset are refused."""
    full = publish(model_dir, "plank", tmp_path / "assets")
    asset_dir = full.parents[1]
    times = np.linspace(0.5, 0.8, 6)
    scene = shot(tmp_path / "sh010.usda", asset_dir / "plank.usda", times)
    from_model = publish(model_dir, "plank", tmp_path / "assets", for_scene=scene)
    # the latest pointer, the asset folder holding it, a version's layer and its folder
    for source in (asset_dir / "plank.usda", asset_dir, full, full.parent):
        trimmed = trim(source, scene)
        assert trimmed.parents[1] == asset_dir / "shots" / "sh010"
        # From the asset: its published values, trimmed without rounding them again;
        # from the model: rounded once in the trimmed gauge. Both within the bound.
        a, b, published = read_asset(from_model), read_asset(trimmed), read_asset(full)
        for t in times:
            np.testing.assert_allclose(b.evaluate(t), published.evaluate(t), rtol=0,
                                       atol=1e-6)
            expected = StafModel.read(model_dir).evaluate(t)
            assert (np.abs(a.evaluate(t) - expected).max(axis=(0, 1)) <=
                    encoding_bound(StafModel.read(model_dir), t) + 1e-6).all()
    assert [p.parent.name for p in (asset_dir / "shots" / "sh010").glob("v*/plank.usda")] \
        and versions(asset_dir / "shots" / "sh010") == [1, 2, 3, 4, 5]
    assert versions(asset_dir) == [1]
    assert _latest_reference(asset_dir / "plank.usda") == "./v001/plank.usda"
    for package in (trimmed, asset_dir / "shots" / "sh010"):
        with pytest.raises(InputError, match="trimmed package already"):
            trim(package, scene)
    with pytest.raises(InputError, match="no such asset"):
        trim(tmp_path / "nowhere.usda", scene)
    bad = tmp_path / "sh 020.usda"
    bad.write_bytes(scene.read_bytes())
    with pytest.raises(InputError, match="shot name"):
        trim(full, bad)
    assert not (asset_dir / "shots" / "sh 020").exists()


def test_trim_refuses_a_shot_that_does_not_use_the_asset_and_says_what_it_left_out(
        model_dir, tmp_path):
    """A shot animating another asset's material: refused in one line, nothing written
    (before, a full-size trimmed version of the asset that shot never sees). The command
    says what the trim left out, or "nothing" in words."""
    import subprocess
    import sys

    plank = publish(model_dir, "plank", tmp_path / "assets")
    other = publish(model_dir, "bark", tmp_path / "assets")
    elsewhere = shot(tmp_path / "sh030.usda", other.parents[1] / "bark.usda", [0.2, 0.4])
    with pytest.raises(InputError, match=r"sh030\.usda: does not use the asset plank"):
        trim(plank, elsewhere)
    with pytest.raises(InputError, match="does not use the asset plank"):  # --for-scene too
        publish(model_dir, "plank", tmp_path / "assets", for_scene=elsewhere)
    assert not (plank.parents[1] / "shots").exists()
    staf = [sys.executable, "-m", "pipeline", "trim"]
    refused = subprocess.run([*staf, str(plank), "--scene", str(elsewhere)],
                             capture_output=True, text=True)
    assert refused.returncode == 1 and len(refused.stderr.strip().splitlines()) == 1
    part = shot(tmp_path / "sh040.usda", plank.parents[1] / "plank.usda", [0.5, 0.6])
    done = subprocess.run([*staf, str(plank), "--scene", str(part)], capture_output=True,
                          text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[1].startswith("left out ") and " MiB " in done.stdout
    whole = shot(tmp_path / "sh050.usda", plank.parents[1] / "plank.usda",
                 [-1.0, 0.0, 1.0, 2.0])  # beyond both ends: every sample is reached
    done = subprocess.run([*staf, str(plank), "--scene", str(whole)], capture_output=True,
                          text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[1] == ("left out nothing: the shot reaches every curve "
                                           "sample at full resolution")


def _camera_shot(path, asset_layer, *, distances, focal=50.0, aperture=36.0, image=None,
                 tilt=0.0, purpose=None):
    """A shot with a unit plane (st over [0, 1]^2) bound to the asset's material, seen
    square-on (or tilted about x by ``tilt`` degrees) by a camera at ``distances`` (one
    per frame) down -Z."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdRender, UsdShade

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Y")
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(len(distances))
    asset = stage.DefinePrim("/asset")
    asset.GetReferences().AddReference(str(asset_layer))
    time = stage.GetPrimAtPath("/asset/mtl/STAF").GetAttribute("inputs:staf:time")
    for frame in range(1, len(distances) + 1):
        time.Set(0.1 * frame, frame)
    mesh = UsdGeom.Mesh.Define(stage, "/plane")
    mesh.CreatePointsAttr([(-0.5, -0.5, 0), (0.5, -0.5, 0), (0.5, 0.5, 0), (-0.5, 0.5, 0)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                            UsdGeom.Tokens.vertex).Set(
        [(0, 0), (1, 0), (1, 1), (0, 1)])
    mesh.AddRotateXOp().Set(-tilt)
    if purpose:
        mesh.CreatePurposeAttr(purpose)
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(
        UsdShade.Material(stage.GetPrimAtPath("/asset/mtl/STAF")))
    camera = UsdGeom.Camera.Define(stage, "/cam")
    camera.CreateFocalLengthAttr(focal)
    camera.CreateHorizontalApertureAttr(aperture)
    camera.CreateVerticalApertureAttr(aperture)
    translate = camera.AddTranslateOp()
    for frame, d in enumerate(distances, 1):
        translate.Set(Gf.Vec3d(0, 0, d), frame)
    if image:
        settings = UsdRender.Settings.Define(stage, "/Render/settings")
        settings.CreateResolutionAttr(Gf.Vec2i(*image))
        settings.GetCameraRel().SetTargets(["/cam"])
        stage.SetMetadata("renderSettingsPrimPath", "/Render/settings")
    stage.GetRootLayer().Save()
    return path


def test_the_shots_cameras_say_the_resolution_it_needs(tmp_path):
    from pipeline.core.usd_stage import DEFAULT_IMAGE_WIDTH
    from pipeline.publish.trim import scene_resolution

    make_truth("rusting", (40, 40), seed=1).write(tmp_path / "model")
    layer = publish(tmp_path / "model", "wall", tmp_path / "assets")
    # Square-on at distance d: one unit of st spans W f / (aperture d) pixels.
    per_unit = DEFAULT_IMAGE_WIDTH * 50.0 / 36.0
    d = per_unit / 10.0  # 10 pixels across the plane: 4 texels per pixel
    estimate = scene_resolution(_camera_shot(tmp_path / "far.usda", layer, distances=[d]),
                                (40, 40))
    assert estimate["texels_per_pixel"] == pytest.approx(4.0, rel=1e-6)
    assert estimate["resolution"] == 10 and estimate["cameras"] == ["/cam"]
    # The closest frame decides; so does the render settings' image.
    estimate = scene_resolution(_camera_shot(tmp_path / "dolly.usda", layer,
                                             distances=[2 * d, d, 1.5 * d]), (40, 40))
    assert estimate["texels_per_pixel"] == pytest.approx(4.0, rel=1e-6)
    estimate = scene_resolution(_camera_shot(tmp_path / "hd.usda", layer, distances=[d],
                                             image=(2 * DEFAULT_IMAGE_WIDTH, 1024)), (40, 40))
    assert estimate["texels_per_pixel"] == pytest.approx(2.0, rel=1e-6)
    assert estimate["resolution"] == 20
    # Tilted by 60 degrees: v is foreshortened, u is not (and its near edge, in
    # perspective, is closer: more pixels per u there, so F < 4).
    estimate = scene_resolution(_camera_shot(tmp_path / "tilt.usda", layer, distances=[d],
                                             tilt=60.0), (40, 40))
    near = d - 0.5 * np.sin(np.radians(60)) * (1 - 1 / 3)  # nearest measured point
    assert estimate["texels_per_pixel"] <= 4.0 * near / d + 1e-6
    assert estimate["texels_per_pixel"] > 3.0
    # A close-up needs every texel; a proxy surface and a shot without a camera say
    # nothing about what renders.
    close = scene_resolution(_camera_shot(tmp_path / "close.usda", layer, distances=[d / 8]),
                             (40, 40))
    assert close["resolution"] is None and close["texels_per_pixel"] < 1
    proxy = scene_resolution(_camera_shot(tmp_path / "proxy.usda", layer, distances=[d],
                                          purpose="proxy"), (40, 40))
    assert proxy["surfaces"] == 0 and proxy["resolution"] is None
    times = np.linspace(0.2, 0.35, 4)
    none = scene_resolution(shot(tmp_path / "nocam.usda", layer, times), (40, 40))
    assert none["reason"] == "no camera" and none["resolution"] is None


def test_the_cameras_see_instances_where_they_are_and_not_hidden_surfaces(tmp_path):
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    from pipeline.core.usd_stage import DEFAULT_IMAGE_WIDTH
    from pipeline.publish.trim import scene_resolution

    make_truth("rusting", (40, 40), seed=1).write(tmp_path / "model")
    layer = publish(tmp_path / "model", "wall", tmp_path / "assets")
    d = DEFAULT_IMAGE_WIDTH * 50.0 / 36.0 / 10.0  # the plane at d: 4 texels per pixel
    path = _camera_shot(tmp_path / "props.usda", layer, distances=[d])
    stage = Usd.Stage.Open(str(path))
    # The plane, hidden, right in front of the camera (8 x closer: half a texel per
    # pixel) says nothing: it does not render.
    plane = UsdGeom.Mesh(stage.GetPrimAtPath("/plane"))
    plane.AddTranslateOp().Set(Gf.Vec3d(0, 0, d - d / 8))
    plane.MakeInvisible()
    # Its copy as a PointInstancer's prototype, drawn at twice and half the distance:
    # the near instance (2 texels per pixel) decides, not the prototype where it is
    # defined (at d, 4).
    props = UsdGeom.PointInstancer.Define(stage, "/props")
    proto = stage.DefinePrim("/props/Prototypes/plane")
    proto.GetReferences().AddInternalReference("/plane")
    UsdGeom.Imageable(proto).GetVisibilityAttr().Set(UsdGeom.Tokens.inherited)
    proto.GetAttribute("xformOpOrder").Set(Vt.TokenArray([]))
    props.CreatePrototypesRel().SetTargets([proto.GetPath()])
    props.CreateProtoIndicesAttr([0, 0])
    props.CreatePositionsAttr([(0, 0, -d), (0, 0, d / 2)])
    UsdGeom.PrimvarsAPI(props).CreatePrimvar("staf_timeOffset", Sdf.ValueTypeNames.FloatArray,
                                             UsdGeom.Tokens.vertex).Set([0.0, 0.1])
    stage.GetRootLayer().Save()
    estimate = scene_resolution(path, (40, 40))
    assert estimate["surfaces"] == 1
    assert estimate["texels_per_pixel"] == pytest.approx(2.0, rel=1e-6)
    assert estimate["resolution"] == 20


def test_trim_without_resolution_uses_the_cameras(tmp_path):
    from pipeline.core.usd_stage import DEFAULT_IMAGE_WIDTH

    make_truth("rusting", (40, 40), seed=1).write(tmp_path / "model")
    full = publish(tmp_path / "model", "wall", tmp_path / "assets")
    d = DEFAULT_IMAGE_WIDTH * 50.0 / 36.0 / 10.0
    scene = _camera_shot(tmp_path / "far.usda", full.parent.parent / "wall.usda",
                         distances=[d, d])
    trimmed = trim(full, scene)
    assert read_asset(trimmed).A.shape[:2] == (10, 10)
    report = json.loads((trimmed.parent / "report.json").read_text())["trim"]
    assert report["downsampled_by"] == 4
    assert report["resolution_from_cameras"]["texels_per_pixel"] == pytest.approx(4.0)
    # Given, --resolution wins over the cameras.
    kept = trim(full, scene, resolution=40)
    assert read_asset(kept).A.shape[:2] == (40, 40)
    assert json.loads((kept.parent / "report.json").read_text())["trim"][
        "resolution_from_cameras"] is None
