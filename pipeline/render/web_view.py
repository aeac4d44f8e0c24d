"""Lookdev in the browser (``staf view``): a published asset's own network in WebGL2.

The page draws the asset with the ESSL (GLSL ES 3.00, WebGL2) that MaterialX's
``EsslShaderGenerator`` generates from the asset's MaterialX network as its USD
layer holds it: the UsdShade shaders Storm reads (``outputs:mtlx:surface``, the
``library`` network variant), turned back into a MaterialX document node for node,
so the page runs the same STAF library GLSL and the same lobe as Storm, not a
copy. The material's ``inputs:staf:time`` becomes one uniform the time slider
sets; the time primvars (``staf_timeScale``, ``staf_timeOffset``) are vertex
attributes the page holds constant per draw, as a shot's per-instance primvars.

Besides the shaded material, the page has one unlit view per parameter (Kd, Ks,
sigma: the network's own STAF nodes' outputs) and per group its effective time
``R t' - O`` and factor maps A, D, R, O (stdlib ``image`` nodes on the asset's
textures).

Textures are read from the version folder with OpenImageIO and sent as they are
stored (half floats, every MIP level), so the STAF nodes' ``texelFetch`` reads
exactly the published values. Geometry: the lookdev sphere (the same mesh and
camera as ``staf render --layout sphere``), a plane and the asset's own preview
mesh.

:func:`page_data` builds what the page needs; :func:`export` writes it as static
files; :func:`serve` serves it on localhost (the standard library's HTTP server).
"""

from __future__ import annotations

import http.server
import ipaddress
import json
import os
import re
import shutil
import socket
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.errors import InputError
from ..core.folders import rename_new, staging_dir
from ..core.params import PARAMETER_GROUPS

