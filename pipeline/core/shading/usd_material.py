"""A STAF model as a USD material, and back: the TimeVaryingMaterial schema's reader/writer.

:func:`define_material` writes a ``UsdShade.Material`` with the
``StafTimeVaryingMaterialAPI`` (texture paths, phi samples, capture
metadata) and its MaterialX network (``outputs:mtlx:surface``), built from
the same document :func:`pipeline.core.shading.materialx.material_document`
validates against the MaterialX libraries. :func:`read_material` and
:func:`read_asset` read a model back from the layer and its textures alone.
Publishing and rendering both use this module; neither reaches into the other.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..color import COLOR_SPACES
from ..errors import InputError
from ..params import PARAMETER_GROUPS as GROUPS
from ..staf import StafModel
from .schema import API_NAME, CURVE_SET_API, register

FACTORS = ("A", "D", "R", "O")

_USD_TYPES = {"float": "Float", "color3": "Color3f", "vector4": "Float4", "vector3": "Float3",
              "vector2": "Float2",
              "integer": "Int", "filename": "Asset", "string": "String", "boolean": "Bool",
              "matrix44": "Matrix4d"}


def texture_color_space(group: str, factor: str) -> str:
    """The colour space of one factor texture (``factor`` in A, D, R, O, phiTexture)."""
    return COLOR_SPACES["colour" if group == "Kd" and factor in ("A", "D") else "data"]


def define_material(stage, path: str, model: StafModel, textures: dict):
    """Define the TimeVaryingMaterial for ``model`` at ``path`` on ``stage``.

    Parameters
    ----------
    textures
        Per parameter group (``Kd``, ``Ks``, ``sigma``): ``{"A", "D", "R", "O",
        "phiTexture": anchored asset path}``, with ``"sets"`` (the extra curve
        sets' curve textures) and ``"labels"`` for several curve sets; and
        optionally ``"preview"`` (:func:`pipeline.publish.preview.bake`'s spec): a
        UsdPreviewSurface fallback on the universal render context.

    Returns
    -------
    ``(material, network)``: the ``UsdShade.Material``, and what its portable network
    approximates (:func:`_mtlx_network`).
    """
    from pxr import Sdf, UsdShade, Vt

    register()
    material = UsdShade.Material.Define(stage, path)
    prim = material.GetPrim()
    prim.ApplyAPI(API_NAME)
    for group in GROUPS:
        for factor in (*FACTORS, "phiTexture"):
            attr = prim.GetAttribute(f"staf:{group}:{factor}")
            attr.Set(Sdf.AssetPath(textures[group][factor]))
            attr.SetColorSpace(texture_color_space(group, factor))
    _write_curves(prim, "staf:", model.phi)
    if model.n_curves > 1:
        _curve_sets(prim, model, textures)
    network = _mtlx_network(stage, material, model, textures)
    if "preview" in textures:
        _preview_surface(stage, material, textures["preview"])
    meta = model.metadata or {}
    prim.GetAttribute("staf:sample:process").Set(str(meta.get("process", "")))
    prim.GetAttribute("staf:sample:source").Set(str(meta.get("source", "")))
    prim.GetAttribute("staf:capture:start").Set(str(model.time.start or ""))
    prim.GetAttribute("staf:capture:durationSeconds").Set(float(model.time.duration_s))
    prim.GetAttribute("staf:capture:frameTimes").Set(Vt.DoubleArray.FromNumpy(
        np.asarray(model.time.times, np.float64)))
    return material, network


#: The preview network's shaders, under the material (outside the stafNetwork variants).
PREVIEW_SHADERS = {"surface": "PreviewSurface", "st": "PreviewTexCoord",
                   "diffuse": "PreviewDiffuse", "roughness": "PreviewRoughness",
                   "specular": "PreviewSpecular"}


def _preview_surface(stage, material, preview: dict) -> None:
    """A UsdPreviewSurface on the universal render context (``outputs:surface``): diffuse
    colour, roughness and specular (specular workflow) read from UsdUVTextures whose
    file is time-sampled at the preview's keyframes (time code = global time), its
    default the maps at the preview time. Renderers with a MaterialX context (Storm)
    take the MaterialX network; consumers that read UsdPreviewSurface only take this."""
    from pxr import Sdf, UsdShade

    base = material.GetPath()

    def shader(key, shader_id):
        node = UsdShade.Shader.Define(stage, base.AppendChild(PREVIEW_SHADERS[key]))
        node.CreateIdAttr(shader_id)
        return node

    surface = shader("surface", "UsdPreviewSurface")
    surface.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    st = shader("st", "UsdPrimvarReader_float2")
    st.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    st_out = st.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    default = next(files for t, files in preview["keyframes"] if t == preview["time"])
    for name, target, output, typ in (
            ("diffuse", "diffuseColor", "rgb", Sdf.ValueTypeNames.Color3f),
            ("roughness", "roughness", "r", Sdf.ValueTypeNames.Float),
            ("specular", "specularColor", "rgb", Sdf.ValueTypeNames.Color3f)):
        texture = shader(name, "UsdUVTexture")
        file = texture.CreateInput("file", Sdf.ValueTypeNames.Asset)
        file.Set(Sdf.AssetPath(default[name]))
        for t, files in preview["keyframes"]:
            file.Set(Sdf.AssetPath(files[name]), float(t))
        texture.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(
            "sRGB" if name == "diffuse" else "raw")
        for wrap in ("wrapS", "wrapT"):
            texture.CreateInput(wrap, Sdf.ValueTypeNames.Token).Set("clamp")
        texture.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st_out)
        surface.CreateInput(target, typ).ConnectToSource(
            texture.CreateOutput(output, typ))
    material.CreateSurfaceOutput().ConnectToSource(
        surface.CreateOutput("surface", Sdf.ValueTypeNames.Token))


def _write_curves(prim, prefix: str, curves) -> None:
    """One curve set's phiSamples, jMin and jMax under ``prefix`` (``staf:`` for set 0,
    ``staf:curveSet:set<c>:`` for the others): a colour group's channels as float3."""
    from pxr import Gf, Vt

    for group, ks in GROUPS.items():
        samples = np.stack([np.asarray(curves[k].samples, np.float32) for k in ks], -1)
        lo = [float(curves[k].domain[0]) for k in ks]
        hi = [float(curves[k].domain[1]) for k in ks]
        if len(ks) == 3:
            values = Vt.Vec3fArray.FromNumpy(samples), Gf.Vec3f(*lo), Gf.Vec3f(*hi)
        else:
            values = Vt.FloatArray.FromNumpy(samples[:, 0]), lo[0], hi[0]
        for name, value in zip(("phiSamples", "jMin", "jMax"), values, strict=True):
            prim.GetAttribute(f"{prefix}{group}:{name}").Set(value)


def curve_set_prefix(c: int) -> str:
    """Where curve set ``c`` >= 1 lives: the ``StafCurveSetAPI`` instance ``set<c>``."""
    return f"staf:curveSet:set{c}:"


def _curve_sets(prim, model: StafModel, textures) -> None:
    """Curve sets 1..K-1 (StafCurveSetAPI instances) and the label texture."""
    from pxr import Sdf

    prim.GetAttribute("staf:curveCount").Set(model.n_curves)
    labels = prim.GetAttribute("staf:curveLabels")
    labels.Set(Sdf.AssetPath(textures["Kd"]["labels"]))
    labels.SetColorSpace(COLOR_SPACES["data"])
    for c, curves in enumerate(model.extra_phi, start=1):
        prim.ApplyAPI(CURVE_SET_API, f"set{c}")
        prefix = curve_set_prefix(c)
        for group in GROUPS:
            tex = prim.GetAttribute(f"{prefix}{group}:phiTexture")
            tex.Set(Sdf.AssetPath(textures[group]["sets"][c - 1]))
            tex.SetColorSpace(COLOR_SPACES["data"])
        _write_curves(prim, prefix, curves)


# Written as every node's global time before the network goes to USD, then found again
# and replaced by a connection to the material's inputs:staf:time.
_TIME_SENTINEL = -98765.0  # MaterialX writes floats with 6 digits: this one survives
#: The variants of a material's ``stafNetwork``: ``portable`` (the default) first.
NETWORK_VARIANTS = ("portable", "library")
#: The MaterialX version of the networks (``config:mtlx:version``, as UsdMtlx writes it:
#: without it a consumer's hdMtlx reads them as 1.38 and upgrades them).
MTLX_VERSION = "1.39"


def select_network(stage, variant: str) -> None:
    """Every STAF material's ``stafNetwork`` variant set to ``variant`` in ``stage``'s
    session layer (its files unchanged): ``"library"`` for the exact lobe, where this
    project's MaterialX library is on the renderer's search path.

    Raises
    ------
    InputError
        When a material has no such variant.
    """
    from pxr import Usd

    materials = [p for p in stage.Traverse() if p.GetVariantSets().HasVariantSet("stafNetwork")]
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        for prim in materials:  # collected first: each selection recomposes the stage
            variants = prim.GetVariantSet("stafNetwork")
            if variant not in variants.GetVariantNames():
                raise InputError(f"{prim.GetPath()}: no stafNetwork variant {variant!r} "
                                 f"(it has {', '.join(variants.GetVariantNames())})")
            variants.SetVariantSelection(variant)


def _mtlx_network(stage, material, model: StafModel, textures: dict) -> dict:
    """The material's MaterialX network as UsdShade shaders (``outputs:mtlx:surface``).

    A variant set ``stafNetwork`` holds it twice: ``portable`` (the default: standard
    library nodes only, :mod:`pipeline.core.shading.portable`, what any renderer renders
    without this project's files) and ``library`` (the STAF nodes, for renderers with
    ``mtlx/`` on ``PXR_MTLX_PLUGIN_SEARCH_PATHS``: the exact lobe). Every time input
    connects to the material's ``inputs:staf:time`` (the schema's interface input),
    authored with its default.

    Returns
    -------
    What the portable network approximates: per curve its breakpoints and their error,
    and its node count.
    """
    from pxr import Sdf

    from .materialx import material_document
    from .portable import portable_document

    spec = {g: {**t, "samples": len(model.phi[GROUPS[g][0]].samples),
                "j_min": [float(model.phi[k].domain[0]) for k in GROUPS[g]],
                "j_max": [float(model.phi[k].domain[1]) for k in GROUPS[g]],
                "phi": t["phiTexture"],
                "sets": [{"phi": file, "samples": len(curves[GROUPS[g][0]].samples),
                          "j_min": [float(curves[k].domain[0]) for k in GROUPS[g]],
                          "j_max": [float(curves[k].domain[1]) for k in GROUPS[g]]}
                         for file, curves in zip(t.get("sets", []), model.extra_phi,
                                                 strict=True)]}
            for g, t in textures.items() if g in GROUPS}
    library, library_material = material_document(spec, name="STAF", time=_TIME_SENTINEL)
    portable, portable_material, curves = portable_document(model, textures,
                                                            time=_TIME_SENTINEL)
    # Authored with its default, not left to the schema's fallback: a consumer without the
    # schema plugin still sees the material's interface input (and no dangling connection).
    time_input = material.CreateInput("staf:time", Sdf.ValueTypeNames.Float)
    time_input.Set(0.0)
    material.GetPrim().CreateAttribute("config:mtlx:version", Sdf.ValueTypeNames.String,
                                       custom=False).Set(MTLX_VERSION)
    variants = material.GetPrim().GetVariantSets().AddVariantSet("stafNetwork")
    documents = {"portable": (portable, portable_material),
                 "library": (library, library_material)}
    for name in NETWORK_VARIANTS:
        document, mx_material = documents[name]
        variants.AddVariant(name)
        variants.SetVariantSelection(name)
        with variants.GetVariantEditContext():
            _author_network(stage, material, document,
                            document.getNode(mx_material.getName()), time_input)
    variants.SetVariantSelection(NETWORK_VARIANTS[0])
    return {"curves": curves,
            "nodes": sum(1 for n in portable.getNodes() if n.getCategory() != "surfacematerial")}


def _usd_value(inp):
    from pxr import Gf, Sdf

    value = inp.getValue()
    typ = inp.getType()
    if typ == "filename":
        return Sdf.AssetPath(str(value))
    if typ in ("color3", "vector3"):
        return Gf.Vec3f(*value.asTuple())
    if typ == "vector2":
        return Gf.Vec2f(*value.asTuple())
    if typ == "vector4":
        return Gf.Vec4f(*value.asTuple())
    if typ == "matrix44":
        return Gf.Matrix4d(*(value[i, j] for i in range(4) for j in range(4)))
    return value


def _author_network(stage, material, doc, mx_material, time_input) -> None:
    """UsdShade shaders for every node of ``doc`` under ``material``; the surface output."""
    from pxr import Sdf, UsdShade

    shaders = {}
    base = material.GetPath()
    nodes = [n for n in doc.getNodes() if n.getCategory() != "surfacematerial"]
    for node in nodes:
        shader = UsdShade.Shader.Define(stage, base.AppendChild(node.getName()))
        nodedef = node.getNodeDef()
        shader.CreateIdAttr(nodedef.getName())
        for output in nodedef.getActiveOutputs():
            typ = _USD_TYPES.get(output.getType())
            shader.CreateOutput(output.getName(), getattr(Sdf.ValueTypeNames, typ)
                                if typ else Sdf.ValueTypeNames.Token)
        shaders[node.getName()] = shader
    for node in nodes:
        shader = shaders[node.getName()]
        for inp in node.getInputs():
            typ = getattr(Sdf.ValueTypeNames, _USD_TYPES.get(inp.getType(), "Token"))
            usd_in = shader.CreateInput(inp.getName(), typ)
            upstream = inp.getConnectedNode()
            if upstream is not None:
                usd_in.ConnectToSource(shaders[upstream.getName()].ConnectableAPI(),
                                       inp.getOutputString() or "out")
            elif inp.getType() == "float" and inp.getValue() == _TIME_SENTINEL:
                usd_in.ConnectToSource(time_input)
            else:
                usd_in.Set(_usd_value(inp))
                if inp.getColorSpace():
                    usd_in.GetAttr().SetColorSpace(inp.getColorSpace())
    surface = shaders[mx_material.getInput("surfaceshader").getConnectedNode().getName()]
    material.CreateSurfaceOutput("mtlx").ConnectToSource(surface.ConnectableAPI(), "out")


# --------------------------------------------------------------------------- reading
def _read_texture(path: str, channels: int) -> np.ndarray:
    from ..color import read_image
    from .packaged import local_file

    # A texture of a .usdz resolves inside the package, which OpenImageIO cannot open.
    with local_file(path) as file:
        pixels = read_image(file, linearize=False).astype(np.float32)  # data, as stored
    if pixels.shape[-1] < channels:
        raise InputError(f"{path}: {pixels.shape[-1]} channels, expected {channels}")
    return pixels[..., :channels]


def entry_layer(path: str | os.PathLike) -> Path:
    """``path``, or where it is a version folder, its entry layer: the one ``.usda`` in
    it (the crate layers beside it, ``NAME_mtl.usdc`` and ``NAME_geo.usdc``, are parts
    it composes)."""
    path = Path(path)
    if not path.is_dir():
        return path
    layers = sorted(path.glob("*.usda"))
    if len(layers) != 1:
        raise InputError(f"{path}: expected one entry layer (.usda) in the folder, found "
                         f"{len(layers)}")
    return layers[0]


def read_asset(path: str | os.PathLike) -> StafModel:
    """The STAF model of a published asset, from its USD layer and textures alone.

    ``path`` is an entry layer (a version's or the latest pointer ``NAME.usda``)
    or a version folder.

    Raises
    ------
    InputError
        When it is not a STAF asset or a texture is missing.
    """

    layer, _stage, prim = open_asset(path)
    return read_material(prim, source=f"asset {layer}")


def open_asset(path: str | os.PathLike):
    """A published asset's entry layer, its open stage and its material prim (the first
    with the TimeVaryingMaterial API). ``path`` as :func:`read_asset` takes it.

    Returns
    -------
    ``(layer, stage, prim)``: keep the stage while the prim is used.

    A published version's files (and a package's members) are checked before they are
    read (:func:`pipeline.core.manifest.check_used_versions`).

    Raises
    ------
    InputError
        When the layer is missing or does not open, a file of its version is damaged,
        or it has no such material.
    """
    from ..manifest import check_used_versions
    from ..usd_stage import open_stage

    register()
    layer = entry_layer(path)
    if not layer.is_file():
        raise InputError(f"{layer}: no such asset layer")
    stage = open_stage(layer)
    check_used_versions(stage)
    prim = next((p for p in stage.Traverse() if p.HasAPI(API_NAME)), None)
    if prim is None:
        raise InputError(f"{layer}: no material with {API_NAME}")
    return layer, stage, prim


def _where(prim) -> str:
    return f"{prim.GetStage().GetRootLayer().identifier}:{prim.GetPath()}"


def material_textures(prim) -> dict[tuple[str, str], str]:
    """``{(group, factor): resolved path}`` of one material's factor textures, read
    from nothing but the stage: what a renderer that reads the textures itself (Storm)
    checks before it draws.

    Raises
    ------
    InputError
        When the prim lacks the API or a texture does not resolve.
    """
    where = _where(prim)
    if not prim.HasAPI(API_NAME):
        raise InputError(f"{where}: not a material with {API_NAME}")
    paths = {}
    for group in GROUPS:
        for factor in FACTORS:
            asset = prim.GetAttribute(f"staf:{group}:{factor}").Get()
            if asset is None or not asset.resolvedPath:
                raise InputError(f"{where}: staf:{group}:{factor} does not resolve "
                                 f"({asset.path if asset else 'unset'})")
            paths[group, factor] = asset.resolvedPath
    return paths


def read_material(prim, *, source: str | None = None) -> StafModel:
    """The STAF model of one material prim with the TimeVaryingMaterial API.

    Reads only that material's textures (what a renderer needs for a bound
    material). ``prim``: a ``Usd.Prim`` on an open stage.

    Raises
    ------
    InputError
        When the prim lacks the API or a texture is missing or unreadable.
    """
    from ..times import TimeInfo

    where = _where(prim)
    paths = material_textures(prim)
    maps = {f: [_read_texture(paths[group, f], len(ks)) for group, ks in GROUPS.items()]
            for f in FACTORS}
    phi = _read_curves(prim, "staf:")
    shapes = {a.shape[:2] for m in maps.values() for a in m}
    if len(shapes) != 1:
        raise InputError(f"{where}: the factor textures differ in size {sorted(shapes)}")
    A, D, R, O = (np.concatenate(maps[f], axis=-1) for f in FACTORS)
    extra = _read_curve_sets(prim, where, A.shape[:2])
    times = np.asarray(prim.GetAttribute("staf:capture:frameTimes").Get() or [0.0, 1.0], float)
    start = prim.GetAttribute("staf:capture:start").Get() or None
    duration = float(prim.GetAttribute("staf:capture:durationSeconds").Get() or 0.0)
    return StafModel(A, D, R, O, tuple(phi), TimeInfo(times, duration, start),
                     metadata={"source": source or f"material {where}",
                               "process": prim.GetAttribute("staf:sample:process").Get()},
                     **extra)


def _read_curves(prim, prefix: str) -> list:
    from ..phi import PhiCurve

    curves = []
    for group, ks in GROUPS.items():
        samples = prim.GetAttribute(f"{prefix}{group}:phiSamples").Get()
        if samples is None:
            raise InputError(f"{prim.GetPath()}: {prefix}{group}:phiSamples is missing")
        samples = np.asarray(samples, np.float64).reshape(len(samples), -1)
        lo = np.atleast_1d(np.asarray(prim.GetAttribute(f"{prefix}{group}:jMin").Get(), float))
        hi = np.atleast_1d(np.asarray(prim.GetAttribute(f"{prefix}{group}:jMax").Get(), float))
        curves.extend(PhiCurve((float(lo[c]), float(hi[c])), samples[:, c])
                      for c in range(len(ks)))
    return curves


def _read_curve_sets(prim, where: str, shape) -> dict:
    """``labels`` and ``extra_phi`` of a material with several curve sets ({} for one)."""
    count = prim.GetAttribute("staf:curveCount").Get() or 1
    if count <= 1:
        return {}
    asset = prim.GetAttribute("staf:curveLabels").Get()
    if asset is None or not asset.resolvedPath:
        raise InputError(f"{where}: staf:curveLabels does not resolve "
                         f"({asset.path if asset else 'unset'})")
    labels = _read_texture(asset.resolvedPath, 1)[..., 0]
    if labels.shape != tuple(shape):
        raise InputError(f"{where}: staf:curveLabels is {labels.shape}, the maps {shape}")
    applied = {n.split(":", 1)[1] for n in prim.GetAppliedSchemas()
               if n.startswith(CURVE_SET_API + ":")}
    missing = [f"set{c}" for c in range(1, count) if f"set{c}" not in applied]
    if missing:
        raise InputError(f"{where}: staf:curveCount is {count} but {CURVE_SET_API} is not "
                         f"applied as {', '.join(missing)}")
    extra = tuple(tuple(_read_curves(prim, curve_set_prefix(c))) for c in range(1, count))
    return {"labels": np.round(labels), "extra_phi": extra}


__all__ = ["NETWORK_VARIANTS", "curve_set_prefix", "define_material",
           "material_textures", "read_asset", "read_material", "select_network",
           "texture_color_space"]
