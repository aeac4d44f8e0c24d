"""Publishing versioned USD assets: layout, atomicity, concurrency, verification."""

import json
import threading

import numpy as np
import pytest

import pipeline.publish  # noqa: F401  (registers the schema plugin)
from pipeline.core.downsample import mip_levels, mip_shapes
from pipeline.core.errors import InputError
from pipeline.core.synthetic import make_truth
from pipeline.publish.asset import (
    LATEST_LOCK,
    check_name,
    collect,
    extract,
    integrate,
    publish,
    publishing,
    validate,
    verify,
    verify_stream,
    versions,
)
from pipeline.publish.validate import validation_problems


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "model"
    make_truth("charring", (8, 10), seed=1).write(path)
    return path


def test_publish_writes_a_valid_versioned_asset(model_dir, tmp_path):
    from pxr import Sdf, Usd, UsdGeom, UsdShade

    first = publish(model_dir, "char_board", tmp_path)
    second = publish(model_dir, "char_board", tmp_path)
    assert first == tmp_path / "char_board" / "v001" / "char_board.usda"
    assert second.parent.name == "v002" and versions(tmp_path / "char_board") == [1, 2]
    stage = Usd.Stage.Open(str(first))
    root = stage.GetDefaultPrim()
    assert root.GetName() == "char_board"
    assert Usd.ModelAPI(root).GetKind() == "component"
    assert Usd.ModelAPI(root).GetAssetVersion() == "v001"
    assert UsdGeom.GetStageUpAxis(stage) == "Y" and UsdGeom.GetStageMetersPerUnit(stage) == 1
    # A small ASCII entry layer; the material (curve samples) and the preview card's
    # geometry (a payload) in crate layers beside it.
    entry = Sdf.Layer.FindOrOpen(str(first))
    assert entry.GetFileFormat().formatId == "usda" and first.stat().st_size < 2000
    spec = entry.GetPrimAtPath("/char_board")
    assert [r.assetPath for r in spec.referenceList.prependedItems] == ["./char_board_mtl.usdc"]
    card = entry.GetPrimAtPath("/char_board_preview")
    assert [p.assetPath for p in card.payloadList.prependedItems] == ["./char_board_geo.usdc"]
    for part, prim in (("mtl", "char_board"), ("geo", "preview")):
        layer = Sdf.Layer.FindOrOpen(str(first.with_name(f"char_board_{part}.usdc")))
        assert layer.GetFileFormat().formatId == "usdc" and layer.defaultPrim == prim
    # Payloads unloaded (a heavy shot): the geometry goes, the material stays.
    light = Usd.Stage.Open(str(first), Usd.Stage.LoadNone)
    assert light.GetPrimAtPath("/char_board/mtl/STAF").IsValid()
    assert not light.GetPrimAtPath("/char_board_preview/card").IsDefined()
    assert "phiSamples" not in first.read_text()
    # The card: a root prim of its own beside the asset's, bound to its material, drawn
    # by whatever opens the layer (purpose default: Blender's importer skips proxy).
    card = stage.GetPrimAtPath("/char_board_preview/card")
    bound, _ = UsdShade.MaterialBindingAPI(card).ComputeBoundMaterial()
    assert bound.GetPath() == "/char_board/mtl/STAF"
    assert UsdGeom.Imageable(card).ComputePurpose() == UsdGeom.Tokens.default_
    # A shot that references the asset gets its default prim only: no card, whatever
    # purposes it renders.
    shot = Usd.Stage.CreateInMemory()
    shot.DefinePrim("/World/Asset").GetReferences().AddReference(str(first))
    assert shot.GetPrimAtPath("/World/Asset/mtl/STAF").IsValid()
    assert not [p for p in shot.Traverse() if p.IsA(UsdGeom.Gprim)]
    # Typed containers (asset structure guidelines): no typeless prim anywhere.
    assert stage.GetPrimAtPath("/char_board/mtl").GetTypeName() == "Scope"
    assert stage.GetPrimAtPath("/char_board_preview").GetTypeName() == "Xform"
    assert all(p.GetTypeName() for p in stage.Traverse())
    material_prim = stage.GetPrimAtPath("/char_board/mtl/STAF")
    networks = material_prim.GetVariantSet("stafNetwork")
    assert sorted(networks.GetVariantNames()) == ["library", "portable"]
    assert networks.GetVariantSelection() == "portable"
    assert material_prim.GetAttribute("config:mtlx:version").Get() == "1.39"
    # The UsdPreviewSurface fallback on the universal context: baked maps, their file
    # paths time-sampled at the keyframes, the preview time's maps as the default.
    preview = UsdShade.Material(material_prim).GetSurfaceOutput().GetConnectedSources()[0][0]
    assert UsdShade.Shader(preview.source.GetPrim()).GetIdAttr().Get() == "UsdPreviewSurface"
    diffuse = UsdShade.Shader(stage.GetPrimAtPath("/char_board/mtl/STAF/PreviewDiffuse"))
    file = diffuse.GetInput("file").GetAttr()
    assert file.Get().path == "./textures/preview_diffuse_t0.50.png"
    assert file.GetTimeSamples() == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert file.Get(0.0).path == "./textures/preview_diffuse_t0.00.png"
    assert all(file.Get(t).resolvedPath for t in file.GetTimeSamples())
    assert diffuse.GetInput("sourceColorSpace").Get() == "sRGB"
    networks.SetVariantSelection("library")  # the library network's shape, below
    material = stage.GetPrimAtPath("/char_board/mtl/STAF")
    assert "StafTimeVaryingMaterialAPI" in material.GetAppliedSchemas()
    kd_a = material.GetAttribute("staf:Kd:A")
    assert kd_a.Get().path.startswith("./textures/") and kd_a.GetColorSpace() == "lin_rec709"
    assert material.GetAttribute("staf:Ks:R").GetColorSpace() == "raw"
    resolved = kd_a.Get().resolvedPath
    assert resolved and (first.parent / "textures" / "Kd_A.exr").samefile(resolved)
    assert not validation_problems(first)
    # The MaterialX network: outputs:mtlx:surface -> ND_staf_surface_surfaceshader, and
    # every staf node's time reads the material's inputs:staf:time, scaled and offset by
    # the geometry's time primvars.
    from pxr import UsdShade

    mat = UsdShade.Material(material)
    surface = mat.GetSurfaceOutput("mtlx").GetConnectedSources()[0][0].source
    assert UsdShade.Shader(surface.GetPrim()).GetIdAttr().Get() == "ND_staf_surface_surfaceshader"
    def upstream(name, input_name):
        shader = UsdShade.Shader(stage.GetPrimAtPath(f"/char_board/mtl/STAF/{name}"))
        return shader.GetInput(input_name).GetConnectedSources()[0][0]

    for name in ("Kd_staf", "Ks_staf", "sigma_staf"):
        assert upstream(name, "time").source.GetPath().name == "effective_global_time"
    source = upstream("scaled_time", "in1")
    assert source.source.GetPath() == material.GetPath() and source.sourceName == "staf:time"
    for name, primvar in (("staf_timeScale", "staf_timeScale"),
                          ("staf_timeOffset", "staf_timeOffset")):
        shader = UsdShade.Shader(stage.GetPrimAtPath(f"/char_board/mtl/STAF/{name}"))
        assert shader.GetIdAttr().Get() == "ND_geompropvalue_float"
        assert shader.GetInput("geomprop").Get() == primvar
    # The latest pointer references v002 and composes to the same prims, the card too.
    latest = Usd.Stage.Open(str(tmp_path / "char_board" / "char_board.usda"))
    assert latest.GetPrimAtPath("/char_board/mtl/STAF").IsValid()
    bound, _ = UsdShade.MaterialBindingAPI(latest.GetPrimAtPath(
        "/char_board_preview/card")).ComputeBoundMaterial()
    assert bound.GetPath() == "/char_board/mtl/STAF"
    refs = latest.GetRootLayer().GetPrimAtPath("/char_board").referenceList.prependedItems
    assert refs[0].assetPath == "./v002/char_board.usda"
    assert latest.GetRootLayer().GetPrimAtPath("/char_board").typeName == "Xform"
    assert not validation_problems(tmp_path / "char_board" / "char_board.usda")
    report = json.loads((second.parent / "report.json").read_text())
    assert report["asset_version"] == "v002" and report["bytes"] > 0
    assert Sdf.Layer.FindOrOpen(str(first)).GetFileFormat().formatId == "usda"