#: The page's own files, served beside the asset's data.
STATIC = Path(__file__).with_name("web")
FACTORS = ("A", "D", "R", "O")
#: Headless Chromium on a machine without a GPU or a network: WebGL2 on SwiftShader (the
#: software GL Chromium carries), nothing fetched in the background.
CHROMIUM_ARGS = ("--no-sandbox", "--headless=new", "--use-angle=swiftshader",
                 "--enable-unsafe-swiftshader", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-quic")


# ------------------------------------------------------------------ the asset's network
def _mx_value(mx, typ: str, value):
    if typ == "filename":
        return value.resolvedPath or value.path
    if typ in ("color3", "vector3", "vector2", "color4", "vector4"):
        return getattr(mx, {"color3": "Color3", "vector3": "Vector3", "vector2": "Vector2",
                            "color4": "Color4", "vector4": "Vector4"}[typ])(*value)
    if typ == "integer":
        return int(value)
    if typ == "float":
        return float(value)
    if typ == "boolean":
        return bool(value)
    if typ == "matrix44":
        return mx.Matrix44(*(float(value[i][j]) for i in range(4) for j in range(4)))
    return str(value)


def network_document(material):
    """The MaterialX document of a USD material's MaterialX network (``outputs:mtlx:surface``).

    Each UsdShade shader upstream of the surface becomes the node of its ``info:id``
    nodedef, with its values and connections (the output each reads); the material's
    ``inputs:staf:time`` becomes a ``constant`` node ``staf_time``, whose value is the
    generated shader's time uniform. The network the material composes is read: select
    its ``stafNetwork`` variant first for another.

    Returns
    -------
    ``(doc, surface, time)``: the document (keep it alive: MaterialX elements hold it
    weakly), the surface shader node and the time node.
    """
    import MaterialX as mx
    from pxr import UsdShade

    from ..core.shading.materialx import staf_library, validate

    where = str(material.GetPath())
    output = material.GetSurfaceOutput("mtlx")
    sources = output.GetConnectedSources()[0] if output else []
    if not sources:
        raise InputError(f"{where}: no MaterialX surface (outputs:mtlx:surface)")
    doc = mx.createDocument()
    doc.importLibrary(staf_library())
    time = doc.addNode("constant", "staf_time", "float")
    time_input = material.GetInput("staf:time")
    time.setInputValue("value", float(time_input.Get() or 0.0) if time_input else 0.0, "float")
    shaders, todo = {}, [sources[0].source.GetPrim()]
    while todo:  # the shaders upstream of the surface (not the UsdPreviewSurface fallback)
        prim = todo.pop()
        if prim.GetPath() in shaders or not prim.IsA(UsdShade.Shader):
            continue
        shaders[prim.GetPath()] = UsdShade.Shader(prim)
        todo.extend(c.source.GetPrim() for i in shaders[prim.GetPath()].GetInputs()
                    for c in i.GetConnectedSources()[0])
    shaders = [shaders[path] for path in sorted(shaders)]
    nodes = {}
    for shader in shaders:
        name = shader.GetPrim().GetName()
        nodedef = doc.getNodeDef(shader.GetIdAttr().Get() or "")
        if nodedef is None:
            raise InputError(f"{shader.GetPath()}: unknown MaterialX node "
                             f"{shader.GetIdAttr().Get()!r}")
        nodes[name] = doc.addNodeInstance(nodedef, name)
    for shader in shaders:
        node = nodes[shader.GetPrim().GetName()]
        nodedef = node.getNodeDef()
        for usd_input in shader.GetInputs():
            name = usd_input.GetBaseName()
            declared = nodedef.getActiveInput(name)
            if declared is None:
                raise InputError(f"{shader.GetPath()}: input {name!r} is not one of "
                                 f"{nodedef.getName()}'s")
            typ = declared.getType()
            connected = usd_input.GetConnectedSources()[0]
            if connected:
                source = connected[0].source.GetPrim()
                upstream = time if source == material.GetPrim() else nodes.get(source.GetName())
                if upstream is None:
                    raise InputError(f"{shader.GetPath()}.inputs:{name}: connected outside "
                                     "the material")
                connection = node.addInput(name, typ)
                connection.setConnectedNode(upstream)
                if upstream.getType() == "multioutput":
                    connection.setOutputString(connected[0].sourceName)
                continue
            value = usd_input.Get()
            if typ == "filename" and not value.resolvedPath:
                # Unresolved (a missing file): where it would be, to say so by name.
                from pxr import Sdf

                spec = usd_input.GetAttr().GetPropertyStack()[0]
                value = Sdf.AssetPath(value.path, Sdf.ComputeAssetPathRelativeToLayer(
                    spec.layer, value.path))
            node.setInputValue(name, _mx_value(mx, typ, value), typ)
            space = usd_input.GetAttr().GetColorSpace()
            if space:
                node.getInput(name).setColorSpace(space)
    surface = nodes.get(sources[0].source.GetPrim().GetName())
    if surface is None:
        raise InputError(f"{where}: outputs:mtlx:surface connects outside the material")
    validate(doc)
    return doc, surface, time


def _unlit(doc, name: str, value):
    if value.getType() == "float":
        convert = doc.addNode("convert", f"{name}_color", "color3")
        convert.addInput("in", "float").setConnectedNode(value)
        value = convert
    shader = doc.addNode("surface_unlit", f"{name}_unlit", "surfaceshader")
    shader.addInput("emission_color", "color3").setConnectedNode(value)
    return doc.addMaterialNode(f"view_{name}", shader)


def _staf_node(value):
    """The first ``staf_image`` node upstream of a group's value."""
    stack = [value]
    while stack:
        node = stack.pop()
        if node.getCategory() == "staf_image":
            return node
        stack.extend(n for n in (i.getConnectedNode() for i in node.getInputs()) if n)
    return None


def view_materials(doc, surface) -> dict:
    """Every view's material in ``doc``: ``shaded``, each group's value (``Kd``...), and
    per group ``<group>.effective_time`` (``R t' - O``) and ``<group>.A`` ... ``.O``."""
    views = {"shaded": doc.addMaterialNode("view_shaded", surface)}
    for group, channels in PARAMETER_GROUPS.items():
        source = surface.getInput(group)
        value = source.getConnectedNode() if source is not None else None
        if value is None:
            continue
        views[group] = _unlit(doc, group, value)
        staf = _staf_node(value)
        if staf is None:
            continue
        typ = "color3" if len(channels) == 3 else "float"
        images = {}
        for factor in FACTORS:
            image = doc.addNode("image", f"{group}_{factor}_view", typ)
            image.setInputValue("file", staf.getInputValue(factor), "filename")
            space = staf.getInput(factor).getColorSpace()
            if space:
                image.getInput("file").setColorSpace(space)
            for mode in ("uaddressmode", "vaddressmode"):
                image.setInputValue(mode, "clamp", "string")
            images[factor] = image
            views[f"{group}.{factor}"] = _unlit(doc, f"{group}_{factor}", image)
        time = staf.getInput("time").getConnectedNode()
        scaled = doc.addNode("multiply", f"{group}_rt", typ)
        scaled.addInput("in1", typ).setConnectedNode(images["R"])
        scaled.addInput("in2", "float").setConnectedNode(time)
        effective = doc.addNode("subtract", f"{group}_effective_time", typ)
        effective.addInput("in1", typ).setConnectedNode(scaled)
        effective.addInput("in2", typ).setConnectedNode(images["O"])
        views[f"{group}.effective_time"] = _unlit(doc, f"{group}_effective_time", effective)
    from ..core.shading.materialx import validate

    validate(doc)
    return views


# --------------------------------------------------------------------------- ESSL
@dataclass
class Program:
    """One view's generated ESSL and what the page binds to it."""

    vertex: str
    pixel: str
    uniforms: list = field(default_factory=list)  # {name, type, value, path}
    time_uniform: str | None = None


def _essl_context(light_doc, lights):
    import MaterialX as mx
    import MaterialX.PyMaterialXGenGlsl as gg
    import MaterialX.PyMaterialXGenShader as gs
    import MaterialX.PyMaterialXRender as mr

    generator = gg.EsslShaderGenerator.create()
    context = gs.GenContext(generator)
    context.registerSourceCodeSearchPath(mx.getDefaultDataSearchPath())
    options = context.getOptions()
    options.fileTextureVerticalFlip = True  # GL's first texture row is the bottom
    options.hwSrgbEncodeOutput = False  # linear: the page's display pass encodes
    options.hwMaxActiveLightSources = 1
    options.hwSpecularEnvironmentMethod = gs.HwSpecularEnvironmentMethod.SPECULAR_ENVIRONMENT_FIS
    options.hwShadowMap = False
    options.hwAmbientOcclusion = False
    handler = mr.LightHandler.create()
    handler.registerLights(light_doc, lights, context)
    return generator, context, handler.getLightIdMap()


def _separate_varyings(vertex: str, pixel: str) -> tuple[str, str]:
    """Rename the vertex outputs that have their input's name (``i_geomprop_*``).

    MaterialX 1.39's ESSL generator passes a geomprop from the vertex to the pixel
    stage under its attribute's name (``in float i_geomprop_x; out float
    i_geomprop_x;``): legal inside desktop GLSL's interface blocks, a redeclaration in
    GLSL ES, where there are none. The output and the pixel stage's input become
    ``v_geomprop_x``."""
    ins = set(re.findall(r"^in \w+ (\w+);", vertex, re.M))
    outs = set(re.findall(r"^out \w+ (\w+);", vertex, re.M))
    for name in sorted(ins & outs):
        renamed = "v_" + name[2:] if name.startswith("i_") else "v_" + name
        vertex = re.sub(rf"^out (\w+) {name};", rf"out \1 {renamed};", vertex, flags=re.M)
        vertex = re.sub(rf"^(\s*){name} = ", rf"\1{renamed} = ", vertex, flags=re.M)
        pixel = re.sub(rf"\b{name}\b", renamed, pixel)
    return vertex, pixel


def generate_program(material, generator, context, time_path: str) -> Program:
    """ESSL of one view material, its uniforms (name, MaterialX type, default value, the
    input it comes from) and which one is the time."""
    from ..core.errors import StafError

    try:
        shader = generator.generate(material.getName(), material, context)
    except Exception as exc:  # MaterialX raises its own exception types
        raise StafError(f"ESSL generation of {material.getName()} failed: {exc}") from None
    vertex, pixel = _separate_varyings(shader.getSourceCode("vertex"),
                                       shader.getSourceCode("pixel"))
    program = Program(vertex, pixel)
    for stage in ("vertex", "pixel"):
        for block_name, block in shader.getStage(stage).getUniformBlocks().items():
            if block_name == "LightData":
                continue
            for k in range(block.size()):
                port = block[k]
                value = port.getValue()
                entry = {"name": port.getVariable(), "type": port.getType().getName(),
                         "value": value.getValueString() if value is not None else None,
                         "path": port.getPath()}
                program.uniforms.append(entry)
                if port.getPath() == time_path:
                    program.time_uniform = port.getVariable()
    return program


# ----------------------------------------------------------------------- textures
def texture_levels(path: str | os.PathLike) -> dict:
    """A texture as stored, every MIP level: ``{"channels", "type", "levels": [(w, h,
    bytes)]}``, ``type`` ``"half"`` (IEEE half bits) or ``"float"``; rows top first."""
    import OpenImageIO as oiio

    from ..core.exr import image_input

    with image_input(path) as image:
        spec = image.spec()
        half = spec.format == oiio.HALF
        fmt = oiio.HALF if half else oiio.FLOAT
        levels, m = [], 0
        while image.seek_subimage(0, m):
            s = image.spec()
            pixels = image.read_image(0, m, 0, s.nchannels, fmt)
            if pixels is None:
                raise InputError(f"{path}: MIP level {m} unreadable ({image.geterror()})")
            data = np.ascontiguousarray(pixels, np.float16 if half else np.float32)
            levels.append((s.width, s.height, data.tobytes()))
            m += 1
    return {"channels": spec.nchannels, "type": "half" if half else "float", "levels": levels}


# ----------------------------------------------------------------------- geometry
def _triangles(counts, indices) -> np.ndarray:
    counts, indices = np.asarray(counts), np.asarray(indices)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    tris = [np.stack([indices[starts + 0 * counts], indices[starts + k],
                      indices[starts + k + 1]], -1)[counts > k + 1]
            for k in range(1, int(counts.max()) - 1)]
    return np.concatenate(tris).astype(np.uint32)


def _mesh_bytes(points, normals, st, triangles) -> tuple[bytes, dict]:
    arrays = [np.asarray(a, np.float32) for a in (points, normals, st)]
    blob = b"".join(a.tobytes() for a in arrays) + np.asarray(triangles, np.uint32).tobytes()
    return blob, {"vertices": len(arrays[0]), "indices": int(np.size(triangles))}


def sphere_mesh():
    from .lookdev import uv_sphere

    points, counts, indices, normals, st = uv_sphere(0.5)
    return _mesh_bytes(points, normals, st, _triangles(counts, indices))


def plane_mesh():
    points = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]])
    normals = np.tile([0.0, 0.0, 1.0], (4, 1))
    st = np.array([[0, 0], [1, 0], [1, 1], [0, 1]])
    return _mesh_bytes(points, normals, st, np.array([0, 1, 2, 0, 2, 3]))


