"""Publishing only what a shot needs (--for-scene)."""

import json

import numpy as np
import pytest

import pipeline.publish  # noqa: F401
from pipeline.core.errors import InputError
from pipeline.core.phi import PhiCurve
from pipeline.core.shading.usd_material import read_asset
from pipeline.core.staf import StafModel
from pipeline.core.synthetic import make_truth
from pipeline.fit.downsample import box_downsampled, downsample_error
from pipeline.publish.asset import publish, trim, verify, versions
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
    for t in times:  # the same curve samples; the domain's ends differ in float32 ulps
        expected = a.evaluate(t)
        ulps = 8 * np.finfo(np.float32).eps * np.abs(expected).max()
        np.testing.assert_allclose(b.evaluate(t), expected, rtol=0, atol=ulps)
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
    for source in (asset_dir / "plank.usda", full, full.parent):  # pointer, layer, folder
        trimmed = trim(source, scene)
        assert trimmed.parents[1] == asset_dir / "shots" / "sh010"
        a, b = read_asset(from_model), read_asset(trimmed)
        for t in times:
            np.testing.assert_allclose(b.evaluate(t), a.evaluate(t), rtol=0, atol=1e-6)
    assert [p.parent.name for p in (asset_dir / "shots" / "sh010").glob("v*/plank.usda")] \
        and versions(asset_dir / "shots" / "sh010") == [1, 2, 3, 4]
    assert versions(asset_dir) == [1]
    assert _latest_reference(asset_dir / "plank.usda") == "./v001/plank.usda"
    with pytest.raises(InputError, match="trimmed package already"):
        trim(trimmed, scene)
    with pytest.raises(InputError, match="no such asset"):
        trim(tmp_path / "nowhere.usda", scene)
    bad = tmp_path / "sh 020.usda"
    bad.write_bytes(scene.read_bytes())
    with pytest.raises(InputError, match="shot name"):
        trim(full, bad)
    assert not (asset_dir / "shots" / "sh 020").exists()