def test_textures_hold_the_model_as_their_encodings_say(model_dir, tmp_path):
    """The factor textures hold the model in its texture gauge, each value exactly as
    its encoding stores it (half, or float with rounded mantissa), in the pixel type
    the report names; the MIP levels are the fitted ones, stored the same way."""
    import OpenImageIO as oiio

    from pipeline.core.staf import StafModel
    from pipeline.publish.encoding import Encoding

    entry = publish(model_dir, "tex", tmp_path)
    model = StafModel.read(model_dir).texture_gauge()
    report = json.loads((entry.parent / "report.json").read_text())["encoding"]
    encoding = Encoding(**{k: v for k, v in report["textures"]["Kd_R.exr"].items()
                           if k != "bytes"})
    inp = oiio.ImageInput.open(str(entry.parent / "textures" / "Kd_R.exr"))
    spec = inp.spec()
    assert spec.tile_width > 0 and inp.seek_subimage(0, 1)  # tiled and mip-mapped
    inp.seek_subimage(0, 0)
    assert str(inp.spec().format) == encoding.pixel_type
    pixels = np.asarray(inp.read_image(0, 0, 0, 3, "float")).reshape(8, 10, 3)
    np.testing.assert_array_equal(pixels, encoding.stored(model.R[..., :3]))
    # The coarser levels are the fitted ones (each predicting its footprint's
    # average), in the floor-halving chain Hydra Storm accepts as authored levels.
    fitted = mip_levels(model)
    assert [m.shape for m in fitted] == mip_shapes((8, 10)) == [(4, 5), (2, 2), (1, 1)]
    for level, expected in enumerate(fitted, start=1):
        assert inp.seek_subimage(0, level)
        h, w = expected.shape
        assert (inp.spec().height, inp.spec().width) == (h, w)
        pixels = np.asarray(inp.read_image(0, level, 0, 3, "float")).reshape(h, w, 3)
        stored = encoding.stored(expected.R[..., :3])
        np.testing.assert_allclose(pixels, stored, rtol=1e-6, atol=1e-7)
    assert not inp.seek_subimage(0, len(fitted) + 1)
    inp.close()
    report = json.loads((entry.parent / "report.json").read_text())["mip_levels"]
    assert report["method"] == "fitted"
    assert [lv["shape"] for lv in report["levels"]] == [[4, 5], [2, 2], [1, 1]]
    assert all(0 <= lv["rms"] <= lv["max"] for lv in report["levels"])


