"""Cycles, Blender's path tracer, as a second production renderer (``--renderer cycles``).

Two paths, both through Blender's own USD importer (the ``bpy`` wheel) with its
default options, in a child process (:mod:`pipeline.render.cycles_worker`) that has
none of this project's files on any path:

- ``cycles``: what an artist who imports the shot gets. Blender's importer converts
  UsdPreviewSurface only, so a STAF material renders as its UsdPreviewSurface
  fallback (a Principled BSDF on the maps baked at the preview's keyframes,
  :mod:`pipeline.publish.preview`): its look at the keyframe time codes, not the
  model between them.
- ``cycles-osl``: Cycles' OSL backend running MaterialX's GenOsl output of the
  material's portable network (standard-library nodes only), generated here from the
  network as the stage authors it, at each frame's STAF time. MaterialX's OSL needs
  three changes Cycles asks for (:func:`osl_source`): its ``#include`` files pasted
  in (Cycles' compiler searches its own folder only), without ``#pragma once`` (which
  crashes it), and the texture coordinate taken from the ``st`` UV map (Cycles' OSL
  ``u, v`` are the triangle's, not the mesh's UVs), clamped to the maps' outer texel
  centres (its ``texture()`` ignores the wrap mode).

What Blender's importer gets wrong about UsdLux and UsdGeom is set right after the
import and reported as warnings (:mod:`pipeline.render.cycles_worker`).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..core.errors import StafError
from .child import ChildProcess

WORKER = Path(__file__).with_name("cycles_worker.py")
START_TIMEOUT_S = 120.0
FRAME_TIMEOUT_S = 900.0
MODES = ("cycles", "cycles-osl")


def worker_environment() -> dict[str, str]:
    """The child's environment: this one without the project's schema plugin and
    MaterialX library on USD's paths (Blender's importer sees what any studio's has)."""
    import os

    from ..core.shading.schema import environment_without

    return environment_without(os.environ)


def osl_source(material_prim, time: float, shape) -> str:
    """MaterialX GenOsl source of a STAF material's portable network at global ``time``,
    changed as Cycles' OSL compiler needs (see the module docstring); ``shape``: the
    factor maps' ``(rows, cols)``.

    Cycles' OSL ``texture()`` ignores the wrap mode it is given (OpenImageIO's default,
    black, applies), so the maps would fade to black within half a texel of the edges:
    the texture coordinate is clamped to the outer texels' centres instead, which is the
    ``clamp`` address mode the network asks for.

    Raises
    ------
    StafError
        When the material has no portable network or MaterialX cannot generate it.
    """
    import MaterialX as mx
    from pxr import UsdShade

    from ..core.shading.materialx import generate
    from ..core.shading.usd_material import select_network
    from .web_view import network_document

    stage = material_prim.GetStage()
    select_network(stage, "portable")
    doc, surface, time_node = network_document(UsdShade.Material(material_prim))
    time_node.setInputValue("value", float(time), "float")
    material = doc.addMaterialNode(f"{material_prim.GetName()}_osl", surface)
    source = generate(material, "genosl")["pixel"]
    include = Path(mx.__file__).parent / "libraries" / "stdlib" / "genosl" / "include"
    seen: set[Path] = set()

    def inline(text: str) -> str:
        def paste(match):
            path = include / match.group(1)
            if not path.is_file():
                return match.group(0)
            if path in seen:
                return ""
            seen.add(path)
            return inline(path.read_text())
        text = re.sub(r'^\s*#include\s+"([^"]+)"', paste, text, flags=re.M)
        return re.sub(r"^\s*#pragma once\s*$", "", text, flags=re.M)

    source = inline(source)
    if "vector2(u,v)" not in source:
        raise StafError(f"{material_prim.GetPath()}: MaterialX's OSL reads no texture "
                        "coordinate where Cycles' UV map could go")
    rows, cols = (int(n) for n in shape)
    u = f"clamp(mx_uv[0], {0.5 / cols:.9g}, {1 - 0.5 / cols:.9g})"
    v = f"clamp(mx_uv[1], {0.5 / rows:.9g}, {1 - 0.5 / rows:.9g})"
    source = source.replace("vector2(u,v)", f"vector2({u}, {v})")
    # The shader's first parameter: the UV map, fed by a UV Map node in the worker.
    return re.sub(r"(\n\(\n)", r"\1    point mx_uv = point(0),\n", source, count=1)