def preview_mesh(stage):
    """The asset's first mesh with ``st``, centred and scaled into the unit sphere, or
    ``None``."""
    from pxr import Usd, UsdGeom

    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        mesh = UsdGeom.Mesh(prim)
        st_primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar("st")
        points = np.asarray(mesh.GetPointsAttr().Get(), np.float64)
        if not st_primvar or len(points) == 0:
            continue
        counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get())
        indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get())
        world = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default())
        m = np.array(world, np.float64)
        points = points @ m[:3, :3] + m[3, :3]
        st = np.asarray(st_primvar.ComputeFlattened(), np.float64)
        corner = st_primvar.GetInterpolation() == UsdGeom.Tokens.faceVarying
        # Per face corner: every corner its own vertex (faceVarying st, flat normals).
        p = points[indices]
        st = st if corner else st[indices]
        face = np.repeat(np.arange(len(counts)), counts)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        a, b, c = (p[starts], p[starts + 1], p[starts + 2])
        n = np.cross(b - a, c - a)
        n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-30)
        if mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded:
            n = -n
        centre = (p.max(0) + p.min(0)) / 2
        scale = 1.0 / max(np.linalg.norm(p - centre, axis=-1).max(), 1e-12)
        blob, info = _mesh_bytes((p - centre) * scale, n[face], st,
                                 _triangles(counts, np.arange(len(indices))))
        # A card lying on the ground (a flat sample, +y up) is seen from above, not
        # edge on from the lookdev camera.
        if abs(n[:, 1].mean()) > 0.7:
            info["orbit"] = [0.0, 60.0 if n[:, 1].mean() > 0 else -60.0]
        return blob, info
    return None