def _collected(model_dir, root, name):
    from pipeline.core.staf import StafModel

    return collect(StafModel.read(model_dir), model_dir, root / name, name)


def test_the_publish_steps_return_what_they_did(model_dir, tmp_path):
    """collect -> extract -> validate -> integrate, each a structured result; integrating
    a version that was not validated is refused."""
    collected = _collected(model_dir, tmp_path, "steps")
    assert collected.stream == tmp_path / "steps" and collected.trim_report is None
    with publishing(collected) as staging:
        extracted = extract(collected, staging)
        assert extracted.version == 1 and extracted.problems is None
        assert (staging / "steps.usda").is_file() and (staging / "manifest.json").is_file()
        with pytest.raises(ValueError, match="validate"):
            integrate(extracted)
        assert validate(extracted).problems == []
        done = integrate(extracted)
    assert done.version_dir == tmp_path / "steps" / "v001" and done.entry.is_file()
    assert verify(done.version_dir)["version"] == "v001"


def test_a_crash_before_the_rename_leaves_no_partial_version(model_dir, tmp_path):
    publish(model_dir, "safe", tmp_path)
    before = (tmp_path / "safe" / "v001" / "manifest.json").read_bytes()
    collected = _collected(model_dir, tmp_path, "safe")
    with pytest.raises(KeyboardInterrupt), publishing(collected) as staging:
        validate(extract(collected, staging))
        raise KeyboardInterrupt  # Ctrl-C between staging and rename: nothing changes
    assert versions(tmp_path / "safe") == [1]
    assert sorted(p.name for p in (tmp_path / "safe").iterdir()) == [
        ".latest.lock", "safe.usda", "v001"]
    with pytest.raises(RuntimeError), publishing(collected) as staging:
        validate(extract(collected, staging))
        raise RuntimeError("the disk went away")  # a failure: reported
    assert not list((tmp_path / "safe").glob(".staging-*"))
    failures = list((tmp_path / "safe" / "publish-failures").glob("*.json"))
    assert len(failures) == 1
    assert json.loads(failures[0].read_text())["error"] == "RuntimeError: the disk went away"
    assert (tmp_path / "safe" / "v001" / "manifest.json").read_bytes() == before
    assert verify(tmp_path / "safe" / "v001")["version"] == "v001"


