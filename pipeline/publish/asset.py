"""Versioned USD assets of STAF models: publish, verify (DESIGN.md section 6).

``ROOT/NAME/vNNN/`` holds the entry layer ``NAME.usda`` (defaultPrim
``/NAME``, kind ``component``, assetInfo, upAxis, metersPerUnit), the
textures (tiled, mip-mapped EXR written by OpenImageIO), ``manifest.json``
(sha256 of every file) and ``report.json``. ``ROOT/NAME/NAME.usda`` always
references the latest version and is replaced atomically.

Publishing validates first (name, model), extracts everything into a staging
folder beside the versions, then claims the next free version with one
``rename`` (which fails when another publisher claimed it first: it then
takes the next), so a crash leaves no partial version and nothing published
is ever overwritten. All paths in the layers are anchored relative paths.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core import interrupts
from ..core.color import COLOR_SPACES, ocio_config
from ..core.errors import InputError, StafError, ValidationError
from ..core.folders import (
    read_json_object,
    staging_dir,
    write_failure_reason,
    write_text_atomic,
)
from ..core.manifest import MANIFEST, VERSION_RE, check_version, sha256
from ..core.params import PARAMETER_GROUPS as GROUPS
from ..core.shading.usd_material import define_material
from ..core.staf import StafModel
from . import preview
from .encoding import (
    DISPLAY_BUDGET,
    ERROR_BUDGET,
    EXACT,
    EXR_HEADER_PAGE,
    TIMES,
    Encoding,
    choose_encodings,
    write_tiled,
)
from .validate import validation_problems

NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,63}$")
LATEST_RE = re.compile(r"references = @\./(v\d{3,})/[^@/]+\.usda@")
#: The lock file beside the versions that every write of the latest pointer holds.
LATEST_LOCK = ".latest.lock"


def check_color_spaces(config=None) -> dict[str, str]:
    """The publish colour spaces, each resolved in the OCIO config (name -> its canonical
    name); :class:`InputError` when the config lacks one."""
    config = config or ocio_config()
    out = {}
    for role, name in COLOR_SPACES.items():
        space = config.getColorSpace(name)
        if space is None:
            raise InputError(f"OCIO config has no colour space {name!r} (for {role} textures)")
        out[name] = space.getName()
    return out


def check_name(name: str) -> str:
    """An asset name USD and file systems both take: a USD identifier, no path parts."""
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise InputError(f"asset name {name!r}: use letters, digits and _ (not first a digit, "
                         "at most 64), no path separators")
    return name


def versions(asset_dir: Path) -> list[int]:
    """Published version numbers under ``ROOT/NAME``, ascending."""
    if not asset_dir.is_dir():
        return []
    return sorted(int(m.group(1)) for p in asset_dir.iterdir()
                  if p.is_dir() and (m := VERSION_RE.fullmatch(p.name)))



def _write_texture(path: Path, planes: list[np.ndarray],
                   levels: list[list[np.ndarray]] | None = None,
                   encoding: Encoding = EXACT) -> None:
    """A tiled, MIP-mapped EXR of ``planes`` (``(H, W)`` each, one per channel) stored
    as ``encoding`` says (:mod:`pipeline.publish.encoding`), at least
    :data:`EXR_HEADER_PAGE` bytes long.

    ``levels``: the planes of MIP levels 1, 2 ... (:func:`pipeline.core.downsample.
    mip_shapes`), written as they are; without them OpenImageIO box-filters the
    levels (``maketx``). A file shorter than a header page (a small curve texture)
    is written again with a ``stafHeaderPadding`` header string making up the rest,
    so that it opens in Storm from a package too.
    """
    planes = [encoding.stored(p) for p in planes]
    if levels is not None:
        levels = [[encoding.stored(p) for p in level] for level in levels]
    _write_texture_once(path, planes, levels, encoding)
    short = EXR_HEADER_PAGE - path.stat().st_size
    if short > 0:
        _write_texture_once(path, planes, levels, encoding, padding=" " * (short + 64))
        if path.stat().st_size < EXR_HEADER_PAGE:
            raise StafError(f"{path}: {path.stat().st_size} bytes after padding, fewer than "
                            f"an EXR header page ({EXR_HEADER_PAGE})")


def _write_texture_once(path: Path, planes, levels, encoding: Encoding,
                        padding: str = "") -> None:
    from ..core.interrupts import native

    oiio = native("OpenImageIO")

    def pixels(p):
        return np.ascontiguousarray(np.stack(p, axis=-1).astype(np.float32))

    if levels is None:
        spec = oiio.ImageSpec()
        spec.set_format(oiio.TypeDesc(encoding.pixel_type))
        spec.attribute("compression", encoding.compression)
        spec.attribute("DateTime", "")  # no write time: the same texture, the same bytes
        source = oiio.ImageBuf(pixels(planes))
        if padding:
            source.specmod().attribute("stafHeaderPadding", padding)
        if not oiio.ImageBufAlgo.make_texture(oiio.MakeTxTexture, source, str(path), spec):
            raise StafError(f"{path}: OpenImageIO could not write the texture "
                            f"({write_failure_reason(path) or oiio.geterror()})")
        return
    write_tiled(path, [pixels(level) for level in [planes, *levels]], encoding, padding)


#: The root prim beside an asset's own that holds its preview card: ``/NAME_preview``.
PREVIEW_SUFFIX = "_preview"


def _entry_layer(path: Path, name: str, version: int, model: StafModel,
                 textures: dict[str, dict[str, str]]) -> dict:
    """The version's layers: a small ASCII entry layer ``NAME.usda`` (the model prim, kind,
    assetInfo) that references the material layer ``NAME_mtl.usdc``, and the preview
    card from the geometry layer ``NAME_geo.usdc`` (crate for the bulk data, as asset
    structure guidelines ask); what the material's portable network approximates.

    The card is a root prim of its own, ``/NAME_preview``, beside the default prim
    ``/NAME``, bound to the material there (:func:`_preview_prim`). A reference brings
    a layer's default prim only, so a shot that references the asset to bind its
    material to its own geometry never gets the card, in frame or in its shadows,
    whatever purposes it renders; a DCC or viewer that opens the layer itself (Blender's
    importer with its default options, usdview, QuickLook) shows it. A purpose cannot
    tell the two apart: Blender's importer skips ``proxy`` by default and renders
    ``render``, as shots do."""
    from pxr import Kind, Sdf, Usd, UsdGeom

    def new_layer(file, root, kind=UsdGeom.Xform):
        stage = Usd.Stage.CreateNew(str(path.with_name(file)))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        stage.SetDefaultPrim(kind.Define(stage, root).GetPrim())
        return stage

    # Typed containers: a Scope of materials (not transformable), an Xform of geometry.
    material_layer = new_layer(f"{name}_mtl.usdc", f"/{name}")
    UsdGeom.Scope.Define(material_layer, f"/{name}/mtl")
    _, network = define_material(material_layer, f"/{name}/mtl/STAF", model, textures)
    material_layer.GetRootLayer().Save()
    geometry_layer = new_layer(f"{name}_geo.usdc", "/preview")
    _preview_geometry(geometry_layer, "/preview/card", model)
    geometry_layer.GetRootLayer().Save()

    stage = new_layer(path.name, f"/{name}")
    root = stage.GetDefaultPrim()
    model_api = Usd.ModelAPI(root)
    model_api.SetKind(Kind.Tokens.component)
    model_api.SetAssetName(name)
    model_api.SetAssetVersion(f"v{version:03d}")
    model_api.SetAssetIdentifier(Sdf.AssetPath(f"./{name}.usda"))
    root.GetReferences().AddReference(f"./{name}_mtl.usdc")
    _preview_prim(stage, name, f"./{name}_geo.usdc")
    stage.GetRootLayer().Save()
    return network


def _preview_prim(stage, name: str, geometry: str) -> None:
    """``/NAME_preview``: the preview card (the geometry layer's default prim, as a
    payload), bound to ``/NAME/mtl/STAF``; the binding is authored in ``stage``'s own
    layer, where the material's path is ``stage``'s (a binding through a reference
    could not reach outside the referenced prim)."""
    from pxr import UsdGeom, UsdShade

    card = UsdGeom.Xform.Define(stage, f"/{name}{PREVIEW_SUFFIX}").GetPrim()
    card.GetPayloads().AddPayload(geometry)
    mesh = stage.OverridePrim(card.GetPath().AppendChild("card"))
    UsdShade.MaterialBindingAPI.Apply(mesh).Bind(
        UsdShade.Material(stage.GetPrimAtPath(f"/{name}/mtl/STAF")))


def _preview_geometry(stage, path: str, model: StafModel) -> None:
    """A flat square the size of the sample at ``path``, facing +y, ``st`` (0, 0) at the
    maps' bottom-left corner (the entry layer binds it to the material)."""
    from pxr import Gf, Sdf, UsdGeom, Vt

    size = float((model.metadata or {}).get("sample_size_m", 0.1))
    h = size / 2
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr([Gf.Vec3f(-h, 0, h), Gf.Vec3f(h, 0, h), Gf.Vec3f(h, 0, -h),
                           Gf.Vec3f(-h, 0, -h)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    mesh.CreateNormalsAttr([Gf.Vec3f(0, 1, 0)] * 4)
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    mesh.CreateExtentAttr([Gf.Vec3f(-h, 0, -h), Gf.Vec3f(h, 0, h)])
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    # st (0, 0) at the texture's bottom-left (USD/MaterialX convention), v away from +z.
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                 UsdGeom.Tokens.vertex)
    st.Set(Vt.Vec2fArray([Gf.Vec2f(0, 0), Gf.Vec2f(1, 0), Gf.Vec2f(1, 1), Gf.Vec2f(0, 1)]))


def publish(model_dir: str | os.PathLike, name: str, root: str | os.PathLike, *,
            for_scene: str | os.PathLike | None = None, resolution: int | None = None,
            preview_keyframes=preview.KEYFRAMES, preview_size: int = preview.SIZE,
            display_budget: float = DISPLAY_BUDGET, lossy: bool = True) -> Path:
    """Publish a model folder as the next version of ``ROOT/NAME``; the entry layer.

    The steps of a studio publish, each testable alone: :func:`collect` (the model,
    trimmed for a shot if asked; the destination checked), then inside
    :func:`publishing` (a staging folder; a failure report if anything stops)
    :func:`extract` (the version's files), :func:`validate` (USD and the project's
    checks: a problem blocks the rest) and :func:`integrate` (one rename claims the
    version; latest moves).

    With ``for_scene`` (or ``resolution``), only what that shot needs is published
    (:mod:`pipeline.publish.trim`: the curve samples its frames reach, constant
    parameters folded to maps, maps no larger than ``resolution``, or than the shot's
    cameras need when it is not given: :func:`pipeline.publish.trim.scene_resolution`),
    as the next version of a stream beside the asset's own (:func:`trim_stream`), so
    ``ROOT/NAME/NAME.usda`` stays the full asset for every other shot; the report
    says what was left out.

    ``preview_keyframes`` and ``preview_size``: the global times and the largest side
    (texels) of the UsdPreviewSurface fallback's maps (:mod:`pipeline.publish.preview`).
    ``display_budget`` and ``lossy``: what the textures' encodings may cost in the
    image, and whether lossy ones are tried (:mod:`pipeline.publish.encoding`).

    Raises
    ------
    InputError
        Bad name or model folder (nothing is written).
    ValidationError
        The staged version does not validate (no version; a failure report).
    """
    check_name(name)
    # Read (and so validated) before anything is written; held by the steps alone.
    return _run_steps(collect(StafModel.read(model_dir), Path(model_dir), Path(root) / name,
                              name,
                              for_scene=for_scene, resolution=resolution,
                              preview_keyframes=preview_keyframes,
                              preview_size=preview_size, display_budget=display_budget,
                              lossy=lossy))


def _run_steps(collected: Collected) -> Path:
    with publishing(collected) as staging:
        return integrate(validate(extract(collected, staging))).entry


def trim(asset: str | os.PathLike, scene: str | os.PathLike, *,
         resolution: int | None = None) -> Path:
    """Trim a published version for ``scene`` into its shot stream; the entry layer.

    ``asset``: a version's entry layer or folder, or the latest pointer
    ``ROOT/NAME/NAME.usda`` or its folder (the current version); the trimmed package is the
    next version of ``ROOT/NAME/shots/SHOT`` (:func:`trim_stream`), as
    ``publish --for-scene`` would have written it from the model.
    """
    from ..core.shading.usd_material import read_asset

    asset = Path(asset)
    if not asset.exists():
        raise InputError(f"{asset}: no such asset")
    version_dir = _version_dir(asset)
    if not VERSION_RE.fullmatch(version_dir.name):
        raise InputError(f"{asset}: is neither a version nor an asset's latest pointer")
    name = check_name(version_dir.parent.name)
    if version_dir.parent.parent.name == SHOTS:
        raise InputError(f"{asset}: is a trimmed package already; trim the full asset")
    model = read_asset(version_dir)
    return _run_steps(collect(model, version_dir, version_dir.parent, name, for_scene=scene,
                              resolution=resolution, in_texture_gauge=True))


#: The folder of an asset's trimmed streams: ``ROOT/NAME/shots/SHOT/vNNN``.
SHOTS = "shots"


def trim_stream(asset_dir: Path, for_scene, resolution) -> Path:
    """The version stream of a trimmed publish: ``ROOT/NAME/shots/SHOT`` for a scene
    ``SHOT.usda``, ``ROOT/NAME/shots/res<N>`` for a resolution alone."""
    if for_scene is None:
        return asset_dir / SHOTS / f"res{int(resolution)}"
    shot = Path(for_scene).stem
    if not NAME_RE.fullmatch(shot):
        raise InputError(f"{for_scene}: shot name {shot!r} (the scene file's stem) must be a "
                         "USD identifier to name its trimmed stream")
    return asset_dir / SHOTS / shot


def _version_dir(path: Path) -> Path:
    """The version folder ``path`` names: itself (a version folder), the folder of its
    entry layer, or for the latest pointer ``ROOT/NAME/NAME.usda`` (no manifest beside
    it), or a stream folder ``ROOT/NAME`` holding it, the version it references."""
    if path.is_dir() and not VERSION_RE.fullmatch(path.name):
        pointers = sorted(path.glob("*.usda"))  # a stream holds its latest pointer only
        if len(pointers) == 1:
            path = pointers[0]
    if not path.is_file():
        return path
    if not (path.parent / MANIFEST).is_file():
        latest = LATEST_RE.search(path.read_text(errors="replace"))
        if latest:
            return path.parent / latest[1]
    return path.parent


@dataclass
class Collected:
    """What :func:`collect` gathers: the model to publish (trimmed for a shot if asked),
    where it came from, and the version stream it goes to. ``in_texture_gauge``: the
    model is a published one's (its values as stored), kept in the gauge it came in so
    that trimming rounds nothing again."""

    model: StafModel
    source: Path
    name: str
    stream: Path
    trim_report: dict | None
    started: float
    in_texture_gauge: bool = False
    preview_keyframes: tuple = preview.KEYFRAMES
    preview_size: int = preview.SIZE
    display_budget: float = DISPLAY_BUDGET
    lossy: bool = True


@dataclass
class Extracted:
    """A version written into ``staging`` by :func:`extract`, numbered ``version``;
    ``problems``: what :func:`validate` found (empty: it validates)."""

    collected: Collected
    staging: Path
    version: int
    model: StafModel
    textures: dict
    mip_report: dict
    encoding_report: dict
    problems: list[str] | None = None


@dataclass
class Integrated:
    """A published version: its folder and entry layer."""

    version_dir: Path
    entry: Path


def collect(model: StafModel, source: Path, asset_dir: Path, name: str, *, for_scene=None,
            resolution=None, in_texture_gauge: bool = False,
            preview_keyframes=preview.KEYFRAMES, preview_size: int = preview.SIZE,
            display_budget: float = DISPLAY_BUDGET, lossy: bool = True) -> Collected:
    """The first step: trim ``model`` for the shot if asked (:func:`trim_stream`) and check
    the destination and the preview's options; nothing is written."""
    preview_keyframes = tuple(float(t) for t in preview_keyframes)
    if not np.isfinite(preview_keyframes).all():
        raise InputError(f"--preview-keyframes: times must be finite, got {preview_keyframes}")
    if int(preview_size) < 1:
        raise InputError(f"--preview-size must be at least 1 texel, got {preview_size}")
    if not float(display_budget) > 0:
        raise InputError(f"--display-budget must be positive, got {display_budget} steps")
    t0 = time.time()
    check_color_spaces()
    trim_report = None
    stream = asset_dir
    if for_scene is not None or resolution is not None:
        from .trim import scene_resolution, scene_times, trim_model

        stream = trim_stream(asset_dir, for_scene, resolution)
        # Once the asset is published, its materials' times only (a shot that uses it
        # not at all is refused); a first publish's shot cannot reference it yet.
        times = scene_times(for_scene, asset_dir if versions(asset_dir) else None) \
            if for_scene is not None else np.asarray(model.time.times, np.float64)
        estimate = None
        if resolution is None:  # what the shot's cameras need
            estimate = {"resolution": None, "reason": f"{model.n_curves} curve sets: full "
                        "maps"} if model.n_curves > 1 else \
                scene_resolution(for_scene, model.A.shape[:2])
            resolution = estimate["resolution"]
        full = model
        model, trim_report = trim_model(model, times, resolution=resolution)
        trim_report["resolution_from_cameras"] = estimate
        trim_report["scene"] = None if for_scene is None else str(Path(for_scene).resolve())
        trim_report["bytes_left_out"] = _raw_bytes(full) - _raw_bytes(model)
    _check_destination(asset_dir.parent, asset_dir)
    if stream != asset_dir:
        _check_destination(stream.parent, stream)
    return Collected(model, Path(source), name, stream, trim_report, t0, in_texture_gauge,
                     preview_keyframes, int(preview_size), float(display_budget), bool(lossy))


@contextlib.contextmanager
def publishing(collected: Collected):
    """The staging folder the other steps work in (removed unless integrated); on a
    failure a report in the stream's ``publish-failures/`` (best effort; none for an
    interrupt, which changes nothing), and the folders this publish created, when it
    made no version, removed (the report's kept)."""
    stream = collected.stream
    created = [d for d in (stream, *stream.parents) if not d.exists()]
    try:
        with staging_dir(stream, ".staging-") as staging:
            yield staging
    except BaseException as exc:
        with interrupts.held():  # the clean-up runs whole, even under a second Ctrl-C
            if not isinstance(exc, KeyboardInterrupt):
                _failure_report(collected, exc)
            if created and not versions(stream):
                with contextlib.suppress(OSError):
                    (stream / "publish-failures").rmdir()  # only when empty
                with contextlib.suppress(OSError):
                    for folder in created:  # innermost first; stops at a kept one
                        folder.rmdir()
        raise


def _failure_report(collected: Collected, exc: BaseException) -> None:
    """What was tried and why it stopped (no version was made). Best effort: on a full
    or read-only disk the report cannot be written either, and the reason the publish
    failed is what the user must see."""
    failures = collected.stream / "publish-failures"
    with contextlib.suppress(OSError):
        failures.mkdir(exist_ok=True)
        write_text_atomic(
            failures / f"{time.strftime('%Y%m%dT%H%M%S')}-{uuid.uuid4().hex[:8]}.json",
            json.dumps({"format": "staf-publish-report", "version": 1,
                        "asset": collected.name, "model": str(collected.source.resolve()),
                        "ok": False, "error": f"{type(exc).__name__}: {exc}",
                        "seconds": round(time.time() - collected.started, 3)},
                       indent=1) + "\n")


def _check_destination(root: Path, asset_dir: Path) -> None:
    """Refuse a ``--root`` that is not a folder and an asset folder that is a link (a
    version is never written through one: it could land in another asset's tree)."""
    if root.exists() and not root.is_dir():
        raise InputError(f"{root}: --root exists and is not a folder")
    if asset_dir.is_symlink():
        target = os.readlink(asset_dir)
        state = "a dangling symbolic link" if not asset_dir.exists() else "a symbolic link"
        raise InputError(f"{asset_dir}: is {state} (to {target}); publish into the real "
                         "folder instead")
    if asset_dir.exists() and not asset_dir.is_dir():
        raise InputError(f"{asset_dir}: exists and is not a folder")


def extract(collected: Collected, staging: Path) -> Extracted:
    """Write the version into ``staging``, numbered as the stream's next version: the
    model in its texture gauge (:meth:`~pipeline.core.staf.StafModel.texture_gauge`),
    its factor textures (with their MIP levels) each encoded by measured error
    (:func:`~pipeline.publish.encoding.choose_encodings`), textures identical to an
    earlier version's as hard links to it (:func:`_link_unchanged`), layers, report
    and manifest."""
    model = collected.model if collected.in_texture_gauge else \
        collected.model.texture_gauge()
    # The gauge predicts what the paper's did, which no later step needs: both at once
    # were 1.3 GB more at 4096^2.
    collected.model, collected.in_texture_gauge = model, True
    tex_dir = staging / "textures"
    tex_dir.mkdir()
    textures: dict[str, dict[str, str]] = {}
    mips, mip_report = _mip_levels(model)
    encodings, error, display = choose_encodings(
        model, display_budget=collected.display_budget, lossy=collected.lossy)
    encoded = {}
    for group, ks in GROUPS.items():
        textures[group] = {}
        for factor in ("A", "D", "R", "O"):
            file = f"{group}_{factor}.exr"
            encoding = encodings[group][factor]
            _write_texture(tex_dir / file, [getattr(model, factor)[..., k] for k in ks],
                           None if mips is None else
                           [[getattr(m, factor)[..., k] for k in ks] for m in mips],
                           encoding)
            encoded[file] = {**encoding.as_dict(), "bytes": (tex_dir / file).stat().st_size}
            textures[group][factor] = f"./textures/{file}"
        file = f"{group}_phi.exr"
        _write_texture(tex_dir / file, [np.asarray(model.phi[k].samples,
                                                   np.float32)[None, :] for k in ks])
        textures[group]["phiTexture"] = f"./textures/{file}"
        for c, curves in enumerate(model.extra_phi, start=1):  # several curve sets
            file = f"{group}_phi{c}.exr"
            _write_texture(tex_dir / file, [np.asarray(curves[k].samples,
                                                       np.float32)[None, :] for k in ks])
            textures[group].setdefault("sets", []).append(f"./textures/{file}")
    if model.n_curves > 1:
        _write_texture(tex_dir / "curve_labels.exr", [model.labels.astype(np.float32)])
        for group in textures:
            textures[group]["labels"] = "./textures/curve_labels.exr"
    textures["preview"] = preview.bake(model, tex_dir, keyframes=collected.preview_keyframes,
                                       size=collected.preview_size, relative_to=staging)
    encoding_report = {
        "gauge": "texture_gauge: phi over [0, 1], largest rate below a power of two",
        "error_budget": ERROR_BUDGET, "times": [float(TIMES[0]), float(TIMES[-1]), TIMES.size],
        "textures": encoded, "evaluation_error": {k: round(v, 7) for k, v in error.items()},
        "display_error": display,
        "shared": _link_unchanged(tex_dir, _asset_root(collected.stream))}
    extracted = Extracted(collected, staging, max(versions(collected.stream), default=0) + 1,
                          model, textures, mip_report, encoding_report)
    _stamp(extracted)
    return extracted


def _asset_root(stream: Path) -> Path:
    """``ROOT/NAME`` of a version stream (itself, or ``ROOT/NAME/shots/SHOT``'s)."""
    return stream.parent.parent if stream.parent.name == SHOTS else stream


def _published_files(asset_dir: Path) -> dict[str, Path]:
    """sha256 -> a file of a published version of the asset (its own and its shot
    streams'), from their manifests; the newest version's first."""
    manifests = sorted((*asset_dir.glob(f"v*/{MANIFEST}"),
                        *asset_dir.glob(f"{SHOTS}/*/v*/{MANIFEST}")),
                       key=lambda p: p.stat().st_mtime, reverse=True)
    out: dict[str, Path] = {}
    for manifest in manifests:
        if not VERSION_RE.fullmatch(manifest.parent.name):
            continue
        with contextlib.suppress(InputError):
            files = read_json_object(manifest).get("files")
            for rel, digest in (files.items() if isinstance(files, dict) else ()):
                out.setdefault(digest, manifest.parent / rel)
    return out


def _link_unchanged(tex_dir: Path, asset_dir: Path) -> dict[str, str]:
    """Replace each staged texture that an earlier version holds byte for byte with a
    hard link to that file; ``{texture: the file it links to, relative to ROOT/NAME}``.

    A version's files are read-only once integrated (:func:`_seal`), so a linked file
    cannot change under an older version; the earlier file is checked against its
    digest before it is shared, and a link that cannot be made (another file system,
    no permission) leaves the written copy."""
    published = _published_files(asset_dir) if asset_dir.is_dir() else {}
    shared = {}
    for path in sorted(tex_dir.iterdir()):
        earlier = published.get(digest := sha256(path))
        if earlier is None or earlier.is_symlink() or not earlier.is_file() or \
                earlier.stat().st_size != path.stat().st_size or sha256(earlier) != digest:
            continue
        link = path.with_name(f".{path.name}.link")
        try:
            os.link(earlier, link)
            os.replace(link, path)
        except OSError:
            link.unlink(missing_ok=True)
            continue
        shared[path.name] = str(earlier.relative_to(asset_dir))
    return shared


def _seal(version_dir: Path, *, writable: bool = False) -> None:
    """Make a version's files read-only (``writable``: its own layers, report and
    manifest writable again, to restamp them; never the textures, which may be
    shared with another version)."""
    for path in version_dir.rglob("*"):
        if not path.is_file() or path.is_symlink():
            continue
        if writable and path.parent.name == "textures":
            continue
        mode = path.stat().st_mode
        path.chmod(mode | 0o200 if writable else mode & ~0o222)


def _stamp(extracted: Extracted) -> None:
    """The parts that carry the version number: layers, report, manifest."""
    c, staging, version = extracted.collected, extracted.staging, extracted.version
    network = _entry_layer(staging / f"{c.name}.usda", c.name, version, extracted.model,
                           extracted.textures)
    (staging / "report.json").unlink(missing_ok=True)
    (staging / MANIFEST).unlink(missing_ok=True)
    payload = sorted(p for p in staging.rglob("*") if p.is_file())
    (staging / "report.json").write_text(json.dumps({
        "format": "staf-publish-report", "version": 1, "asset": c.name,
        "asset_version": f"v{version:03d}", "model": str(c.source.resolve()),
        "files": len(payload), "bytes": sum(p.stat().st_size for p in payload),
        "bytes_shared": sum((staging / "textures" / f).stat().st_size
                            for f in extracted.encoding_report["shared"]),
        "seconds": round(time.time() - c.started, 3), "trim": c.trim_report,
        "mip_levels": extracted.mip_report, "encoding": extracted.encoding_report,
        "portable_network": network, "preview": _preview_report(extracted, payload),
        "ok": True}, indent=1) + "\n")
    files = sorted(p for p in staging.rglob("*") if p.is_file() and p.name != MANIFEST)
    manifest = {"format": "staf-asset-manifest", "version": 1, "asset": c.name,
                "asset_version": f"v{version:03d}",
                "files": {str(p.relative_to(staging)): sha256(p) for p in files}}
    (staging / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")


def _preview_report(extracted: Extracted, payload: list[Path]) -> dict:
    """What the UsdPreviewSurface fallback holds and costs: its keyframes, size, clipped
    texels and bytes, and that as a share of the version's."""
    spec = extracted.textures["preview"]
    total = sum(p.stat().st_size for p in payload)
    return {"time": spec["time"], "keyframes": [t for t, _ in spec["keyframes"]],
            "size": spec["size"], "clipped": spec["clipped"], "bytes": spec["bytes"],
            "share_of_version": round(spec["bytes"] / total, 4) if total else 0.0}


def validate(extracted: Extracted) -> Extracted:
    """Every ``pxr.UsdValidation`` validator and the project's checks on the staged entry
    layer (:func:`~pipeline.publish.validate.validation_problems`); a problem blocks
    integration.

    Raises
    ------
    ValidationError
        Naming the first problem and how many there are.
    """
    c = extracted.collected
    extracted.problems = validation_problems(extracted.staging / f"{c.name}.usda")
    if extracted.problems:
        raise ValidationError(f"{c.name} v{extracted.version:03d} does not validate ("
                              f"{len(extracted.problems)} problem(s); nothing published): "
                              f"{extracted.problems[0]}")
    return extracted


def integrate(extracted: Extracted) -> Integrated:
    """Claim the version with one rename and move the stream's latest pointer (together:
    an interrupt waits until both are done). Another publish that took the number
    first: the next one, restamped and validated again."""
    if extracted.problems is None:
        raise ValueError("integrate() needs a validated version (validate() first)")
    c = extracted.collected
    while True:
        target = c.stream / f"v{extracted.version:03d}"
        with interrupts.deferred():
            _seal(extracted.staging)
            try:
                os.rename(extracted.staging, target)  # atomic; fails if the number is taken
            except OSError:
                if not target.exists():
                    raise
            else:
                interrupts.record_committed(target)
                _update_latest(c.stream, c.name)
                return Integrated(target, target / f"{c.name}.usda")
        extracted.version = max(versions(c.stream), default=extracted.version) + 1
        _seal(extracted.staging, writable=True)
        _stamp(extracted)
        validate(extracted)


def _mip_levels(model: StafModel):
    """The factor maps' MIP levels, fitted so that each predicts what the finer texels
    average to (:mod:`pipeline.core.downsample`), and what the report says of them.
    Several curve sets: none (the texture writer box-filters), as a coarse texel
    would need every set it covers."""
    from ..core.downsample import levels_error, mip_levels

    if model.n_curves > 1:
        return None, {"method": "box", "reason": f"{model.n_curves} curve sets"}
    t0 = time.perf_counter()
    levels = mip_levels(model)
    errors = [{"shape": list(level.shape),
               "rms": round(max(e["rms"] for e in err.values()), 6),
               "max": round(max(e["max"] for e in err.values()), 6)}
              for level, err in zip(levels, levels_error(model, levels), strict=True)]
    return levels, {"method": "fitted", "levels": errors,
                    "seconds": round(time.perf_counter() - t0, 3)}


def _raw_bytes(model: StafModel) -> int:
    """Uncompressed float32 bytes of a model's maps and curves (what trimming saves)."""
    maps = 4 * model.A.size * 4
    curves = sum(len(p.samples) for curves in (model.phi, *model.extra_phi) for p in curves) * 4
    return int(maps + curves)


@contextlib.contextmanager
def _latest_lock(asset_dir: Path):
    """Hold ``ROOT/NAME/.latest.lock`` exclusively, waiting in turn.

    The highest version is read and the pointer written under it, so two publishes
    never leave the pointer on the lower of their versions. The lock is a POSIX record
    lock (``fcntl(F_SETLKW)``), the kind an NFS server arbitrates between hosts (NLM,
    or NFSv4's own locks; Linux turns ``flock`` into one there anyway), so the tests on
    a local disk check the semantics a studio's file server gives. It is no lock
    *file*: the kernel (or the server, when a host's lease ends) drops it when its
    holder dies, even by SIGKILL, so none outlives its run and none is ever stale.
    Record locks belong to a process, not to a file descriptor: threads of one process
    take turns on :data:`_LATEST_THREADS` first.
    """
    with _LATEST_THREADS:
        fd = os.open(asset_dir / LATEST_LOCK, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.lockf(fd, fcntl.LOCK_EX)
            yield
        finally:
            os.close(fd)  # and the lock with it


#: Threads of one process publishing at once (a record lock does not exclude them).
_LATEST_THREADS = threading.Lock()


def stream_name(stream: Path) -> str:
    """The asset name of a version stream: ``ROOT/NAME`` or ``ROOT/NAME/shots/SHOT``."""
    return stream.parent.parent.name if stream.parent.name == SHOTS else stream.name


def latest_version(stream: Path) -> int | None:
    """The version a stream's latest pointer ``NAME.usda`` references (None: none)."""
    pointer = stream / f"{stream_name(stream)}.usda"
    found = LATEST_RE.search(pointer.read_text(errors="replace")) if pointer.is_file() \
        else None
    return int(found[1][1:]) if found else None


def repair_latest(stream: Path) -> tuple[int | None, int] | None:
    """Point a stream's ``NAME.usda`` at its highest version where it lags (a publish
    killed between its version's rename and the pointer's write); ``(was, now)`` when it
    was rewritten, else None."""
    if not versions(stream):
        raise InputError(f"{stream}: no published versions")
    with _latest_lock(stream):
        was, now = latest_version(stream), max(versions(stream))
        if was == now:
            return None
        _write_latest(stream, stream_name(stream), now)
    return was, now


def _update_latest(asset_dir: Path, name: str) -> None:
    """``ROOT/NAME/NAME.usda`` referencing the highest published version (atomic, under
    :func:`_latest_lock`)."""
    with _latest_lock(asset_dir):
        _write_latest(asset_dir, name, max(versions(asset_dir)))


def _write_latest(asset_dir: Path, name: str, latest: int) -> None:
    """The latest pointer to version ``latest``, with the version's preview card beside it
    (a reference brings the default prim only; the card's binding is authored here,
    where ``/NAME/mtl/STAF`` is this layer's path)."""
    card = f"{name}{PREVIEW_SUFFIX}"
    text = f"""#usda 1.0
(
    defaultPrim = "{name}"
    doc = "Latest published version of {name}; rewritten atomically by staf publish."
    metersPerUnit = 1
    upAxis = "Y"
)

def Xform "{name}" (
    prepend references = @./v{latest:03d}/{name}.usda@
)
{{
}}

def Xform "{card}" (
    prepend payload = @./v{latest:03d}/{name}_geo.usdc@
)
{{
    over "card" (
        prepend apiSchemas = ["MaterialBindingAPI"]
    )
    {{
        rel material:binding = </{name}/mtl/STAF>
    }}
}}
"""
    write_text_atomic(asset_dir / f"{name}.usda", text)


def verify_stream(path: str | os.PathLike, *, repair: bool = False) -> dict:
    """:func:`verify` what ``path`` names; for a stream (``ROOT/NAME``, a shot stream, or
    its latest pointer ``NAME.usda``) its latest version, after checking that the pointer
    is on the highest version (``repair``: moving it there, :func:`repair_latest`).

    Returns
    -------
    :func:`verify`'s summary with ``repaired``: ``(was, now)`` version names when the
    pointer was moved, else None.

    Raises
    ------
    InputError
        As :func:`verify`; a pointer that lags, without ``repair``.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such asset")
    stream = path if path.is_dir() and not VERSION_RE.fullmatch(path.name) else \
        path.parent if path.is_file() and not (path.parent / MANIFEST).is_file() else None
    repaired = None
    if stream is not None and versions(stream):
        was, highest = latest_version(stream), max(versions(stream))
        if was != highest:
            pointer = stream / f"{stream_name(stream)}.usda"
            if not repair:
                raise InputError(f"{pointer}: points to "
                                 f"{'nothing' if was is None else f'v{was:03d}'} while "
                                 f"v{highest:03d} is the highest version (a publish stopped "
                                 "between the two; staf verify --repair moves it)")
            moved = repair_latest(stream)
            repaired = moved and tuple(None if v is None else f"v{v:03d}" for v in moved)
        path = stream / f"v{highest:03d}"
    elif stream is not None:
        raise InputError(f"{path}: holds no published version")
    return {**verify(path), "repaired": repaired}


def verify(version_dir: str | os.PathLike) -> dict:
    """Re-check a published version (a folder, its entry layer or a latest pointer)
    against its manifest (:func:`pipeline.core.manifest.check_version`).

    Raises
    ------
    InputError
        Naming the first missing, extra or altered file.
    """
    return check_version(_version_dir(Path(version_dir)))
