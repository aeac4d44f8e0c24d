"""Per-prim and per-vertex time: primvars:staf_timeScale / staf_timeOffset in every renderer.

The network's geompropvalue nodes (Storm, MaterialX GLSL) and the Mitsuba BSDF's shape
attributes give each shading point the time ``t' = timeScale t + timeOffset``; the
board seen head-on at 4 pixels per texel must show the model at ``t'``, not at ``t``.
"""

import numpy as np
import pytest

import pipeline.publish  # noqa: F401  (registers the schema plugin)
from pipeline.core.errors import InputError, StafError
from pipeline.core.exr import read_exr_channels
from pipeline.core.shading.usd_material import read_asset
from pipeline.core.synthetic import make_truth
from pipeline.publish.asset import publish
from pipeline.render.texel_check import board_shot, interpolated_parameters, interpolated_radiance

ROWS, COLS, K = 16, 24, 4
TIMES = (0.0, 0.5, 1.0)
SCALE, OFFSET = 0.5, 0.3
RAMP = 0.5  # per-vertex timeOffset: 0 at the board's left edge, RAMP at its right


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    root = tmp_path_factory.mktemp("primvars")
    model = make_truth("rusting", (ROWS, COLS), seed=3)
    model.write(root / "model")
    layer = publish(root / "model", "rust", root / "assets")
    # What the renderers must show exactly is the asset as published (its textures'
    # encodings are checked against the model in tests/publish/test_encoding.py).
    return layer, read_asset(layer)


def _with_primvars(shot, prim_path, *, scale=None, offset=None, ramp=None):
    """Author the time primvars on ``prim_path`` of ``shot``: constant ``scale`` and
    ``offset``, or a per-vertex ``ramp`` of timeOffset along the board's x."""
    from pxr import Sdf, Usd, UsdGeom

    stage = Usd.Stage.Open(str(shot))
    prim = stage.GetPrimAtPath(prim_path)
    api = UsdGeom.PrimvarsAPI(prim)
    for name, value in (("staf_timeScale", scale), ("staf_timeOffset", offset)):
        if value is not None:
            api.CreatePrimvar(name, Sdf.ValueTypeNames.Float,
                              UsdGeom.Tokens.constant).Set(float(value))
    if ramp is not None:
        xs = np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get())[:, 0]
        values = ramp * (xs - xs.min()) / np.ptp(xs)
        api.CreatePrimvar("staf_timeOffset", Sdf.ValueTypeNames.FloatArray,
                          UsdGeom.Tokens.vertex).Set(values.astype(np.float32).tolist())
    stage.GetRootLayer().Save()
    return shot


def _columns(fn, t_of_column):
    """``fn(t)`` (a ``(k H, k W, C)`` image) taken column by column at each column's time."""
    return np.stack([fn(t)[:, j] for j, t in enumerate(t_of_column)], 1)


def _ramp_times(t):
    u = (np.arange(K * COLS) + 0.5) / (K * COLS)  # pixel centres across the board
    return t + RAMP * u


def _render(shot, renderer, tmp_path, *, width=K * COLS):
    from pipeline.render.shot import render, rendered_frames

    out = tmp_path / renderer
    render(shot, out, list(TIMES), renderer=renderer, spp=16, resolution=(width, K * ROWS))
    return [read_exr_channels(f, tuple("RGB")) for f in rendered_frames(out)]


def _relative(image, expected):
    return float(np.abs(image - expected).mean() / np.abs(expected).mean())


@pytest.mark.parametrize("renderer", ["mitsuba", "storm", "glsl"])
def test_a_prims_constant_time_primvars_move_its_time(asset, tmp_path, renderer):
    """Lit, through each renderer: within 1% of the model at t' and far from it at t
    (the board's pixels filter the factor maps as every renderer does: bilinear)."""
    layer, model = asset
    shot = _with_primvars(board_shot(layer, tmp_path / "shot.usda", (ROWS, COLS), TIMES),
                          "/Check/Board", scale=SCALE, offset=OFFSET)
    for t, image in zip(TIMES, _render(shot, renderer, tmp_path), strict=True):
        expected = interpolated_radiance(model, SCALE * t + OFFSET, K)
        assert _relative(image, expected) < 0.01, (renderer, t)
        assert _relative(image, interpolated_radiance(model, t, K)) > 0.02, (renderer, t)