def test_concurrent_publishes_get_distinct_versions(model_dir, tmp_path):
    """Two publishes stage the same version number; the one whose rename loses takes the
    next number, restamped and validated again."""
    barrier = threading.Barrier(2)
    results, staged = [], []

    def publish_after_the_other_staged():
        collected = _collected(model_dir, tmp_path, "race")
        with publishing(collected) as staging:
            extracted = validate(extract(collected, staging))
            staged.append(extracted.version)
            barrier.wait(timeout=60)  # both have staged the same version number
            results.append(integrate(extracted).entry)

    threads = [threading.Thread(target=publish_after_the_other_staged) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert staged == [1, 1]
    assert sorted(p.parent.name for p in results) == ["v001", "v002"]
    for p in results:
        assert verify(p.parent)["version"] == p.parent.name
        assert json.loads((p.parent / "manifest.json").read_text())["asset_version"] == \
            p.parent.name
    from pxr import Usd

    for p in results:  # the restamped layer says its own version
        stage = Usd.Stage.Open(str(p))
        assert Usd.ModelAPI(stage.GetDefaultPrim()).GetAssetVersion() == p.parent.name


def test_verify_detects_a_corrupted_texture(model_dir, tmp_path, flip_byte):
    entry = publish(model_dir, "check", tmp_path)
    texture = entry.parent / "textures" / "Ks_A.exr"
    flip_byte(texture)
    with pytest.raises(InputError, match=r"Ks_A\.exr: checksum differs from the manifest "
                                         r"\(altered or corrupt\)$"):
        verify(entry)
    flip_byte(texture)  # undone
    # An unchanged texture is a hard link to the earlier version's file: its damage
    # reaches both, and the message says where.
    later = publish(model_dir, "check", tmp_path)
    assert (later.parent / "textures" / "Ks_A.exr").samefile(texture)
    flip_byte(texture)
    for version, other in ((entry, "v002"), (later, "v001")):
        with pytest.raises(InputError, match=r"Ks_A\.exr: checksum differs .*; the same file "
                                             rf"\(a hard link\) in {other}$"):
            verify(version)
    texture.unlink()
    with pytest.raises(InputError, match="missing"):
        verify(entry.parent)


@pytest.mark.parametrize("name", ["../escape", "a/b", "", "9lives", "has space", "x" * 65,
                                  "semi;colon"])
def test_bad_names_are_rejected_and_nothing_is_written(model_dir, tmp_path, name):
    with pytest.raises(InputError, match="asset name"):
        publish(model_dir, name, tmp_path / "root")
    assert not (tmp_path / "root").exists()
    assert check_name("Good_name_1") == "Good_name_1"


def test_a_bad_model_folder_is_rejected_and_nothing_is_written(tmp_path):
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "model.json").write_text("{not json")
    with pytest.raises(InputError):
        publish(tmp_path / "broken", "fine", tmp_path / "root")
    assert not (tmp_path / "root").exists()


