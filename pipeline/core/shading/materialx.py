"""MaterialX documents for time-varying materials: the library, materials, flattening, codegen.

The library is ``mtlx/staf_defs.mtlx`` (nodedefs), ``mtlx/genglsl/`` (GLSL
source implementations) and ``mtlx/staf_ng.mtlx`` (stdlib nodegraphs, for
other targets). A material document reads a STAF model's textures
(:func:`bake_textures`, or a published asset's) in ``ND_staf_image_color3``
(Kd) and ``ND_staf_image_float`` (Ks, sigma) nodes feeding
``ND_staf_surface_surfaceshader``; the global time is the ``time`` input of
every ``staf_image`` node (a plain float, driven by the host: DESIGN.md
section 5). :func:`flatten` inlines the library's nodegraphs so the document
needs the standard libraries only.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import InputError, StafError
from ..exr import write_exr
from ..params import PARAMETER_GROUPS
from ..staf import StafModel
from .paths import DEFS_FILE, GLSL_IMPL_FILE, LIBRARY_DIR, NG_FILE

TARGETS = ("genglsl", "genosl", "genmdl", "genmsl")


def _mx():
    try:
        import MaterialX as mx
    except ImportError:  # pragma: no cover - a dependency of the project
        raise StafError("MaterialX is not installed (pip install materialx)") from None
    return mx


def standard_libraries():
    """The MaterialX standard libraries, as one document."""
    mx = _mx()
    lib = mx.createDocument()
    mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), lib)
    return lib


def staf_library(*, source_implementations: bool = True):
    """The standard libraries plus the STAF library (``mtlx/``), validated.

    ``source_implementations=False`` leaves out the GLSL source, so that every
    STAF node's implementation is its stdlib nodegraph (what :func:`flatten` inlines).
    """
    mx = _mx()
    lib = standard_libraries()
    files = (DEFS_FILE, NG_FILE, GLSL_IMPL_FILE) if source_implementations else \
        (DEFS_FILE, NG_FILE)
    for file in files:
        doc = mx.createDocument()
        mx.readFromXmlFile(doc, str(file))
        lib.importLibrary(doc)
    ok, message = lib.validate()
    if not ok:
        raise StafError(f"{LIBRARY_DIR}: the STAF MaterialX library does not validate: "
                        f"{message.splitlines()[0]}")
    return lib


# --------------------------------------------------------------------------- textures
def bake_textures(model: StafModel, folder: str | os.PathLike) -> dict[str, dict]:
    """Write a model's factors as the textures the material reads.

    Per parameter group (``Kd`` RGB, ``Ks``, ``sigma``): ``<group>_A.exr``,
    ``_D``, ``_R``, ``_O`` (``H x W``, top row first; Kd's as RGB) and
    ``<group>_phi.exr``, an ``N x 1`` curve texture holding phi's own N
    samples over J (channel c for Kd channel c), so a linear texture lookup
    at texel centres is exactly the model's linear interpolation.

    A model with several curve sets also gets ``curve_labels.exr`` (each
    texel's set) and ``<group>_phi<c>.exr`` per extra set.

    Returns
    -------
    ``{group: {"A": path, "D": ..., "R": ..., "O": ..., "phi": path,
    "samples": N, "j_min": [...], "j_max": [...]}}``, with ``"labels": path``
    and ``"sets": [{"phi", "samples", "j_min", "j_max"}, ...]`` for sets 1..K-1.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    for group, ks in PARAMETER_GROUPS.items():
        names = ("R", "G", "B") if len(ks) == 3 else ("Y",)
        entry: dict = {}
        for factor in ("A", "D", "R", "O"):
            maps = getattr(model, factor)
            path = folder / f"{group}_{factor}.exr"
            write_exr(path, {n: maps[..., k] for n, k in zip(names, ks, strict=True)})
            entry[factor] = str(path)
        counts = {len(model.phi[k].samples) for k in ks}
        if len(counts) != 1:
            raise InputError(f"bake: the {group} channels' phi curves have different sample "
                             f"counts {sorted(counts)}")
        n = counts.pop()
        path = folder / f"{group}_phi.exr"
        write_exr(path, {c: np.asarray(model.phi[k].samples, np.float32)[None, :]
                         for c, k in zip(names, ks, strict=True)})
        entry.update(phi=str(path), samples=n,
                     j_min=[float(model.phi[k].domain[0]) for k in ks],
                     j_max=[float(model.phi[k].domain[1]) for k in ks])
        if model.n_curves > 1:
            labels = folder / "curve_labels.exr"
            if not labels.exists():
                write_exr(labels, {"Y": model.labels.astype(np.float32)})
            entry["labels"] = str(labels)
            entry["sets"] = []
            for c, curves in enumerate(model.extra_phi, start=1):
                path = folder / f"{group}_phi{c}.exr"
                write_exr(path, {ch: np.asarray(curves[k].samples, np.float32)[None, :]
                                 for ch, k in zip(names, ks, strict=True)})
                entry["sets"].append({
                    "phi": str(path), "samples": len(curves[ks[0]].samples),
                    "j_min": [float(curves[k].domain[0]) for k in ks],
                    "j_max": [float(curves[k].domain[1]) for k in ks]})
        out[group] = entry
    return out


# --------------------------------------------------------------------------- documents
def _staf_image_node(parent, name, typ, t, curve):
    """One ``staf_image`` node reading the factor maps of ``t`` with curve ``curve``."""
    mx = _mx()
    color = typ == "color3"
    node = parent.addNode("staf_image", name, typ)
    for factor in ("A", "D", "R", "O"):
        node.setInputValue(factor, t[factor], "filename")
        if color and factor in ("A", "D"):  # Kd's A and D are colour; the rest raw data
            node.getInput(factor).setColorSpace("lin_rec709")
    node.setInputValue("phi", curve["phi"], "filename")
    node.setInputValue("phi_samples", int(curve["samples"]), "integer")
    if color:
        node.setInputValue("j_min", mx.Vector3(*curve["j_min"]), "vector3")
        node.setInputValue("j_max", mx.Vector3(*curve["j_max"]), "vector3")
    else:
        node.setInputValue("j_min", float(curve["j_min"][0]), "float")
        node.setInputValue("j_max", float(curve["j_max"][0]), "float")
    # Authored, not left to the defaults: Storm takes these for the node's samplers.
    for mode in ("uaddressmode", "vaddressmode"):
        node.setInputValue(mode, "clamp", "string")
    node.setInputValue("filtertype", "linear", "string")
    return node


#: The primvars that scale and offset a material's global time per prim, per instance
#: or per vertex: ``t' = staf_timeScale * t + staf_timeOffset``. Not namespaced
#: (``staf:timeScale``): MaterialX's GLSL generator and Storm's both write a geomprop's
#: name into GLSL identifiers as it is (``i_geomprop_<name>``, ``HdGet_<name>()``).
TIME_SCALE_PRIMVAR = "staf_timeScale"
TIME_OFFSET_PRIMVAR = "staf_timeOffset"
#: Each time primvar with the value it has where it is not authored (t' = t).
TIME_PRIMVARS = {TIME_SCALE_PRIMVAR: 1.0, TIME_OFFSET_PRIMVAR: 0.0}


def _effective_time(parent, time: float):
    """The node giving the global time each shaded point sees: ``time`` scaled and
    offset by the geometry's time primvars (1 and 0 where they are not authored)."""
    def primvar(name):
        node = parent.addNode("geompropvalue", name, "float")
        node.setInputValue("geomprop", name, "string")
        node.setInputValue("default", TIME_PRIMVARS[name], "float")
        return node

    scaled = parent.addNode("multiply", "scaled_time", "float")
    scaled.setInputValue("in1", float(time), "float")
    scaled.addInput("in2", "float").setConnectedNode(primvar(TIME_SCALE_PRIMVAR))
    shifted = parent.addNode("add", "effective_global_time", "float")
    shifted.addInput("in1", "float").setConnectedNode(scaled)
    shifted.addInput("in2", "float").setConnectedNode(primvar(TIME_OFFSET_PRIMVAR))
    return shifted


def _global_time(parent, time: float):
    """The global time as a node (what every staf node's time input connects to)."""
    node = parent.addNode("constant", "global_time", "float")
    node.setInputValue("value", float(time), "float")
    return node


def _staf_node(parent, group, textures, typ, time):
    """The group's value: one ``staf_image`` node; with several curve sets, one per set
    times its ``staf_label`` mask, summed. ``time``: the node of the global time."""
    t = textures[group]
    curves = [t, *(t.get("sets") or [])]
    nodes = [_staf_image_node(parent, f"{group}_staf{c if c else ''}", typ, t, curve)
             for c, curve in enumerate(curves)]
    for node in nodes:
        node.addInput("time", "float").setConnectedNode(time)
    if len(nodes) == 1:
        return nodes[0]
    out = None
    for c, node in enumerate(nodes):
        label = parent.addNode("staf_label", f"{group}_label{c}", "float")
        label.setInputValue("labels", t["labels"], "filename")
        label.setInputValue("curve_set", c, "integer")
        for mode in ("uaddressmode", "vaddressmode"):
            label.setInputValue(mode, "clamp", "string")
        masked = parent.addNode("multiply", f"{group}_set{c}", typ)
        masked.addInput("in1", typ).setConnectedNode(node)
        masked.addInput("in2", "float").setConnectedNode(label)
        if out is None:
            out = masked
            continue
        total = parent.addNode("add", f"{group}_sets{c}", typ)
        total.addInput("in1", typ).setConnectedNode(out)
        total.addInput("in2", typ).setConnectedNode(masked)
        out = total
    return out


def _keep_only_upstream(doc, root) -> None:
    """Remove every node ``root`` does not read from (the groups an unlit material
    leaves out; the time nodes they shared with the kept group stay)."""
    kept, stack = set(), [root]
    while stack:
        node = stack.pop()
        if node.getName() in kept:
            continue
        kept.add(node.getName())
        stack.extend(n for n in (i.getConnectedNode() for i in node.getInputs()) if n)
    for node in doc.getNodes():
        if node.getName() not in kept:
            doc.removeNode(node.getName())


def material_document(textures: dict, *, time: float = 0.0, name: str = "STAF",
                      unlit: str | None = None):
    """A document with one material evaluating the model at global ``time``, scaled and
    offset where the geometry carries the primvars :data:`TIME_SCALE_PRIMVAR` and
    :data:`TIME_OFFSET_PRIMVAR`.

    Parameters
    ----------
    textures
        :func:`bake_textures`' result.
    unlit
        ``None`` for the paper's BRDF (``ND_staf_surface_surfaceshader``); a
        parameter group (``"Kd"``, ``"Ks"``, ``"sigma"``) for an unlit
        material whose emission is that parameter's value (for checking the
        ``staf`` nodes against ``staf eval``; at the global ``time``, without the time
        primvars).

    Returns
    -------
    (doc, material) : the document (keep it alive: MaterialX elements hold it
    weakly) and its material node.
    """
    mx = _mx()
    doc = mx.createDocument()
    doc.importLibrary(staf_library())
    # An unlit check material is drawn in texture space, where no geometry carries
    # primvars: it reads the global time alone.
    now = _global_time(doc, time) if unlit else _effective_time(doc, time)
    nodes = {"Kd": _staf_node(doc, "Kd", textures, "color3", now),
             "Ks": _staf_node(doc, "Ks", textures, "float", now),
             "sigma": _staf_node(doc, "sigma", textures, "float", now)}
    if unlit is None:
        shader = doc.addNode("staf_surface", f"{name}_surface", "surfaceshader")
        shader.addInput("Kd", "color3").setConnectedNode(nodes["Kd"])
        shader.addInput("Ks", "float").setConnectedNode(nodes["Ks"])
        shader.addInput("sigma", "float").setConnectedNode(nodes["sigma"])
    else:
        if unlit not in nodes:
            raise InputError(f"unlit: unknown parameter group {unlit!r}")
        value = nodes[unlit]
        if unlit != "Kd":
            value = doc.addNode("convert", f"{unlit}_color", "color3")
            value.addInput("in", "float").setConnectedNode(nodes[unlit])
        shader = doc.addNode("surface_unlit", f"{name}_unlit", "surfaceshader")
        shader.addInput("emission_color", "color3").setConnectedNode(value)
    _keep_only_upstream(doc, shader)
    material = doc.addMaterialNode(name, shader)
    validate(doc)
    return doc, material


def validate(doc) -> None:
    """Raise :class:`StafError` with MaterialX's first message when ``doc`` is invalid."""
    ok, message = doc.validate()
    if not ok:
        raise StafError(f"MaterialX document does not validate: {message.splitlines()[0]}")


def flatten(doc):
    """A copy of ``doc`` with every STAF node replaced by its stdlib nodegraph.

    The copy references the standard libraries only, so a renderer without
    the STAF library on its search path (``PXR_MTLX_PLUGIN_SEARCH_PATHS``)
    renders it the same.
    """
    mx = _mx()
    flat = mx.createDocument()
    flat.copyContentFrom(doc)
    flat.importLibrary(staf_library(source_implementations=False))
    flat.flattenSubgraphs()
    out = mx.createDocument()
    out.copyContentFrom(flat)
    out.importLibrary(standard_libraries())
    leftover = [n.getName() for n in out.getNodes() if n.getCategory().startswith("staf")]
    if leftover:
        raise StafError(f"flatten: STAF nodes left after flattening: {', '.join(leftover)}")
    validate(out)
    return out


def generate(material, target: str):
    """Shader source of ``material`` for a MaterialX code generator target.

    Returns
    -------
    dict of stage name -> source text.
    """
    mx = _mx()
    import MaterialX.PyMaterialXGenShader as gs

    if target == "genglsl":
        from MaterialX.PyMaterialXGenGlsl import GlslShaderGenerator as Gen
    elif target == "genosl":
        from MaterialX.PyMaterialXGenOsl import OslShaderGenerator as Gen
    elif target == "genmdl":
        from MaterialX.PyMaterialXGenMdl import MdlShaderGenerator as Gen
    elif target == "genmsl":
        from MaterialX.PyMaterialXGenMsl import MslShaderGenerator as Gen
    else:
        raise InputError(f"unknown MaterialX target {target!r}; expected one of "
                         f"{', '.join(TARGETS)}")
    gen = Gen.create()
    ctx = gs.GenContext(gen)
    ctx.registerSourceCodeSearchPath(mx.getDefaultDataSearchPath())
    ctx.getOptions().fileTextureVerticalFlip = target in ("genglsl", "genmsl")
    shader = gen.generate(material.getName(), material, ctx)
    stages = [shader.getStage(i) for i in range(shader.numStages())]
    return {s.getName(): s.getSourceCode() for s in stages}


__all__ = ["TARGETS", "TIME_OFFSET_PRIMVAR", "TIME_PRIMVARS", "TIME_SCALE_PRIMVAR",
           "bake_textures", "flatten", "generate", "material_document", "staf_library",
           "standard_libraries", "validate"]