# --------------------------------------------------------------------------- the page
@dataclass
class PageData:
    """What the page loads: ``asset.json`` and the binary files it names."""

    manifest: dict
    files: dict  # relative path -> bytes


def _packed(url: str, channels: int, kind: str, levels) -> tuple[bytes, dict]:
    """One texture's file (its levels' ``(width, height, bytes)`` one after another) and
    its manifest entry: ``{url, channels, type, levels: [[w, h, offset, bytes]]}``."""
    entry = {"url": url, "channels": channels, "type": kind, "levels": []}
    offset = 0
    for width, height, raw in levels:
        entry["levels"].append([width, height, offset, len(raw)])
        offset += len(raw)
    return b"".join(raw for _, _, raw in levels), entry


def _texture_key(path: str, version: Path) -> str:
    try:
        rel = Path(path).resolve().relative_to(version.resolve())
    except ValueError:
        raise InputError(f"{path}: a texture outside the asset's version folder "
                         f"{version}") from None
    return rel.as_posix()


def page_data(asset: str | os.PathLike, *, prefix: str = "") -> PageData:
    """Everything the page needs for one published asset version (an entry layer or a
    version folder): every view's ESSL, the textures they read, the geometry."""
    import MaterialX as mx
    from pxr import UsdShade

    from ..core.shading.materialx import standard_libraries
    from ..core.shading.usd_material import open_asset, select_network
    from .lookdev import (
        APERTURE_MM,
        CLIPPING,
        KEY_DIRECTION,
        KEY_IRRADIANCE,
        SPHERE_EYE,
        SPHERE_FOCAL_MM,
        SPHERE_TARGET,
    )

    if Path(asset).suffix == ".usdz":
        raise InputError(f"{asset}: staf view reads a version folder (its textures as "
                         "files), not a package: view the version it was made from")
    layer, stage, prim = open_asset(asset)
    select_network(stage, "library")  # the exact lobe: the page is the project's own
    material = UsdShade.Material(prim)
    doc, surface, time = network_document(material)
    views = view_materials(doc, surface)
    light_doc = mx.createDocument()
    light_doc.importLibrary(standard_libraries())
    light = light_doc.addNode("directional_light", "key", "lightshader")
    generator, context, light_ids = _essl_context(light_doc, [light])
    time_path = f"{time.getName()}/value"
    version = layer.parent
    files: dict[str, bytes] = {}
    textures: dict[str, dict] = {}
    programs = {}
    for name, view in views.items():
        program = generate_program(view, generator, context, time_path)
        for uniform in program.uniforms:
            if uniform["type"] != "filename" or not uniform["value"]:
                continue
            key = _texture_key(uniform["value"], version)
            uniform["value"] = key
            if key not in textures:
                path = version / key
                if not path.is_file():
                    raise InputError(f"{path}: missing texture (read by {uniform['path']})")
                data = texture_levels(path)
                files[f"data/{key}.bin"], textures[key] = _packed(
                    f"{prefix}data/{key}.bin", data["channels"], data["type"],
                    data["levels"])
        programs[name] = {"vertex": program.vertex, "pixel": program.pixel,
                          "uniforms": program.uniforms, "time": program.time_uniform}
    geometry = {}
    for name, mesh in (("sphere", sphere_mesh()), ("plane", plane_mesh()),
                       ("preview", preview_mesh(stage))):
        if mesh is None:
            continue
        blob, info = mesh
        files[f"data/geometry/{name}.bin"] = blob
        geometry[name] = {"url": f"{prefix}data/geometry/{name}.bin", **info}
    environment = {}
    for name, image in _environment().items():
        rel = f"data/environment/{name}.bin"
        files[rel], environment[name] = _packed(
            prefix + rel, 4, "half", [(level.shape[1], level.shape[0],
                                       np.ascontiguousarray(level, np.float16).tobytes())
                                      for level in image])
    display, display_files = _ocio_display(prefix)
    files.update(display_files)
    direction = np.asarray(KEY_DIRECTION, np.float64)
    manifest = {
        "format": "staf-view", "version": 1,
        "asset": stage.GetDefaultPrim().GetName() if stage.GetDefaultPrim() else layer.stem,
        "asset_version": version.name, "layer": str(layer),
        "material": str(material.GetPath()),
        "views": programs, "textures": textures, "geometry": geometry,
        "camera": {"eye": list(SPHERE_EYE), "target": list(SPHERE_TARGET),
                   "fov_y_deg": float(np.degrees(2 * np.arctan(APERTURE_MM / 2
                                                               / SPHERE_FOCAL_MM))),
                   "near": CLIPPING[0], "far": CLIPPING[1]},
        "light": {"direction": (direction / np.linalg.norm(direction)).tolist(),
                  "intensity": KEY_IRRADIANCE, "type": light_ids["ND_directional_light"]},
        "environment": environment,
        "display": display,
    }
    return PageData(manifest, files)