def test_a_shot_binding_the_material_to_its_mesh_composes_and_validates(model_dir, tmp_path):
    from pxr import Usd, UsdGeom, UsdShade

    publish(model_dir, "plank", tmp_path / "assets")
    shot = tmp_path / "shot.usda"
    stage = Usd.Stage.CreateNew(str(shot))
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    asset = stage.DefinePrim("/World/plank")
    asset.GetReferences().AddReference("./assets/plank/plank.usda")
    mesh = UsdGeom.Mesh.Define(stage, "/World/board")
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    mesh.CreateExtentAttr([(0, 0, 0), (1, 1, 0)])
    material = UsdShade.Material(stage.GetPrimAtPath("/World/plank/mtl/STAF"))
    assert material and material.GetPrim().HasAPI("StafTimeVaryingMaterialAPI")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    stage.GetRootLayer().Save()
    assert not validation_problems(shot)
    bound = UsdShade.MaterialBindingAPI(mesh.GetPrim()).ComputeBoundMaterial()[0]
    assert bound.GetPath() == material.GetPath()


@pytest.mark.parametrize("t", [-0.4, 0.0, 0.3, 1.0, 1.7])
def test_the_asset_alone_evaluates_like_the_model(model_dir, tmp_path, t):
    """Must show: eval from the published layer + textures equals the model within what
    the texture encodings allow (:func:`~pipeline.publish.encoding.encoding_bound`,
    plus a few float32 ulps), and the report's measured error is within the budget
    of four textures."""
    from pipeline.core.shading.usd_material import read_asset
    from pipeline.core.staf import StafModel
    from pipeline.publish.encoding import ERROR_BUDGET, encoding_bound

    entry = publish(model_dir, "evaluable", tmp_path)
    model = StafModel.read(model_dir)
    expected = model.evaluate(t)
    bound = encoding_bound(model, t) + 4 * np.finfo(np.float32).eps * np.abs(expected).max()
    for source in (entry, entry.parent, tmp_path / "evaluable" / "evaluable.usda"):
        difference = np.abs(read_asset(source).evaluate(t) - expected).max(axis=(0, 1))
        assert (difference <= bound).all(), (difference, bound)
    report = json.loads((entry.parent / "report.json").read_text())["encoding"]
    assert 0 < max(report["evaluation_error"].values()) <= 4 * ERROR_BUDGET
    assert all(e["max_error"] <= ERROR_BUDGET for e in report["textures"].values())


def test_read_asset_refuses_what_is_not_an_asset(tmp_path):
    from pipeline.core.shading.usd_material import read_asset

    with pytest.raises(InputError, match="no such asset layer"):
        read_asset(tmp_path / "none.usda")
    (tmp_path / "empty.usda").write_text("#usda 1.0\n")
    with pytest.raises(InputError, match="no material with"):
        read_asset(tmp_path / "empty.usda")


def test_every_texture_colour_space_resolves_in_opencolorio(model_dir, tmp_path):
    from pxr import Usd

    from pipeline.core.color import ocio_config
    from pipeline.publish.asset import check_color_spaces

    entry = publish(model_dir, "colours", tmp_path)
    config = ocio_config()
    stage = Usd.Stage.Open(str(entry))
    spaces = {a.GetColorSpace() for p in stage.Traverse() for a in p.GetAttributes()
              if a.HasColorSpace()}
    assert spaces == {"lin_rec709", "raw"}
    for name in spaces:
        assert config.getColorSpace(name) is not None, name
    assert check_color_spaces()["lin_rec709"] == "Linear Rec.709 (sRGB)"


