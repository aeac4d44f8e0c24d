"""``.usdz`` packages of published versions: contents, validation, refusals, reading, renders."""

import hashlib
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

import pipeline.publish  # noqa: F401  (registers the schema plugin)
from pipeline.cli import main
from pipeline.core.errors import InputError, ValidationError
from pipeline.core.exr import read_exr_channels
from pipeline.core.shading.usd_material import read_asset
from pipeline.core.synthetic import make_truth
from pipeline.publish.asset import EXR_HEADER_PAGE, publish, verify
from pipeline.publish.package import encapsulation_problems, package, package_problems
from pipeline.publish.validate import validation_problems


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "model"
    make_truth("charring", (8, 10), seed=1).write(path)
    return path


@pytest.fixture(scope="module")
def packaged(model_dir, tmp_path_factory):
    """A published version and its package at the default place."""
    root = tmp_path_factory.mktemp("assets")
    entry = publish(model_dir, "char_board", root)
    return entry, package(entry.parent)


def _same_model(a, b):
    for factor in "ADRO":
        np.testing.assert_array_equal(getattr(a, factor), getattr(b, factor))
    assert [(p.domain, list(p.samples)) for p in a.phi] == \
        [(p.domain, list(p.samples)) for p in b.phi]
    np.testing.assert_array_equal(a.time.times, b.time.times)
    assert (a.time.duration_s, a.time.start) == (b.time.duration_s, b.time.start)
    assert a.metadata["process"] == b.metadata["process"]
    assert a.n_curves == b.n_curves