def _ocio_display(prefix: str = "") -> tuple[dict, dict]:
    """The OpenColorIO display/view the page shows through: the config's default (``$OCIO``,
    else OCIO's built-in CG config; :func:`pipeline.core.color.display_view`), the one
    ``staf render``'s PNGs go through, as OCIO's GLSL ES 3.00 shader function
    ``OCIODisplay`` (from ``lin_rec709``) and the lookup tables it samples.

    Returns ``(entry, files)``: ``{"name", "shader", "textures": [texture entries with
    their sampler and whether OCIO interpolates them linearly]}`` and the tables'
    float32 values by file name."""
    import PyOpenColorIO as ocio

    from ..core.color import RENDER_SPACE, display_view, ocio_config

    config = ocio_config()
    display, view = display_view(config)
    transform = ocio.DisplayViewTransform(src=RENDER_SPACE, display=display, view=view)
    desc = ocio.GpuShaderDesc.CreateShaderDesc(language=ocio.GPU_LANGUAGE_GLSL_ES_3_0,
                                               functionName="OCIODisplay",
                                               resourcePrefix="ocio_")
    config.getProcessor(transform).getDefaultGPUProcessor().extractGpuShaderInfo(desc)
    if list(desc.get3DTextures()) or list(desc.getUniforms()):
        raise InputError(f"OCIO view {display} / {view}: its GPU shader needs 3D tables or "
                         "dynamic uniforms, which the page does not bind yet")
    textures, files = [], {}
    for k, texture in enumerate(desc.getTextures()):
        channels = 1 if texture.channel == ocio.GpuShaderDesc.TEXTURE_RED_CHANNEL else 3
        name = f"data/display/table{k}.bin"
        raw = np.ascontiguousarray(texture.getValues(), np.float32).tobytes()
        files[name], entry = _packed(prefix + name, channels, "float",
                                     [(texture.width, texture.height, raw)])
        textures.append({**entry, "sampler": texture.samplerName,
                         "linear": texture.interpolation != ocio.INTERP_NEAREST})
    return {"name": f"{display} / {view}", "shader": desc.getShaderText(),
            "textures": textures}, files