def test_a_model_with_several_curve_sets_publishes_and_reads_back(tmp_path):
    from pxr import Usd

    from pipeline.core.shading.usd_material import read_asset
    from pipeline.core.synthetic import step_and_bump_truth
    from pipeline.publish.asset import publish, verify
    from pipeline.publish.encoding import encoding_bound

    model = step_and_bump_truth((8, 10))
    model.write(tmp_path / "model")
    layer = publish(tmp_path / "model", "apple", tmp_path / "assets")
    verify(layer.parent)
    back = read_asset(layer)
    assert back.n_curves == 2
    np.testing.assert_array_equal(back.labels, model.labels)
    for t in (-0.1, 0.4, 1.2):
        difference = np.abs(back.evaluate(t) - model.evaluate(t)).max(axis=(0, 1))
        assert (difference <= encoding_bound(model, t) + 1e-6).all()
    stage = Usd.Stage.Open(str(layer))
    prim = stage.GetPrimAtPath("/apple/mtl/STAF")
    assert prim.GetAttribute("staf:curveCount").Get() == 2
    # The extra set is an instance of the multiple-apply schema, not ad-hoc attributes.
    assert "StafCurveSetAPI:set1" in prim.GetAppliedSchemas()
    for group in ("Kd", "Ks", "sigma"):
        for name in ("phiTexture", "phiSamples", "jMin", "jMax"):
            attr = prim.GetAttribute(f"staf:curveSet:set1:{group}:{name}")
            assert attr.HasAuthoredValue() and not attr.IsCustom(), attr.GetName()
    assert not [a.GetName() for a in prim.GetAttributes() if a.IsCustom()]
    def shader_ids():
        return {s.GetPrim().GetAttribute("info:id").Get() for s in stage.Traverse()
                if s.GetTypeName() == "Shader"}

    # The per-texel choice: each set's value masked by its label (rounded, in the portable
    # network: a renderer may filter the label map), summed.
    assert {"ND_round_float", "ND_ifequal_float", "ND_multiply_color3FA",
            "ND_add_float"} <= shader_ids()
    prim.GetVariantSet("stafNetwork").SetVariantSelection("library")
    assert {"ND_staf_label_float", "ND_multiply_color3FA", "ND_add_float"} <= shader_ids()
    report = json.loads((layer.parent / "report.json").read_text())["mip_levels"]
    assert report == {"method": "box", "reason": "2 curve sets"}
    with pytest.raises(InputError, match="2 curve sets"):
        publish(tmp_path / "model", "apple", tmp_path / "assets", resolution=4)