@pytest.mark.parametrize("renderer", ["mitsuba", "storm"])
def test_a_per_vertex_time_offset_ramp_moves_time_across_the_mesh(asset, tmp_path, renderer):
    """A painted exposure: timeOffset interpolated over the board, so every column of
    pixels shows the model at its own t' = t + ramp(u)."""
    layer, model = asset
    shot = _with_primvars(board_shot(layer, tmp_path / "shot.usda", (ROWS, COLS), TIMES),
                          "/Check/Board", ramp=RAMP)
    for t, image in zip(TIMES, _render(shot, renderer, tmp_path), strict=True):
        expected = _columns(lambda tc: interpolated_radiance(model, tc, K), _ramp_times(t))
        assert _relative(image, expected) < 0.01, (renderer, t)
        assert _relative(image, interpolated_radiance(model, t, K)) > 0.02, (renderer, t)


def test_storm_reads_the_primvars_through_the_network_to_half_float_precision(asset, tmp_path):
    """Unlit, each group's staf_image output as Storm compiles the library network:
    the parameters at t' per pixel (constant, then the per-vertex ramp)."""
    import sys
    from pathlib import Path

    from pipeline.render.storm import StormRenderer

    sys.path.insert(0, str(Path(__file__).parent))
    from test_storm import GROUPS, _unlit_shots

    layer, model = asset
    shots = _unlit_shots(tmp_path, layer, "{ 0: 0, 5: 0.5, 10: 1 }")
    with StormRenderer() as storm:
        for group, (path, channels) in shots.items():
            for case, primvars, times_of in (
                    ("constant", {"scale": SCALE, "offset": OFFSET},
                     lambda t: np.full(K * COLS, SCALE * t + OFFSET)),
                    ("ramp", {"ramp": RAMP}, _ramp_times)):
                shot = tmp_path / f"{group}_{case}.usda"  # a new file: Storm keeps stages
                shot.write_bytes(path.read_bytes())
                _with_primvars(shot, "/World/Board", **primvars)
                for code, t in ((0.0, 0.0), (5.0, 0.5), (10.0, 1.0)):
                    got = storm.render(shot, "/World/Camera", (K * COLS, K * ROWS),
                                       code)[..., :channels]
                    expected = _columns(lambda tc: interpolated_parameters(model, tc, K),
                                        times_of(t))[..., GROUPS[group]]
                    tolerance = 2.0**-10 * np.abs(expected).max() + 1e-4  # half floats
                    np.testing.assert_allclose(got, expected, rtol=0, atol=tolerance)
        assert not storm.warnings


def test_the_glsl_path_refuses_a_time_that_varies_over_a_mesh(asset, tmp_path):
    layer, _ = asset
    shot = _with_primvars(board_shot(layer, tmp_path / "shot.usda", (ROWS, COLS), TIMES),
                          "/Check/Board", ramp=RAMP)
    with pytest.raises(StafError, match="staf_timeOffset varies over the mesh"):
        _render(shot, "glsl", tmp_path)


def test_the_scene_reader_takes_inherited_scalar_and_sphere_primvars(asset, tmp_path):
    from pxr import Sdf, Usd, UsdGeom

    from pipeline.core.usd_stage import open_stage
    from pipeline.render.usd_scene import read_scene

    layer, _ = asset
    shot = board_shot(layer, tmp_path / "shot.usda", (ROWS, COLS), TIMES)
    stage = Usd.Stage.Open(str(shot))
    # Constant on the parent: inherited by the board, as renderers read it.
    UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/Check")).CreatePrimvar(
        "staf_timeScale", Sdf.ValueTypeNames.Float, UsdGeom.Tokens.constant).Set(2.0)
    ball = UsdGeom.Sphere.Define(stage, "/Check/Ball")
    UsdGeom.PrimvarsAPI(ball).CreatePrimvar(
        "staf_timeOffset", Sdf.ValueTypeNames.Float, UsdGeom.Tokens.constant).Set(-0.25)
    stage.GetRootLayer().Save()
    scene = read_scene(open_stage(shot))
    (board,) = scene.meshes
    np.testing.assert_array_equal(board.time_scale, 2.0)
    assert board.time_offset is None
    (sphere,) = scene.spheres
    assert (sphere.time_scale, sphere.time_offset) == (2.0, -0.25)
    # A NaN is refused, naming the prim.
    stage = Usd.Stage.Open(str(shot))
    UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/Check/Board")).CreatePrimvar(
        "staf_timeOffset", Sdf.ValueTypeNames.Float, UsdGeom.Tokens.constant).Set(np.nan)
    stage.GetRootLayer().Save()
    with pytest.raises(InputError, match=r"/Check/Board.*staf_timeOffset holds NaN"):
        read_scene(open_stage(shot))