def _environment() -> dict:
    """The lookdev sky (:func:`~pipeline.render.lookdev.sky_image`) as MaterialX's FIS
    environment wants it: ``radiance`` with its MIP chain (box-filtered) and
    ``irradiance``; each a list of ``(h, w, 4)`` RGBA levels, rows top (+y) first, which
    is where MaterialX's lat-long lookup puts v = 0."""
    from .lookdev import sky_image

    sky = sky_image(256)
    levels = [sky]
    while min(levels[-1].shape[:2]) > 1:
        a = levels[-1]
        levels.append(0.25 * (a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2]))

    def rgba(image):
        return np.concatenate([image, np.ones((*image.shape[:2], 1), image.dtype)], -1)

    return {"radiance": [rgba(level) for level in levels],
            "irradiance": [rgba(_irradiance(levels[2]))]}


def _irradiance(radiance: np.ndarray, size=(16, 32)) -> np.ndarray:
    """``(h, w, 3)`` cosine-weighted irradiance over pi of a lat-long radiance map (what
    MaterialX's ``u_envIrradiance`` holds), by direct integration."""
    h, w = radiance.shape[:2]
    theta = (np.arange(h) + 0.5) / h * np.pi
    phi = (np.arange(w) + 0.5) / w * 2 * np.pi

    def directions(theta, phi):
        t, p = np.meshgrid(theta, phi, indexing="ij")
        # MaterialX's lat-long convention (mx_latlong_projection): y up.
        return np.stack([np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)], -1)

    src = directions(theta, phi).reshape(-1, 3)
    weight = (np.sin(theta)[:, None] * np.ones(w)).ravel() * (np.pi / h) * (2 * np.pi / w)
    oh, ow = size
    dst = directions((np.arange(oh) + 0.5) / oh * np.pi,
                     (np.arange(ow) + 0.5) / ow * 2 * np.pi).reshape(-1, 3)
    cos = np.clip(dst @ src.T, 0, None) * weight
    return (cos @ radiance.reshape(-1, 3) / np.pi).reshape(oh, ow, 3).astype(np.float32)