def test_a_version_that_does_not_validate_is_not_published(model_dir, tmp_path, monkeypatch,
                                                           capsys):
    """Validation blocks integration: a farm node whose MaterialX library lacks the
    project's nodedefs (a broken install) cannot check the shader ids, so the publish
    stops with exit 1 and one line, writes a failure report, makes no version and leaves
    latest where it was."""
    from pipeline.cli import main
    from pipeline.core.shading import materialx
    from pipeline.publish import validate

    first = publish(model_dir, "ember", tmp_path)
    latest = (tmp_path / "ember" / "ember.usda").read_bytes()
    monkeypatch.setattr(validate, "shader_library", materialx.standard_libraries)
    code = main(["publish", str(model_dir), "--name", "ember", "--root", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert code == 1 and len(err.splitlines()) == 1
    assert "does not validate" in err and "ND_staf_" in err
    assert versions(tmp_path / "ember") == [1] and first.is_file()
    assert (tmp_path / "ember" / "ember.usda").read_bytes() == latest
    (report,) = (tmp_path / "ember" / "publish-failures").glob("*.json")
    assert json.loads(report.read_text())["error"].startswith("ValidationError")
    assert not list((tmp_path / "ember").glob(".staging-*"))


def test_published_layers_validate_under_blenders_openusd_whose_sdr_knows_materialx(
        model_dir, tmp_path, blender_problems):
    """Blender's OpenUSD (the bpy wheel's pxr, with UsdMtlx) finds the project's nodedefs
    through ``staf env``'s search path, so there ``MissingShaderIdInRegistry`` is asked
    for real: every validator, with either network selected, and OpenUSD's usdchecker are
    clean on the entry layer and the latest pointer."""
    entry = publish(model_dir, "sdr_board", tmp_path)
    latest = tmp_path / "sdr_board" / "sdr_board.usda"
    assert blender_problems(entry, latest) == {}


def _shader_variants(path, component_stage, set_name, variants):
    """A component layer at ``path`` whose material's variant set ``set_name`` holds,
    per ``(variant, shader id)`` of ``variants``, one shader; the first one selected."""
    from pxr import UsdShade

    stage, material = component_stage(path)
    network = material.GetPrim().GetVariantSets().AddVariantSet(set_name)
    for variant, shader_id in variants:
        network.AddVariant(variant)
        network.SetVariantSelection(variant)
        with network.GetVariantEditContext():
            UsdShade.Shader.Define(stage, "/Asset/M/tex").CreateIdAttr(shader_id)
    network.SetVariantSelection(variants[0][0])
    stage.GetRootLayer().Save()
    return path


def test_validation_checks_every_variant_not_only_the_selected_one(tmp_path,
                                                                   component_stage):
    """A shader id that only the non-default variant uses is found, named with its
    variant."""
    layer = _shader_variants(tmp_path / "variants.usda", component_stage, "net",
                             [("good", "ND_image_float"), ("bad", "ND_no_such_node")])
    assert validation_problems(layer) == [
        "/Asset/M{net=bad} shader id 'ND_no_such_node': no MaterialX nodedef "
        "(standard libraries, mtlx/) and unknown to Sdr"]


def test_the_blender_check_finds_an_unknown_shader_in_the_variant_that_holds_it(
        tmp_path, component_stage, blender_problems):
    layer = _shader_variants(tmp_path / "broken.usda", component_stage, "stafNetwork",
                             [("library", "ND_staf_image_float"),
                              ("portable", "ND_no_such_node")])
    problems = blender_problems(layer)
    assert set(problems) == {f"{layer}:portable", f"{layer}:usdchecker"}
    assert "ND_no_such_node" in " ".join(problems[f"{layer}:portable"])
    assert "/Asset/M/tex" in " ".join(problems[f"{layer}:usdchecker"])


#: A publish in its own process with a fault at the latest pointer's write (the commit
#: point after the version's rename): ``delay`` seconds before it (a slow disk, a
#: descheduled process), announced by a file; or ``kill``: SIGKILL there.
FAULTY_PUBLISH = """
import os, signal, sys, time
from pathlib import Path
import pipeline.publish.asset as asset
from pipeline.cli import main
fault, arg, *argv = sys.argv[1:]
write = asset.write_text_atomic
def faulty(path, text, **kw):
    if Path(path).name == "leaf.usda":
        if fault == "kill":
            os.kill(os.getpid(), signal.SIGKILL)
        Path(arg).touch()
        time.sleep(float(fault))
    return write(path, text, **kw)
asset.write_text_atomic = faulty
sys.exit(main(argv))
"""


def _faulty_publish(model_dir, root, fault, note=""):
    import subprocess
    import sys

    return subprocess.Popen([sys.executable, "-c", FAULTY_PUBLISH, fault, str(note), "publish",
                             str(model_dir), "--name", "leaf", "--root", str(root)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_a_delayed_pointer_write_never_moves_latest_back(model_dir, tmp_path):
    """Publish A claims v001 and stalls before its pointer write; publish B claims v002
    meanwhile. The pointer ends on v002 (before the lock, A's late write put it back on
    v001)."""
    from pipeline.publish.asset import latest_version

    stalled = tmp_path / "stalled"
    a = _faulty_publish(model_dir, tmp_path / "root", "3", stalled)
    for _ in range(6000):
        if stalled.exists() or a.poll() is not None:
            break
        threading.Event().wait(0.01)
    assert stalled.exists(), a.communicate()
    b = publish(model_dir, "leaf", tmp_path / "root")
    assert b.parent.name == "v002"
    assert a.wait(timeout=120) == 0, a.communicate()
    stream = tmp_path / "root" / "leaf"
    assert versions(stream) == [1, 2] and latest_version(stream) == 2
    assert verify_stream(stream)["version"] == "v002"


HOLDER = """
import fcntl, os, sys, time
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT, 0o666)
fcntl.lockf(fd, fcntl.LOCK_EX)  # a POSIX record lock: what NFS gives every lock
open(sys.argv[2], "w").close()
while not os.path.exists(sys.argv[3]):
    time.sleep(0.01)
"""


def test_the_latest_lock_is_a_record_lock_another_process_holds_off(model_dir, tmp_path):
    """Another process holds the pointer's lock as a publish on another host would
    through NFS (a POSIX record lock on ``.latest.lock``): a publish claims its version
    and waits, latest unmoved, until the holder lets go; then it moves latest."""
    import subprocess
    import sys
    import time

    from pipeline.publish.asset import latest_version

    root = tmp_path / "root"
    stream = root / "leaf"
    publish(model_dir, "leaf", root)
    held, release = tmp_path / "held", tmp_path / "release"
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(stream / LATEST_LOCK),
                               str(held), str(release)])
    while not held.exists():
        assert holder.poll() is None
        time.sleep(0.01)
    waiting = subprocess.Popen([sys.executable, "-m", "pipeline", "publish", str(model_dir),
                                "--name", "leaf", "--root", str(root)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (stream / "v002").is_dir():
        assert waiting.poll() is None, waiting.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.02)
    time.sleep(1.0)  # the version is in; the pointer must wait for the lock
    assert waiting.poll() is None and latest_version(stream) == 1
    release.touch()
    assert holder.wait(timeout=30) == 0
    assert waiting.wait(timeout=120) == 0, waiting.communicate()
    assert latest_version(stream) == 2 and verify_stream(stream)["version"] == "v002"


def test_a_pointer_a_killed_publish_left_behind_is_refused_and_repaired(model_dir, tmp_path):
    """SIGKILL between a version's rename and the pointer's write: the version is whole,
    the pointer lags. ``verify`` names it; ``--repair`` (and any later publish) moves it."""
    import subprocess
    import sys

    from pipeline.publish.asset import latest_version

    root = tmp_path / "root"
    stream = root / "leaf"
    publish(model_dir, "leaf", root)
    killed = _faulty_publish(model_dir, root, "kill")
    assert killed.wait(timeout=120) == -9
    assert versions(stream) == [1, 2] and latest_version(stream) == 1
    assert verify(stream / "v002")["version"] == "v002"  # the version itself is whole
    with pytest.raises(InputError, match=r"leaf\.usda: points to v001 while v002 is the "
                                         r"highest version .*staf verify --repair"):
        verify_stream(stream)
    staf = [sys.executable, "-m", "pipeline", "verify"]
    refused = subprocess.run([*staf, str(stream / "leaf.usda")], capture_output=True,
                             text=True)
    assert refused.returncode == 1 and len(refused.stderr.strip().splitlines()) == 1
    mended = subprocess.run([*staf, str(stream), "--repair"], capture_output=True, text=True)
    assert mended.returncode == 0, mended.stderr
    assert "latest pointed to v001; now to v002" in mended.stdout
    assert latest_version(stream) == 2 and verify_stream(stream)["repaired"] is None
    assert verify_stream(stream, repair=True)["repaired"] is None  # nothing to mend
    # A later publish mends it too.
    killed = _faulty_publish(model_dir, root, "kill")
    assert killed.wait(timeout=120) == -9 and latest_version(stream) == 2
    assert publish(model_dir, "leaf", root).parent.name == "v004"
    assert latest_version(stream) == 4
    assert not [p for p in stream.rglob(".*") if p.name != LATEST_LOCK], \
        "a kill at the pointer leaves nothing hidden but the lock file"
