"""USD shots and published assets rendered by Mitsuba (and GLSL): `staf render`."""

import json
import shutil

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

import pipeline.publish  # noqa: F401
from pipeline.core.brdf import rho_normalized
from pipeline.core.errors import InputError
from pipeline.core.exr import read_exr, read_exr_channels
from pipeline.core.shading.usd_material import read_asset
from pipeline.core.synthetic import make_truth, static_sample
from pipeline.render.usd_scene import read_scene

ROWS, COLS = 12, 16


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    from pipeline.publish.asset import publish

    root = tmp_path_factory.mktemp("assets")
    model = make_truth("rusting", (ROWS, COLS), seed=3)  # non-monotonic Kd phi, textured
    model.write(root / "model")
    layer = publish(root / "model", "rust", root / "published")
    # What the renderers must show exactly is the asset as published (its textures'
    # encodings are checked against the model in tests/publish/test_encoding.py).
    return layer, read_asset(layer)


def _flat_shot(tmp_path, asset_layer, wi):
    """The asset's material on a plane at z = 0 filling an orthographic view; t = code / 10."""
    stage = Usd.Stage.CreateNew(str(tmp_path / "flat.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    ref = stage.DefinePrim("/World/asset")
    ref.GetReferences().AddReference(str(asset_layer))
    material = UsdShade.Material(stage.GetPrimAtPath("/World/asset/mtl/STAF"))
    t = material.CreateInput("staf:time", Sdf.ValueTypeNames.Float)
    t.Set(-10.0, -100.0)
    t.Set(10.0, 100.0)  # linear in between (USD holds the ends): code c -> time c / 10
    h = ROWS / COLS
    mesh = UsdGeom.Mesh.Define(stage, "/World/plane")
    mesh.CreatePointsAttr([(-1, -h, 0), (1, -h, 0), (1, h, 0), (-1, h, 0)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set(
        [(0, 0), (1, 0), (1, 1), (0, 1)])
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    cam = UsdGeom.Camera.Define(stage, "/World/cam")
    cam.CreateProjectionAttr(UsdGeom.Tokens.orthographic)
    cam.CreateHorizontalApertureAttr(20.0)  # 2 scene units wide
    cam.CreateVerticalApertureAttr(20.0 * h)
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 5))
    sun = UsdLux.DistantLight.Define(stage, "/World/sun")
    # A frame whose -z is the direction of travel -wi.
    z = np.asarray(wi, float)
    x = np.cross([0, 1.0, 0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = x, y, z
    sun.AddTransformOp().Set(Gf.Matrix4d(*m.ravel().tolist()))
    sun.CreateIntensityAttr(1.0)
    sun.CreateNormalizeAttr(True)  # UsdLux: the intensity is then the illuminance
    stage.GetRootLayer().Save()
    return stage


@pytest.mark.parametrize("code", [-2.0, 4.5, 13.0])
def test_a_usd_shot_renders_the_exact_brdf_with_the_time_the_stage_drives(asset, tmp_path,
                                                                           code):
    """USD -> Mitsuba end to end: camera orientation, st orientation, material binding and
    ``inputs:staf:time`` from the stage. Nearest texel lookups and texel-sized pixels
    under a delta light leave no Monte Carlo noise: float32 rounding."""
    from pipeline.render.mitsuba_scene import MitsubaScene

    layer, model = asset
    wi = np.array([np.sin(np.radians(35)), 0.2, np.cos(np.radians(35))])
    wi /= np.linalg.norm(wi)
    desc = read_scene(_flat_shot(tmp_path, layer, wi), code)
    scene = MitsubaScene(desc, (COLS, ROWS), spp=4, texture_filter="nearest")
    image = scene.render(code)
    t = code / 10.0
    p = model.evaluate(t)
    wo = np.broadcast_to([0.0, 0.0, 1.0], (ROWS, COLS, 3))
    exact = rho_normalized(p[..., :3], p[..., 3], p[..., 4], np.broadcast_to(wi, wo.shape),
                           wo) / np.pi * wi[2]
    np.testing.assert_allclose(image[..., :3], exact, rtol=1e-4, atol=1e-6)
    assert np.abs(image[..., :3][:, ::-1] - exact).max() > 1e-3  # a mirror image fails
    assert np.abs(image[..., :3][::-1] - exact).max() > 1e-3  # so does a flip


def test_the_dome_follows_usds_latlong_orientation(tmp_path):
    """OpenEXR latlong: longitude pi/2 (a quarter of the way in from the left edge) is +x."""
    from pipeline.core.exr import write_exr
    from pipeline.render.mitsuba_scene import MitsubaScene

    sky = np.full((32, 64, 3), 0.1, np.float32)
    sky[14:18, 14:18] = 10.0  # around u = 0.25, v = 0.5: +x on the horizon
    write_exr(tmp_path / "sky.exr", {c: sky[..., k] for k, c in enumerate("RGB")})
    stage = Usd.Stage.CreateNew(str(tmp_path / "dome.usda"))
    dome = UsdLux.DomeLight.Define(stage, "/dome")
    dome.CreateTextureFileAttr(Sdf.AssetPath("./sky.exr"))
    for name, angle in (("px", -90.0), ("nx", 90.0)):  # the camera's -z turned to +x / -x
        cam = UsdGeom.Camera.Define(stage, f"/{name}")
        cam.CreateFocalLengthAttr(200.0)
        cam.AddRotateYOp().Set(angle)
    stage.GetRootLayer().Save()
    seen = {}
    for name in ("px", "nx"):
        image = MitsubaScene(read_scene(stage, camera=f"/{name}"), (8, 8), spp=4).render(0)
        seen[name] = image[3:5, 3:5, 0].mean()
    assert seen["px"] > 5.0 and seen["nx"] == pytest.approx(0.1, rel=1e-3)


@pytest.mark.parametrize("light", ["RectLight", "DiskLight"])
def test_area_lights_emit_along_their_minus_z(tmp_path, light):
    from pipeline.render.mitsuba_scene import MitsubaScene

    stage = Usd.Stage.CreateNew(str(tmp_path / "area.usda"))
    ground = UsdGeom.Mesh.Define(stage, "/ground")
    ground.CreatePointsAttr([(-5, 0, 5), (5, 0, 5), (5, 0, -5), (-5, 0, -5)])
    ground.CreateFaceVertexCountsAttr([4])
    ground.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    cam = UsdGeom.Camera.Define(stage, "/cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 1.5, 0))  # under the lamp, looking down
    cam.AddRotateXOp().Set(-90.0)
    lamp = getattr(UsdLux, light).Define(stage, "/lamp")
    op = lamp.AddTranslateOp()
    op.Set(Gf.Vec3d(0, 2, 0))
    rotate = lamp.AddRotateXOp()
    rotate.Set(-90.0)  # -z turned to -y: facing the ground
    lamp.CreateIntensityAttr(5.0)
    lit = MitsubaScene(read_scene(stage), (16, 16), spp=16).render(0)[..., 0].mean()
    rotate.Set(90.0)  # facing the sky: the ground stays dark
    dark = MitsubaScene(read_scene(stage), (16, 16), spp=16).render(0)[..., 0].mean()
    assert lit > 0.05 and dark == 0.0


def test_render_of_an_asset_writes_frames_png_contact_sheet_animation_and_report(asset,
                                                                                 tmp_path):
    from PIL import Image

    from pipeline.core.color import display_image
    from pipeline.render.shot import render, rendered_frames

    layer, _ = asset
    out = tmp_path / "frames"
    report = render(layer, out, [0.0, 0.5, 1.0], spp=4, resolution=(48, 32))
    assert [f["staf_time"]["/Lookdev/Asset/mtl/STAF"] for f in report["frames"]] == \
        [0.0, 0.5, 1.0]
    names = sorted(p.name for p in out.iterdir())
    # Named by time code, as usdrecord names them: one decimal, as the times need.
    stems = ["frame_0000.0", "frame_0000.5", "frame_0001.0"]
    assert names == ["animation.gif", "contact_sheet.png", *[
        f"{stem}.{e}" for stem in stems for e in ("exr", "png")],
        "lookdev.usda", "lookdev_sky.exr", "render.json"]
    assert json.loads((out / "render.json").read_text())["resolution"] == [48, 32]
    assert rendered_frames(out) == [out / f"{stem}.exr" for stem in stems]
    frames = [read_exr_channels(out / f"{stem}.exr", tuple("RGBA")) for stem in stems]
    assert frames[0].shape == (32, 48, 4) and all(np.isfinite(f).all() for f in frames)
    assert np.abs(frames[0] - frames[2]).mean() > 1e-3  # the material changed with time
    png = np.asarray(Image.open(out / "frame_0000.5.png"))
    np.testing.assert_array_equal(png, display_image(frames[1][..., :3]))
    with Image.open(out / "animation.gif") as gif:
        assert gif.n_frames == 3
    assert read_exr(out / "frame_0001.0.exr")["A"].max() == pytest.approx(1.0)
    assert not list(tmp_path.glob(".frames.staging-*"))
    (out / "notes.txt").write_text("mine")
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    with pytest.raises(InputError, match=r"frames: output folder exists and is not empty "
                                         r"\(pass --overwrite\)"):
        render(layer, out, [0.25], spp=1, resolution=(48, 32))
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before
    # A shorter render replaces it; the folder's other files stay.
    render(layer, out, [0.25], spp=1, resolution=(48, 32), overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == [
        "frame_0000.25.exr", "frame_0000.25.png", "lookdev.usda", "lookdev_sky.exr",
        "notes.txt", "render.json"]


def test_a_failed_render_leaves_the_output_as_it_was(asset, tmp_path):
    from pipeline.render.shot import render

    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("earlier work")
    stage = Usd.Stage.CreateNew(str(tmp_path / "bad.usda"))
    UsdGeom.Camera.Define(stage, "/cam")
    mesh = UsdGeom.Mesh.Define(stage, "/bad")
    mesh.CreatePointsAttr([(0, 0, 0)])
    mesh.CreateFaceVertexCountsAttr([3])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2])
    stage.GetRootLayer().Save()
    with pytest.raises(InputError, match="/bad: a face vertex index is outside"):
        render(tmp_path / "bad.usda", out, [0.0], spp=1, resolution=(8, 8), overwrite=True)
    with pytest.raises(InputError, match="no such USD file"):
        render(tmp_path / "nothing.usda", out, [0.0], overwrite=True)
    (tmp_path / "junk.usda").write_text("#usda 1.0\nthis is not usd {")
    with pytest.raises(InputError, match=r"junk\.usda: cannot open as USD"):
        render(tmp_path / "junk.usda", out, [0.0], overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    assert not [p for p in tmp_path.iterdir() if "staging" in p.name]


def test_animated_transforms_rebuild_the_scene_per_frame(tmp_path):
    from pipeline.render.shot import render

    stage = Usd.Stage.CreateNew(str(tmp_path / "move.usda"))
    cam = UsdGeom.Camera.Define(stage, "/cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 6))
    ball = UsdGeom.Sphere.Define(stage, "/ball")
    op = ball.AddTranslateOp()
    op.Set(Gf.Vec3d(-0.5, 0, 0), 0.0)
    op.Set(Gf.Vec3d(0.5, 0, 0), 1.0)
    UsdLux.DomeLight.Define(stage, "/dome")
    stage.GetRootLayer().Save()
    report = render(tmp_path / "move.usda", tmp_path / "out", [0.0, 1.0], spp=4,
                    resolution=(32, 32))
    assert report["animated_scene"]
    # The grey sphere is darker than the white dome behind it.
    a, b = (read_exr(tmp_path / "out" / f"frame_{i:04d}.exr")["R"] < 0.5 for i in range(2))
    cols = np.arange(32)
    assert (a.sum(0) * cols).sum() / a.sum() < (b.sum(0) * cols).sum() / b.sum() - 3


@pytest.mark.parametrize("sigma", [0.05, 0.1, 0.2])
def test_storm_glsl_and_mitsuba_agree_on_the_lookdev_sphere(tmp_path, sigma):
    """Must show: Storm and the GLSL renderer within 2% of Mitsuba on average (p95 within
    5%) on a uniform asset; the exact BRDF at each pixel's mean point is as close, so what
    is left is pixel footprint and Monte Carlo noise. Storm with none of the project's files
    renders the portable network as its lobe predicts per pixel."""
    assert shutil.which("Xvfb"), "Xvfb is not installed (make's set-up installs it as root)"
    from pipeline.publish.asset import publish
    from pipeline.render.crosscheck import crosscheck

    p = np.zeros((2, 2, 5))
    p[..., :3], p[..., 3], p[..., 4] = 0.5, 1.0, sigma
    static_sample(p).write(tmp_path / "model")
    layer = publish(tmp_path / "model", "uniform", tmp_path / "assets")
    report = crosscheck(layer, tmp_path / "cc", [0.5], resolution=(96, 96))
    [row] = report["times"]
    print(sigma, {k: row[k] for k in ("glsl", "storm", "storm_portable", "exact",
                                      "portable_lobe")})
    assert row["pixels"] > 3000
    for name in ("glsl", "storm", "exact"):
        assert abs(row[name]["mean_ratio"] - 1) < 0.02, (name, row[name])
        assert row[name]["mean"] < 0.02 and row[name]["p95"] < 0.05, (name, row[name])
    portable, lobe = row["storm_portable"], row["portable_lobe"]
    assert abs(portable["mean_ratio"] - lobe["mean_ratio"]) < 0.01, (portable, lobe)
    assert abs(portable["mean"] - lobe["mean"]) < 0.01, (portable, lobe)
    assert report["renderers"]["storm_portable"]["network"].startswith("portable")
    assert report["renderers"]["storm"]["renderer"].startswith("storm (OpenUSD 26.")
    assert (tmp_path / "cc" / "crosscheck.json").is_file()


def test_staf_render_command_line(asset, tmp_path):
    import subprocess
    import sys

    def run(*args):
        return subprocess.run([sys.executable, "-m", "pipeline", "render", *map(str, args)],
                              capture_output=True, text=True, timeout=300)

    layer, _ = asset
    out = tmp_path / "frames"
    done = run(layer.parent, "--frames", "0:1:0.5", "--res", "40x30", "--spp", "2", "--out",
               out, "--json")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert [f["time_code"] for f in report["frames"]] == [0.0, 0.5, 1.0]
    assert (out / "contact_sheet.png").is_file() and (out / "animation.gif").is_file()
    one = run(layer, "--time", "0.25", "--res", "40x30", "--spp", "2", "--out", tmp_path / "one")
    assert one.returncode == 0 and "rendered 1 frames" in one.stdout
    assert not (tmp_path / "one" / "contact_sheet.png").exists()
    for bad, message, code in ((["--res", "40by30"], "--res", 2), (["--frames", "1:0"],
                                                                   "A <= B", 1),
                               (["--view", "Nope"], "no view 'Nope'", 1)):
        res = run(layer, *bad, "--out", tmp_path / "bad")
        assert res.returncode == code and message in res.stderr, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "bad").exists()


def test_without_llvm_mitsuba_falls_back_to_scalar_with_a_warning(asset, tmp_path):
    """DrJit finds LLVM through DRJIT_LIBLLVM_PATH: pointing it nowhere is a machine
    without libllvm19."""
    import os
    import subprocess
    import sys

    layer, _ = asset
    env = {**os.environ, "DRJIT_LIBLLVM_PATH": str(tmp_path / "no" / "libLLVM.so")}
    done = subprocess.run([sys.executable, "-m", "pipeline", "render", layer, "--time", "0.5",
                           "--res", "6x4", "--spp", "1", "--out", tmp_path / "out"],
                          capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr
    assert "staf: warning: Mitsuba's llvm_ad_rgb variant is unavailable" in done.stderr
    report = json.loads((tmp_path / "out" / "render.json").read_text())
    assert report["renderer"] == "mitsuba scalar_rgb"
    assert np.isfinite(read_exr(tmp_path / "out" / "frame_0000.5.exr")["R"]).all()


def test_the_scalar_fallback_renders_the_exact_brdf_too(tmp_path):
    """The USD flat-plane check above, run again in a process without LLVM."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "DRJIT_LIBLLVM_PATH": str(tmp_path / "no" / "libLLVM.so")}
    test = f"{__file__}::test_a_usd_shot_renders_the_exact_brdf_with_the_time_the_stage_drives"
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           f"{test}[4.5]", "--basetemp", str(tmp_path / "run")],
                          capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 0, done.stdout[-2000:]
    assert "1 passed" in done.stdout


def test_a_shot_renders_its_own_frame_range_and_says_when_its_light_leaves_it_black(
        asset, tmp_path):
    """Without time codes a shot renders its own range, one frame per time code (before:
    t = 0, 0.5, 1, three identical frames of a shot authored over 1001-1004). A sun
    written as a TD might (intensity 3, angle 0.53, normalize off: the intensity is the
    sun disk's radiance) gives ~1e-4 of the light: the report and stderr say so and name
    the near-black frames; lit as UsdLux means (normalize on), no warning."""
    import subprocess
    import sys

    from pipeline.render.shot import render

    layer, _ = asset
    stage = _flat_shot(tmp_path, layer, [0.0, 0.0, 1.0])
    stage.SetStartTimeCode(1001)
    stage.SetEndTimeCode(1004)
    sun = UsdLux.DistantLight(stage.GetPrimAtPath("/World/sun"))
    sun.GetIntensityAttr().Set(3.0)
    sun.GetNormalizeAttr().Set(False)
    sun.CreateAngleAttr(0.53)
    stage.GetRootLayer().Save()
    shot = tmp_path / "flat.usda"
    report = render(shot, tmp_path / "dim", None, spp=2, resolution=(16, 12))
    assert [f["time_code"] for f in report["frames"]] == [1001.0, 1002.0, 1003.0, 1004.0]
    dim = [w for w in report["warnings"] if "/World/sun: gives an illuminance of" in w]
    assert len(dim) == 1 and "normalize off" in dim[0], report["warnings"]
    black = [w for w in report["warnings"] if "near black" in w and "frames" in w]
    assert black == [w for w in black if w.startswith(  # one warning for the four frames
        "4 of 4 frames are near black (time codes 1001 to 1004;")] and len(black) == 1, black
    done = subprocess.run([sys.executable, "-m", "pipeline", "render", str(shot), "--out",
                           str(tmp_path / "cli"), "--spp", "1", "--res", "16x12"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and "rendered 4 frames" in done.stdout, done.stderr
    assert "staf: warning: /World/sun: gives an illuminance of" in done.stderr

    sun.GetIntensityAttr().Set(1.0)
    sun.GetNormalizeAttr().Set(True)  # UsdLux: the illuminance is the intensity
    stage.GetRootLayer().Save()
    report = render(shot, tmp_path / "lit", None, spp=2, resolution=(16, 12))
    assert not [w for w in report["warnings"] if "illuminance" in w or "near black" in w]
    # Frames are named by their time code (before: frame_0000..frame_0003).
    assert sorted(p.name for p in (tmp_path / "lit").glob("frame_*.exr")) == [
        f"frame_{code}.exr" for code in range(1001, 1005)]

    stage.GetRootLayer().ClearStartTimeCode()
    stage.GetRootLayer().ClearEndTimeCode()
    stage.GetRootLayer().Save()
    report = render(shot, tmp_path / "still", None, spp=2, resolution=(16, 12))
    assert [f["time_code"] for f in report["frames"]] == [0.0]
    assert any("authors no frame range" in w for w in report["warnings"])
    report = render(layer, tmp_path / "asset", None, spp=2, resolution=(16, 12))
    assert [f["time_code"] for f in report["frames"]] == [0.0, 0.5, 1.0]  # lookdev times


def test_a_shot_with_nothing_to_draw_is_not_called_too_dark(asset, tmp_path):
    """A shot referencing the asset's material but no geometry renders black: it says
    there is nothing visible, not that its lights are too dim (before: both)."""
    from pipeline.render.shot import render

    layer, _ = asset
    stage = Usd.Stage.CreateNew(str(tmp_path / "empty.usda"))
    stage.DefinePrim("/World/Rock").GetReferences().AddReference(str(layer))
    UsdGeom.Camera.Define(stage, "/World/cam").AddTranslateOp().Set(Gf.Vec3d(0, 0, 3))
    UsdLux.DistantLight.Define(stage, "/World/sun").CreateNormalizeAttr(True)
    stage.GetRootLayer().Save()
    report = render(tmp_path / "empty.usda", tmp_path / "out", [0.0], spp=1,
                    resolution=(8, 6))
    assert any(w.endswith("nothing visible to render") for w in report["warnings"])
    assert not [w for w in report["warnings"] if "near black" in w], report["warnings"]


def test_frames_are_named_by_time_code_as_usdrecord_names_them(tmp_path):
    """usdrecord's ``####`` and ``####.###`` placeholders: zero-padded to four digits, as
    many decimals as the sequence needs; a time code given twice is refused before
    anything renders (the two frames would share a file)."""
    from pipeline.render.shot import frame_names, render

    assert frame_names([1.0, 2.0, 24.0]) == ["frame_0001", "frame_0002", "frame_0024"]
    assert frame_names([1001.0]) == ["frame_1001"]
    assert frame_names([0.0, 0.5, 1.0]) == ["frame_0000.0", "frame_0000.5", "frame_0001.0"]
    assert frame_names([0.0, 0.25]) == ["frame_0000.00", "frame_0000.25"]
    assert frame_names([-2.0, -1.0, 0.0]) == ["frame_-002", "frame_-001", "frame_0000"]
    assert frame_names([0.1 + 0.2]) == ["frame_0000.3"]  # binary noise is not a decimal
    assert frame_names([1 / 3]) == ["frame_0000.333333"]  # at most six decimals
    with pytest.raises(InputError, match="time code 1 is given twice"):
        frame_names([1.0, 2.0, 1.0])
    with pytest.raises(InputError, match=r"time code 0\.5 is given twice"):
        render(tmp_path / "nothing.usda", tmp_path / "out", [0.5, 0.5])
    assert not (tmp_path / "out").exists()