def export(asset: str | os.PathLike, out_dir: str | os.PathLike, *,
           compare: str | os.PathLike | None = None) -> Path:
    """Write the page for ``asset`` (beside ``compare``) as static files under
    ``out_dir``: staged, then renamed into place; an existing ``out_dir`` is refused."""
    out = Path(out_dir)
    if out.exists():
        raise InputError(f"{out}: already exists (the page is written to a new folder)")
    data = _with_compare(asset, compare)
    with staging_dir(out.parent, f".{out.name}") as stage:
        for src in STATIC.iterdir():
            if src.is_file():
                shutil.copy2(src, stage / src.name)
        for rel, blob in data.files.items():
            target = stage / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(blob)
        (stage / "data" / "asset.json").write_text(json.dumps(data.manifest) + "\n")
        try:
            rename_new(stage, out)  # another run's page made meanwhile stays
        except FileExistsError:
            raise InputError(f"{out}: already exists (the page is written to a new "
                             "folder)") from None
    return out


#: Seconds a connection may stay silent (a half-open one holds a thread until then).
CONNECTION_TIMEOUT_S = 10.0
#: Connections served at once; more are closed at once, unanswered.
MAX_CONNECTIONS = 32
LOOPBACK = ("127.0.0.1", "::1", "localhost")


def host_allowed(header: str | None, bound: str) -> bool:
    """Whether a request's ``Host`` header names this server as its user reaches it.

    A page of another site that a DNS-rebinding attack points at this machine still
    sends its own name: refused. Allowed: ``localhost`` and the loopback addresses; the
    address the server is bound to; bound beyond loopback, any address literal and this
    machine's own names (``socket.gethostname``, its FQDN).
    """
    if not header:
        return False
    name = header.strip().lower()
    if name.startswith("["):
        name = name[1:].split("]", 1)[0]
    elif name.count(":") == 1:
        name = name.rsplit(":", 1)[0]
    if name in LOOPBACK or name == bound.lower():
        return True
    if bound in LOOPBACK:
        return False
    try:
        ipaddress.ip_address(name)
        return True
    except ValueError:
        return name in {socket.gethostname().lower(), socket.getfqdn().lower()}