def test_staf_eval_takes_a_time_scale_and_offset(asset, tmp_path, capsys):
    import json

    from pipeline.cli import main

    layer, _ = asset
    assert main(["eval", str(layer), "--time", "0.8", "--time-scale", "0.5",
                 "--time-offset", "0.3", "--out", str(tmp_path / "a.exr"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["effective_time"] == pytest.approx(0.7)
    assert main(["eval", str(layer), "--time", "0.7", "--out", str(tmp_path / "b.exr")]) == 0
    assert (tmp_path / "a.exr").read_bytes() == (tmp_path / "b.exr").read_bytes()
    capsys.readouterr()
    with pytest.raises(SystemExit) as usage:  # a bound of the parser: a usage error
        main(["eval", str(layer), "--time", "1", "--time-scale", "inf",
              "--out", str(tmp_path / "c.exr")])
    assert usage.value.code == 2
    assert "--time-scale: expected a finite number, got 'inf'" in capsys.readouterr().err


def _instanced_board(shot, offsets, *, scale=0.45, spacing=1.0):
    """The board of ``shot`` made the prototype of a PointInstancer: one instance per
    value of ``offsets`` (its per-instance staf_timeOffset) in a row along x."""
    from pxr import Gf, Sdf, Usd, UsdGeom

    stage = Usd.Stage.Open(str(shot))
    layer = stage.GetRootLayer()
    instancer = UsdGeom.PointInstancer.Define(stage, "/Check/Props")
    stage.DefinePrim("/Check/Props/Prototypes", "Scope")
    Sdf.CopySpec(layer, "/Check/Board", layer, "/Check/Props/Prototypes/Board")
    stage.RemovePrim("/Check/Board")
    instancer.CreatePrototypesRel().SetTargets(["/Check/Props/Prototypes/Board"])
    n = len(offsets)
    instancer.CreateProtoIndicesAttr([0] * n)
    xs = (np.arange(n) - (n - 1) / 2) * spacing
    instancer.CreatePositionsAttr([Gf.Vec3f(float(x), 0, 0) for x in xs])
    instancer.CreateScalesAttr([Gf.Vec3f(scale, scale, 1)] * n)
    UsdGeom.PrimvarsAPI(instancer).CreatePrimvar(
        "staf_timeOffset", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex).Set(
        [float(o) for o in offsets])
    layer.Save()
    return shot, xs


def test_the_scene_reader_expands_a_point_instancer_with_its_instances_time(asset, tmp_path):
    from pipeline.core.usd_stage import open_stage
    from pipeline.render.usd_scene import read_scene

    layer, _ = asset
    shot, xs = _instanced_board(board_shot(layer, tmp_path / "shot.usda", (ROWS, COLS), TIMES),
                                [0.0, 0.2, 0.4])
    scene = read_scene(open_stage(shot))
    assert len(scene.meshes) == 3  # the prototype itself is not drawn
    for mesh, x, offset in zip(scene.meshes, xs, (0.0, 0.2, 0.4), strict=True):
        np.testing.assert_allclose(mesh.positions[:, 0].mean(), x, atol=1e-6)
        np.testing.assert_array_equal(mesh.time_offset, np.float32(offset))
        assert mesh.time_scale is None and mesh.path.startswith("/Check/Props[")


@pytest.mark.parametrize("renderer", ["mitsuba", "storm"])
def test_each_instance_of_a_point_instancer_shows_its_own_time(asset, tmp_path, renderer):
    """Three full-size instances of the board side by side, offsets 0, 0.3, 0.6, seen
    by a camera three boards wide at 4 px per texel: each third of the frame is the
    model at its instance's t + offset (within 1%), not at another's."""
    from pxr import Gf, Usd, UsdGeom

    layer, model = asset
    offsets = (0.0, 0.3, 0.6)
    shot, _ = _instanced_board(board_shot(layer, tmp_path / "shot.usda", (ROWS, COLS),
                                          TIMES), offsets, scale=1.0, spacing=2.0)
    stage = Usd.Stage.Open(str(shot))
    camera = UsdGeom.Camera(stage.GetPrimAtPath("/Check/Camera"))
    camera.GetHorizontalApertureAttr().Set(3 * camera.GetHorizontalApertureAttr().Get())
    # Ten times further: Storm shades an orthographic view with the view vector from the
    # camera's position, which is 1.4 degrees off for the side instances at 80 units.
    camera.GetPrim().GetAttribute("xformOp:translate").Set(Gf.Vec3d(0, 0, 800))
    camera.GetClippingRangeAttr().Set(Gf.Vec2f(1.0, 2000.0))
    stage.GetRootLayer().Save()
    frames = _render(shot, renderer, tmp_path, width=3 * K * COLS)
    for t, image in zip(TIMES, frames, strict=True):
        for i, offset in enumerate(offsets):
            part = image[:, i * K * COLS:(i + 1) * K * COLS]
            assert _relative(part, interpolated_radiance(model, t + offset, K)) < 0.01, \
                (renderer, t, i)
            other = offsets[(i + 1) % 3]
            assert _relative(part, interpolated_radiance(model, t + other, K)) > 0.02, \
                (renderer, t, i)


def test_staf_scatter_writes_a_shot_of_instances_each_at_its_own_time(asset, tmp_path, capsys):
    """The shot renders as written; each instance's rate and offset come from the ranges
    (seeded); what each instance shows is the model at its own t' (Mitsuba, the middle
    pixel of every card against the texel under it, evaluated at rate t + offset)."""
    import json

    from pxr import Usd, UsdGeom

    from pipeline.cli import main
    from pipeline.render.shot import render

    layer, model = asset
    shot = tmp_path / "street.usda"
    assert main(["scatter", str(layer), "--out", str(shot), "--count", "6", "--rate-range",
                 "0.5:1.5", "--offset-range=-0.3:0.3", "--seed", "7", "--frames", "5",
                 "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    rates, offsets = np.array(summary["rates"]), np.array(summary["offsets"])
    assert summary["count"] == 6 and ((0.5 <= rates) & (rates <= 1.5)).all()
    assert ((-0.3 <= offsets) & (offsets <= 0.3)).all() and np.ptp(offsets) > 0.1
    stage = Usd.Stage.Open(str(shot))
    props = UsdGeom.PointInstancer(stage.GetPrimAtPath("/Shot/Props"))
    np.testing.assert_allclose(UsdGeom.PrimvarsAPI(props).GetPrimvar("staf_timeScale").Get(),
                               rates, rtol=1e-6)
    assert stage.GetStartTimeCode() == 1 and stage.GetEndTimeCode() == 5
    # The same seed, the same street; an existing shot is not replaced.
    assert main(["scatter", str(layer), "--out", str(shot), "--count", "6"]) == 1
    assert "exists" in capsys.readouterr().err
    # Frame 3 is t = 0.5: each card's centre under the sun, seen from the camera, is the
    # model at rate t + offset there (the centre lies between four texels: they bound it).
    report = render(shot, tmp_path / "frames", [3.0], renderer="mitsuba", spp=64,
                    resolution=(480, 270))
    assert report["warnings"] == []
    image = read_exr_channels(tmp_path / "frames" / "frame_0003.exr", tuple("RGB"))
    positions = np.array(UsdGeom.PointInstancer(stage.GetPrimAtPath("/Shot/Props"))
                         .GetPositionsAttr().Get(), np.float64)
    _assert_centres_show_their_time(shot, image, model, positions, rates * 0.5 + offsets)
    with pytest.raises(InputError, match="rates must be > 0"):
        from pipeline.render.scatter import scatter

        scatter(layer, tmp_path / "bad.usda", count=3, rate_range=(-1.0, 1.0))
    assert not (tmp_path / "bad.usda").exists()


def test_staf_scatter_on_a_given_prop_binds_the_asset_over_its_own_material(asset, tmp_path,
                                                                          capsys):
    """--on LAYER: the prop (moved off the origin, with a material of its own) is the
    prototype; each instance wears the asset's material at its own time, centred on the
    grid; a prop without st is refused and nothing is written."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

    from pipeline.cli import main
    from pipeline.render.lookdev import board, define_mesh
    from pipeline.render.shot import render
    from pipeline.render.usd_scene import read_scene

    layer, model = asset
    prop = Usd.Stage.CreateNew(str(tmp_path / "plank.usda"))
    root = UsdGeom.Xform.Define(prop, "/Plank")
    root.AddTranslateOp().Set(Gf.Vec3d(5, 2, -1))
    prop.SetDefaultPrim(root.GetPrim())
    red = UsdShade.Material.Define(prop, "/Plank/Red")
    surface = UsdShade.Shader.Define(prop, "/Plank/Red/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set((0.8, 0.1, 0.1))
    red.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    define_mesh(prop, "/Plank/Board", board(ROWS / COLS), red)
    prop.GetRootLayer().Save()
    shot = tmp_path / "planks.usda"
    assert main(["scatter", str(layer), "--out", str(shot), "--count", "4", "--on",
                 str(tmp_path / "plank.usda"), "--offset-range", "0:0.6", "--seed", "2",
                 "--frames", "3", "--json"]) == 0
    import json

    offsets = np.array(json.loads(capsys.readouterr().out)["offsets"])
    stage = Usd.Stage.Open(str(shot))
    scene = read_scene(stage, 2.0)
    assert len(scene.meshes) == 4
    centres = np.array([m.positions.mean(0) for m in scene.meshes], np.float64)
    assert np.abs(centres[:, 2]).max() < 1e-5 and len(np.unique(centres[:, :2], axis=0)) == 4
    # The grid (3 across, 2 down: about 16:9) centred on the camera's axis.
    np.testing.assert_allclose(centres[:, :2].min(0) + centres[:, :2].max(0), 0.0, atol=1e-5)
    assert len(np.unique(centres[:, 0].round(4))) == 3
    for mesh, offset in zip(scene.meshes, offsets, strict=True):
        assert scene.materials[mesh.material].kind == "staf"
        np.testing.assert_allclose(mesh.time_offset, offset, rtol=1e-6)
    report = render(shot, tmp_path / "frames", [2.0], renderer="mitsuba", spp=64,
                    resolution=(480, 270))
    assert report["warnings"] == []
    image = read_exr_channels(tmp_path / "frames" / "frame_0002.exr", tuple("RGB"))
    _assert_centres_show_their_time(shot, image, model, centres, 0.5 + offsets)
    # Without st the maps have nowhere to go; a missing layer is named.
    UsdGeom.PrimvarsAPI(prop.GetPrimAtPath("/Plank/Board")).RemovePrimvar("st")
    prop.GetRootLayer().Save()
    for target, reason in (("plank.usda", "no mesh with primvars:st under /Plank"),
                           ("plank.usda:/Nope", "no such prim"),
                           ("missing.usda", "no such USD file")):
        assert main(["scatter", str(layer), "--out", str(tmp_path / "bad.usda"), "--count",
                     "2", "--on", str(tmp_path / target)]) == 1
        assert reason in capsys.readouterr().err
        assert not (tmp_path / "bad.usda").exists()


def _assert_centres_show_their_time(shot, image, model, centres, times):
    """Each flat prop's centre (world ``centres`` (N, 3), st (0.5, 0.5), facing +z) in
    ``image`` is the model at its own time under the shot's sun, seen from its camera
    (the centre lies between four texels: they bound it, within 3%)."""
    from pipeline.core.brdf import rho_normalized
    from pipeline.render.scatter import SUN_DIRECTION

    pixels, eye = _card_centres_in_pixels(shot, image.shape[1::-1], centres)
    for i, ((x, y), t) in enumerate(zip(pixels, times, strict=True)):
        params = model.evaluate(t)[ROWS // 2 - 1:ROWS // 2 + 1,
                                   COLS // 2 - 1:COLS // 2 + 1].reshape(-1, 5)
        wo = (eye - centres[i]) / np.linalg.norm(eye - centres[i])
        wi = np.broadcast_to(SUN_DIRECTION, (4, 3))
        near = rho_normalized(params[:, :3], params[:, 3], params[:, 4], wi,
                              np.broadcast_to(wo, (4, 3))) / np.pi * SUN_DIRECTION[2]
        pixel = image[int(y), int(x)]
        assert (pixel >= near.min(0) * 0.97).all() and (pixel <= near.max(0) * 1.03).all(), \
            (i, t, pixel, near)


def _card_centres_in_pixels(shot, resolution, positions=None):
    """Pixel (x, y) of every instance's centre (or of world ``positions`` (N, 3))
    through the shot's camera; the camera's position."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(shot))
    if positions is None:
        props = UsdGeom.PointInstancer(stage.GetPrimAtPath("/Shot/Props"))
        positions = np.array(props.GetPositionsAttr().Get(), np.float64)
    gf = UsdGeom.Camera(stage.GetPrimAtPath("/Shot/Camera")).GetCamera(1.0)
    eye = np.array(gf.transform.ExtractTranslation())
    width, height = resolution
    scale = width * gf.focalLength / gf.horizontalAperture
    depth = eye[2] - positions[:, 2]
    x = width / 2 + (positions[:, 0] - eye[0]) / depth * scale
    y = height / 2 - (positions[:, 1] - eye[1]) / depth * scale
    return np.stack([x, y], 1), eye


def test_a_trim_keeps_what_every_instance_reaches_and_renders_as_the_full_asset(asset,
                                                                               tmp_path):
    """staf scatter's shot over t in [0, 0.25] with offsets up to 0.6: the trimmed package
    keeps the curve samples up to the largest t' (not only those of [0, 0.25]), and the
    shot renders the same through it as through the full asset."""
    from pxr import Usd

    from pipeline.publish.asset import trim
    from pipeline.publish.trim import scene_times
    from pipeline.render.scatter import scatter
    from pipeline.render.shot import render

    layer, _ = asset
    summary = scatter(layer, tmp_path / "shot.usda", count=4, rate_range=(1.0, 1.0),
                      offset_range=(0.0, 0.6), seed=2, frames=5)
    stage = Usd.Stage.Open(str(tmp_path / "shot.usda"))
    time = stage.GetPrimAtPath("/Shot/Asset/mtl/STAF").GetAttribute("inputs:staf:time")
    for frame in range(1, 6):
        time.Set(0.25 * (frame - 1) / 4, frame)  # the shot sees t in [0, 0.25]
    stage.GetRootLayer().Save()
    reached = scene_times(tmp_path / "shot.usda")
    assert reached.max() == pytest.approx(0.25 + max(summary["offsets"]), rel=1e-6)
    assert reached.min() == pytest.approx(min(summary["offsets"]), rel=1e-6)  # no plain t
    trimmed = trim(layer, tmp_path / "shot.usda", resolution=max(ROWS, COLS))
    # The same shot through the trimmed package: the asset reference swapped.
    text = (tmp_path / "shot.usda").read_text()
    full_ref = text.split("prepend references = @")[1].split("@")[0]
    (tmp_path / "trimmed.usda").write_text(text.replace(full_ref, str(trimmed)))
    frames = {}
    for name in ("shot", "trimmed"):
        render(tmp_path / f"{name}.usda", tmp_path / f"r_{name}", [1.0, 5.0],
               renderer="mitsuba", spp=4, resolution=(96, 54))
        frames[name] = [read_exr_channels(tmp_path / f"r_{name}" / f"frame_{code:04d}.exr",
                                          tuple("RGB")) for code in (1, 5)]
    for full, cut in zip(frames["shot"], frames["trimmed"], strict=True):
        np.testing.assert_allclose(cut, full, rtol=0, atol=1e-4 * max(full.max(), 1e-6))