def _files(folder):
    return {p.relative_to(folder): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_the_package_holds_the_versions_layers_and_textures_byte_for_byte(packaged):
    entry, usdz = packaged
    version = entry.parent
    assert usdz == version.parent / "packages" / "char_board_v001.usdz"
    manifest = json.loads((version / "manifest.json").read_text())["files"]
    with zipfile.ZipFile(usdz) as z:
        infos = z.infolist()
        assert infos[0].filename == "char_board.usda"  # the first layer is the entry
        names = sorted(i.filename for i in infos)
        assert names == sorted(r for r in manifest if r not in ("report.json",))
        for info in infos:
            data = z.read(info)
            assert hashlib.sha256(data).hexdigest() == manifest[info.filename]
            assert info.compress_type == zipfile.ZIP_STORED
            # The usdz spec: every file's data starts on a 64-byte boundary.
            start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
            assert start % 64 == 0, info.filename
    assert package_problems(usdz, version) == []
    verify(version)  # nothing was added to the version folder


def test_the_package_reads_back_as_the_same_model(packaged):
    entry, usdz = packaged
    _same_model(read_asset(usdz), read_asset(entry.parent))


def test_a_model_with_several_curve_sets_reads_back_from_its_package(tmp_path):
    from pipeline.core.synthetic import step_and_bump_truth

    step_and_bump_truth((8, 10)).write(tmp_path / "model")
    entry = publish(tmp_path / "model", "apple", tmp_path / "assets")
    back, folder = read_asset(package(entry)), read_asset(entry)
    _same_model(back, folder)
    np.testing.assert_array_equal(back.labels, folder.labels)  # curve_labels.exr
    assert [[list(p.samples) for p in s] for s in back.extra_phi] == \
        [[list(p.samples) for p in s] for s in folder.extra_phi]


def test_every_texture_of_the_package_resolves_inside_it(packaged):
    from pxr import Sdf, Usd, UsdShade

    _, usdz = packaged
    stage = Usd.Stage.Open(str(usdz))
    assert stage.GetDefaultPrim().GetName() == "char_board"
    material = stage.GetPrimAtPath("/char_board/mtl/STAF")
    assert material.IsValid() and UsdShade.Material(material)
    inside = f"{usdz.absolute()}["
    seen = set()
    networks = material.GetVariantSet("stafNetwork")
    for variant in networks.GetVariantNames():  # both networks' image nodes, not just one
        with Usd.EditContext(stage, stage.GetSessionLayer()):
            networks.SetVariantSelection(variant)
        for prim in stage.TraverseAll():
            for attr in prim.GetAttributes():
                if attr.GetTypeName() != Sdf.ValueTypeNames.Asset:
                    continue
                # The preview's file paths are time-sampled: every sample's file too.
                for time in [Usd.TimeCode.Default(), *attr.GetTimeSamples()]:
                    value = attr.Get(time)
                    if value is None or not value.path:
                        continue
                    assert value.resolvedPath.startswith(inside), (attr.GetPath(), value)
                    seen.add(value.resolvedPath[len(inside):-1])
    keyframes = ("0.00", "0.25", "0.50", "0.75", "1.00")
    assert {f"textures/{g}_{f}.exr" for g in ("Kd", "Ks", "sigma")
            for f in ("A", "D", "R", "O", "phi")} | {
        f"textures/preview_{m}_t{t}.png" for m in ("diffuse", "roughness", "specular")
        for t in keyframes} == seen
    assert encapsulation_problems(usdz) == []


def test_every_usd_validator_passes_on_the_package(packaged):
    from pxr import UsdValidation

    _, usdz = packaged
    names = {v.GetMetadata().name for v in
             UsdValidation.ValidationRegistry().GetOrLoadAllValidators()}
    # The usdz validators are among those validation_problems runs.
    assert {"usdUtilsValidators:RootPackageValidator",
            "usdUtilsValidators:PackageEncapsulationValidator",
            "usdUtilsValidators:FileExtensionValidator"} <= names
    assert validation_problems(usdz) == []


def test_the_checks_catch_a_file_outside_the_package_and_one_not_of_the_version(
        packaged, model_dir, tmp_path):
    from pxr import Sdf, Usd, UsdGeom

    entry, usdz = packaged
    texture = entry.parent / "textures" / "Kd_A.exr"
    stage = Usd.Stage.CreateNew(str(tmp_path / "escape.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    prim = UsdGeom.Xform.Define(stage, "/escape").GetPrim()
    stage.SetDefaultPrim(prim)
    prim.CreateAttribute("tex", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(str(texture)))
    stage.GetRootLayer().Save()
    writer = Sdf.ZipFileWriter.CreateNew(str(tmp_path / "escape.usdz"))
    writer.AddFile(str(tmp_path / "escape.usda"), "escape.usda")
    writer.Save()
    (problem,) = encapsulation_problems(tmp_path / "escape.usdz")
    assert "outside the package" in problem and str(texture) in problem
    assert any("AssetNotInPackage" in p for p in validation_problems(tmp_path / "escape.usdz"))
    # Another version's package is not this version's (its bytes differ).
    other = publish(model_dir, "char_board", entry.parent.parent.parent)  # v002
    problems = package_problems(usdz, other.parent)
    assert any("[char_board.usda]: differs from" in p for p in problems)


def test_latest_asset_folder_and_layer_name_the_same_version(model_dir, tmp_path):
    publish(model_dir, "stone", tmp_path)
    second = publish(model_dir, "stone", tmp_path)
    asset = tmp_path / "stone"
    assert package(asset) == asset / "packages" / "stone_v002.usdz"
    out = tmp_path / "elsewhere.usdz"
    assert package(asset / "stone.usda", out) == out  # the latest pointer
    assert out.read_bytes() == (asset / "packages" / "stone_v002.usdz").read_bytes()
    assert package(second, tmp_path / "layer.usdz").read_bytes() == out.read_bytes()
    assert package(asset / "v001") == asset / "packages" / "stone_v001.usdz"
    assert sorted(p.name for p in asset.iterdir()) == [
        ".latest.lock", "packages", "stone.usda", "v001", "v002"]


def test_an_existing_package_is_never_replaced(packaged):
    _, usdz = packaged
    before = usdz.read_bytes()
    usdz.write_bytes(before[:-1] + b"x")  # someone's file under that name, not ours
    try:
        mine = usdz.read_bytes()
        with pytest.raises(InputError, match=r"char_board_v001\.usdz: exists"):
            package(usdz.parent.parent / "v001")
        assert usdz.read_bytes() == mine
        assert sorted(p.name for p in usdz.parent.iterdir()) == [usdz.name]  # no temporary
    finally:
        usdz.write_bytes(before)


def test_a_damaged_version_is_refused_and_nothing_is_written(model_dir, tmp_path, flip_byte):
    entry = publish(model_dir, "damaged", tmp_path)
    texture = entry.parent / "textures" / "Ks_D.exr"
    flip_byte(texture)
    before = _files(tmp_path)
    with pytest.raises(InputError, match=r"Ks_D\.exr: checksum differs"):
        package(entry)
    with pytest.raises(InputError, match=r"Ks_D\.exr: checksum differs"):
        package(entry, tmp_path / "given.usdz")
    assert _files(tmp_path) == before
    assert not (tmp_path / "damaged" / "packages").exists()


def test_a_package_that_does_not_validate_is_not_written(model_dir, tmp_path, monkeypatch):
    """A node whose MaterialX library lacks the project's nodedefs cannot check the
    shader ids: the package is a problem, nothing is left (folder included)."""
    from pipeline.core.shading import materialx
    from pipeline.publish import validate

    entry = publish(model_dir, "unchecked", tmp_path)
    before = _files(tmp_path)
    monkeypatch.setattr(validate, "shader_library", materialx.standard_libraries)
    with pytest.raises(ValidationError, match=r"unchecked_v001\.usdz: .*does not validate.*"
                                              r"ND_staf_"):
        package(entry)
    assert _files(tmp_path) == before
    assert not (tmp_path / "unchecked" / "packages").exists()


@pytest.mark.parametrize("out, message", [
    ("v001/inside.usdz", "inside the published version"),
    ("textures.zip", "must end in .usdz"),
    ("missing/x.usdz", "no such folder"),
])
def test_bad_outputs_are_refused(model_dir, tmp_path, out, message):
    entry = publish(model_dir, "refused", tmp_path)
    before = _files(tmp_path)
    with pytest.raises(InputError, match=message):
        package(entry, entry.parent.parent / out)
    assert _files(tmp_path) == before
    verify(entry)
    with pytest.raises(InputError, match="no such asset"):
        package(tmp_path / "nope")
    with pytest.raises(InputError, match="neither a published version"):
        package(tmp_path)


def test_the_command_line_packages_a_version_and_publish_usdz_packages_its_own(
        model_dir, tmp_path, capsys):
    entry = publish(model_dir, "cli_board", tmp_path)
    assert main(["package", str(entry.parent), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    path = tmp_path / "cli_board" / "packages" / "cli_board_v001.usdz"
    assert result == {"path": str(path), "bytes": path.stat().st_size}
    assert main(["package", str(entry), "--out", str(tmp_path / "mine.usdz")]) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path / "mine.usdz")
    assert main(["package", str(entry)]) == 1  # exists: one line, exit 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cli_board_v001.usdz: exists" in err
    assert main(["publish", str(model_dir), "--name", "cli_board", "--root", str(tmp_path),
                 "--usdz", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["version"] == "v002"
    assert result["package"] == str(tmp_path / "cli_board" / "packages" /
                                    "cli_board_v002.usdz")
    verify(tmp_path / "cli_board" / "v002")
    assert main(["publish", str(model_dir), "--name", "cli_board", "--root", str(tmp_path),
                 "--usdz"]) == 0
    lines = capsys.readouterr().out.split()
    assert lines == [str(tmp_path / "cli_board" / "v003" / "cli_board.usda"),
                     str(tmp_path / "cli_board" / "packages" / "cli_board_v003.usdz")]
    _same_model(read_asset(lines[1]), read_asset(lines[0]))
    # staf eval takes the package as it takes the version folder.
    for source, out in ((lines[1], "usdz.exr"), (lines[0], "usda.exr")):
        assert main(["eval", source, "--time", "0.4", "--out", str(tmp_path / out)]) == 0
    assert (tmp_path / "usdz.exr").read_bytes() == (tmp_path / "usda.exr").read_bytes()


def test_mitsuba_renders_the_package_as_the_version_folder(packaged, tmp_path):
    """The same scene, textures of the same bytes and the same seed: the same pixels."""
    from pipeline.render.shot import render

    entry, usdz = packaged
    frames = {}
    for key, source in (("folder", entry.parent), ("usdz", usdz)):
        report = render(source, tmp_path / key, [0.0, 1.0], spp=4, resolution=(48, 32))
        assert report["warnings"] == []
        frames[key] = [read_exr_channels(tmp_path / key / f["file"], tuple("RGBA"))
                       for f in report["frames"]]
    for a, b in zip(frames["folder"], frames["usdz"], strict=True):
        np.testing.assert_array_equal(a, b)
    assert np.abs(frames["usdz"][0] - frames["usdz"][1]).max() > 1e-3  # time shows


def test_textures_a_renderer_opens_by_name_come_out_of_the_package(tmp_path):
    """A usdz shot whose dome and preview-surface textures live in the package: Mitsuba
    gets copies (kept as long as the scene description), and renders as from files."""
    from pxr import Sdf, Usd, UsdGeom, UsdLux, UsdShade, UsdUtils

    from pipeline.core.exr import write_exr
    from pipeline.core.usd_stage import open_stage
    from pipeline.render.lookdev import define_camera, define_mesh, uv_sphere
    from pipeline.render.mitsuba_scene import MitsubaScene
    from pipeline.render.usd_scene import read_scene

    rng = np.random.default_rng(0)
    (tmp_path / "tex").mkdir()
    for name, shape in (("sky", (16, 32)), ("albedo", (8, 8))):
        image = rng.uniform(0.1, 1.0, (*shape, 3))
        write_exr(tmp_path / "tex" / f"{name}.exr", {c: image[..., k]
                                                     for k, c in enumerate("RGB")})
    stage = Usd.Stage.CreateNew(str(tmp_path / "shot.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/W").GetPrim())
    material = UsdShade.Material.Define(stage, "/W/Look")
    surface = UsdShade.Shader.Define(stage, "/W/Look/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    texture = UsdShade.Shader.Define(stage, "/W/Look/Albedo")
    texture.CreateIdAttr("UsdUVTexture")
    texture.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("./tex/albedo.exr")
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
        texture.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    define_mesh(stage, "/W/Ball", uv_sphere(0.5, 32, 16), material)
    dome = UsdLux.DomeLight.Define(stage, "/W/Dome")
    dome.CreateTextureFileAttr("./tex/sky.exr")
    define_camera(stage, "/W/Camera", (0, 0, 3), (0, 0, 0), focal=60.0)
    stage.GetRootLayer().Save()
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(tmp_path / "shot.usda")),
                                         str(tmp_path / "shot.usdz"))
    images = {}
    for suffix in ("usda", "usdz"):
        description = read_scene(open_stage(tmp_path / f"shot.{suffix}"))
        images[suffix] = MitsubaScene(description, (24, 24), spp=8).render(0)
    copies = [Path(description.lights[0].texture),
              Path(description.materials["/W/Look"].params["diffuseColor"])]
    assert [p.name for p in copies] == ["sky.exr", "albedo.exr"]
    assert all(p.is_file() and ".usdz" not in str(p) for p in copies)  # names Mitsuba opens
    assert copies[0].read_bytes() == (tmp_path / "tex" / "sky.exr").read_bytes()
    description.packaged.close()
    assert not any(p.exists() for p in copies)
    np.testing.assert_array_equal(images["usda"], images["usdz"])
    assert images["usdz"][..., :3].mean() > 0.01


def _storm_frames(tmp_path, sources):
    from pipeline.render.shot import render

    out = {}
    for key, source in sources.items():
        report = render(source, tmp_path / key, [0.5], renderer="storm", resolution=(96, 64))
        out[key] = (read_exr_channels(tmp_path / key / "frame_0000.5.exr", tuple("RGBA")),
                    report["warnings"])
    return out


def test_the_package_validates_under_blenders_openusd(packaged, blender_problems):
    """The package is clean for every validator of Blender's OpenUSD (either network)
    and for OpenUSD's usdchecker, which allows EXR in a usdz."""
    _, usdz = packaged
    assert blender_problems(usdz) == {}


def test_storm_renders_the_package_as_the_version_folder(packaged, tmp_path):
    """Storm reads the package's EXRs itself, through Ar. OpenUSD 26's Hio reads an EXR
    header in 4096-byte pages and a usdz member returns nothing for a read past its end,
    so a packaged EXR shorter than a page would not open (Storm draws a fallback): the
    publish pads every texture to a page, and a small asset's package renders in Storm
    exactly as its folder does."""
    entry, usdz = packaged
    with zipfile.ZipFile(usdz) as z:
        assert min(i.file_size for i in z.infolist()
                   if i.filename.endswith(".exr")) >= EXR_HEADER_PAGE
    frames = _storm_frames(tmp_path, {"folder": entry.parent, "usdz": usdz})
    assert frames["folder"][1] == [] and frames["usdz"][1] == []
    np.testing.assert_array_equal(frames["folder"][0], frames["usdz"][0])
    assert frames["usdz"][0][..., :3].mean() > 0.01


def test_verify_takes_a_package_beside_its_version_and_one_delivered_alone(packaged,
                                                                          tmp_path, capsys):
    """A package where ``staf package`` put it is checked against its version's manifest;
    a copy on its own (sent to another studio) against its zip's CRCs, its dependencies
    and the validators. A flipped byte in either is refused in one line naming the file
    and the member; before, the command refused every ``.usdz``, naming its folder."""
    from pipeline.publish.package import verify_package

    _, usdz = packaged
    assert verify_package(usdz) == {"version": "v001", "files": len(zipfile.ZipFile(usdz)
                                                                    .infolist()),
                                    "against_manifest": True}
    alone = tmp_path / "delivered" / usdz.name
    alone.parent.mkdir()
    alone.write_bytes(usdz.read_bytes())
    assert verify_package(alone)["against_manifest"] is False
    assert main(["verify", str(alone)]) == 0
    assert "intact" in capsys.readouterr().out
    data = bytearray(alone.read_bytes())
    with zipfile.ZipFile(alone) as z:
        info = z.getinfo("textures/Ks_A.exr")
    name_len, extra_len = (int.from_bytes(data[info.header_offset + o:info.header_offset + o + 2],
                                          "little") for o in (26, 28))  # its local header
    data[info.header_offset + 30 + name_len + extra_len + info.compress_size // 2] ^= 0xFF
    alone.write_bytes(bytes(data))
    with pytest.raises(InputError, match=r"char_board_v001\.usdz\[textures/Ks_A\.exr\]: "
                                         "damaged"):
        verify_package(alone)
    assert main(["verify", str(alone)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "[textures/Ks_A.exr]: damaged" in err[0]
    alone.write_bytes(b"not a zip at all")
    with pytest.raises(InputError, match=r"usdz: not a readable \.usdz package"):
        verify_package(alone)
    assert main(["verify", str(alone), "--repair"]) == 1
    assert "a package is never changed" in capsys.readouterr().err


def test_a_package_that_reads_a_texture_off_this_host_is_refused_by_its_readers(
        packaged, tmp_path):
    """A hand-made ``.usdz`` of the asset whose material names one texture by an absolute
    path of this host: eval and render refuse it, naming the dependency (before: read
    from the host with exit 0, a package that breaks on the next machine)."""
    import shutil

    from pxr import Sdf

    from pipeline.render.shot import render

    entry, _ = packaged
    work = tmp_path / "v001"
    shutil.copytree(entry.parent, work)
    for p in work.rglob("*"):
        p.chmod(0o755 if p.is_dir() else 0o644)
    layer = Sdf.Layer.FindOrOpen(str(work / "char_board_mtl.usdc"))
    host_file = str((entry.parent / "textures" / "Ks_A.exr").absolute())
    changed = []

    def to_host(path):
        spec = layer.GetAttributeAtPath(path) if path.IsPropertyPath() else None
        value = spec.default if spec is not None else None
        if isinstance(value, Sdf.AssetPath) and value.path.endswith("Ks_A.exr"):
            spec.default = Sdf.AssetPath(host_file)
            changed.append(path)

    layer.Traverse(Sdf.Path.absoluteRootPath, to_host)
    assert changed
    layer.Save()
    usdz = tmp_path / "escape.usdz"
    writer = Sdf.ZipFileWriter.CreateNew(str(usdz))
    for rel in ("char_board.usda", "char_board_mtl.usdc", "char_board_geo.usdc",
                *(f"textures/{p.name}" for p in sorted((work / "textures").iterdir())
                  if p.name != "Ks_A.exr")):
        writer.AddFile(str(work / rel), rel)
    writer.Save()
    with pytest.raises(InputError, match=rf"escape\.usdz: depends on {host_file}, outside "
                                         "the package"):
        read_asset(usdz)
    with pytest.raises(InputError, match="outside the package"):
        render(usdz, tmp_path / "frames", [0.5], spp=1, resolution=(8, 8))
    assert not (tmp_path / "frames").exists()