class CyclesRenderer(ChildProcess):
    """A Cycles child process rendering frames of USD stages (use as a context manager).

    ``mode``: ``"cycles"`` (the importer's materials: the UsdPreviewSurface fallback) or
    ``"cycles-osl"`` (each STAF material's portable network through OSL).

    Raises
    ------
    StafError
        When bpy is missing or Cycles has no OSL (``cycles-osl``), in one line.
    """

    def __init__(self, mode: str = "cycles"):
        if mode not in MODES:
            raise StafError(f"Cycles mode must be one of {MODES}, got {mode!r}")
        self.mode = mode
        self.imported: dict = {}
        super().__init__(WORKER, worker_environment(), "Cycles", start_timeout=START_TIMEOUT_S)
        if mode == "cycles-osl" and not self.hello.get("osl"):
            self.close()
            raise StafError("this Blender's Cycles is built without OSL")
        self.name = f"{mode} (Blender {self.hello['blender']})"

    def render(self, stage_path, description, resolution, code: float,
               spp: int) -> np.ndarray:
        """``(height, width, 4)`` float32 linear RGBA of ``stage_path`` at time ``code``;
        ``description``: the stage read at ``code`` (:func:`~pipeline.render.usd_scene.
        read_scene`), for the camera and the lights' UsdLux values."""
        from ..core.exr import read_exr_channels

        width, height = map(int, resolution)
        out = self.scratch / "frame.exr"
        out.unlink(missing_ok=True)
        camera = description.camera
        name = camera.path.rsplit("/", 1)[-1]
        request = {
            "stage": str(Path(stage_path).resolve()), "camera": name,
            "width": width, "height": height, "frame": float(code), "samples": int(spp),
            "out": str(out),
            "cameras": {name: {"projection": camera.projection, "width": camera.width,
                               "fstop": camera.fstop}},
            "lights": {light.path.rsplit("/", 1)[-1]: {
                "irradiance": [float(c) for c in light.color],
                "angle_deg": float(light.size[0]) if light.size else 0.0}
                for light in description.lights if light.kind == "distant"},
            "osl": None}
        if self.mode == "cycles-osl":
            names = [m.path.rsplit("/", 1)[-1] for m in description.staf_materials()]
            if len(set(names)) < len(names):
                # Blender names imported materials by their prim's name (STAF.001 ...):
                # which is which cannot be told from here.
                raise StafError(f"cycles-osl: the shot's STAF materials share names "
                                f"({', '.join(sorted(names))}); Blender's import cannot "
                                "tell them apart")
            request["osl"] = {
                m.path.rsplit("/", 1)[-1]: osl_source(description.stage.GetPrimAtPath(m.path),
                                                      m.staf_time(code), m.model.shape)
                for m in description.staf_materials()}
        reply = self.ask(request, FRAME_TIMEOUT_S, f"frame at time code {code:g}")
        if not reply.get("ok"):
            detail = "; ".join(reply.get("log", []))
            raise StafError(f"Cycles could not render {stage_path}: {reply.get('error')}"
                            + (f" ({detail[-300:]})" if detail else ""))
        self.warnings.extend(reply.get("warnings", []))
        self.imported = reply.get("imported", {})
        rgba = read_exr_channels(out, tuple("RGBA")).astype(np.float32)
        if rgba.shape[:2] != (height, width):
            raise StafError(f"Cycles wrote a {rgba.shape[1]}x{rgba.shape[0]} frame, "
                            f"{width}x{height} was asked")
        return rgba