class _Handler(http.server.BaseHTTPRequestHandler):
    data: PageData
    quiet = True
    timeout = CONNECTION_TIMEOUT_S

    def log_message(self, format, *args):
        if not self.quiet:
            super().log_message(format, *args)

    def _send(self, status: int, body: bytes, kind: str, *, head: bool = False) -> None:
        self.send_response(status)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        if not head:
            self.wfile.write(body)

    def _answer(self, head: bool):
        kinds = {".html": "text/html; charset=utf-8", ".js": "text/javascript",
                 ".css": "text/css", ".json": "application/json"}
        if not host_allowed(self.headers.get("Host"), self.server.server_address[0]):
            body = json.dumps({"error": "this server answers requests for "
                               f"{self.server.server_address[0]} only"}).encode()
            return self._send(421, body, kinds[".json"], head=head)
        path = self.path.split("?", 1)[0].lstrip("/") or "index.html"
        if path == "data/asset.json":
            return self._send(200, json.dumps(self.data.manifest).encode(), kinds[".json"],
                              head=head)
        if path in self.data.files:
            return self._send(200, self.data.files[path], "application/octet-stream",
                              head=head)
        static = STATIC / path
        if "/" not in path and static.is_file():
            return self._send(200, static.read_bytes(),
                              kinds.get(static.suffix, "application/octet-stream"), head=head)
        body = json.dumps({"error": f"{path}: not found"}).encode()
        return self._send(404, body, kinds[".json"], head=head)

    def do_GET(self):
        return self._answer(head=False)

    def do_HEAD(self):
        return self._answer(head=True)


class _Server(http.server.ThreadingHTTPServer):
    """At most :data:`MAX_CONNECTIONS` threads; a client that goes away is one line on
    stderr, not a traceback."""

    daemon_threads = True

    def __init__(self, *args, **kwargs):
        self._slots = threading.BoundedSemaphore(MAX_CONNECTIONS)
        super().__init__(*args, **kwargs)

    def process_request(self, request, client_address):
        if not self._slots.acquire(blocking=False):
            self.shutdown_request(request)  # full: closed, not queued behind the others
            return
        try:
            super().process_request(request, client_address)
        except BaseException:
            self._slots.release()
            raise

    def process_request_thread(self, request, client_address):
        try:
            super().process_request_thread(request, client_address)
        finally:
            self._slots.release()

    def handle_error(self, request, client_address):
        kind = sys.exc_info()[0]
        if kind is not None and issubclass(kind, (ConnectionError, TimeoutError)):
            print(f"staf view: {client_address[0]}: {kind.__name__} (the client went away)",
                  file=sys.stderr)
            return
        super().handle_error(request, client_address)


def _with_compare(asset, compare) -> PageData:
    data = page_data(asset)
    if compare is not None:
        other = page_data(compare, prefix="compare/")
        data.manifest["compare"] = other.manifest
        data.files.update({f"compare/{k}": v for k, v in other.files.items()})
    return data


def make_server(asset: str | os.PathLike, port: int = 0, host: str = "127.0.0.1", *,
                compare: str | os.PathLike | None = None):
    """A threading HTTP server of the page for ``asset`` (not yet serving), beside
    ``compare`` (another version, drawn side by side) when given; port 0: any free one.
    A clear InputError when the port is taken."""
    if not 0 <= int(port) <= 65535:
        raise InputError(f"--port must be 0 to 65535, got {port}")
    data = _with_compare(asset, compare)
    handler = type("Handler", (_Handler,), {"data": data})
    try:
        return _Server((host, int(port)), handler)
    except OSError as exc:
        raise InputError(f"port {port} on {host}: {exc.strerror.lower()} (choose another "
                         "with --port)") from None


def serve_in_thread(server) -> threading.Thread:
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    return thread


__all__ = ["export", "make_server", "network_document", "page_data", "serve_in_thread",
           "view_materials"]
