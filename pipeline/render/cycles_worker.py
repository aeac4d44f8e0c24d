"""The Cycles render process: a USD stage imported by Blender's own importer, rendered by Cycles.

Run by :mod:`pipeline.render.cycles` as ``python cycles_worker.py`` with the ``bpy``
wheel (Blender as a module). It imports nothing of the project and no usd-core: the
stage comes into Blender through ``bpy.ops.wm.usd_import`` with its default options,
as an artist's import would. One JSON request per line on stdin::

    {"stage": PATH, "camera": NAME, "width": W, "height": H, "frame": TIME_CODE,
     "samples": N, "out": EXR_PATH, "cameras": {NAME: {...}}, "lights": {NAME: {...}},
     "osl": {MATERIAL: OSL_SOURCE} or null}

answered by one JSON line on stdout: ``{"ok": true, "seconds": S, "imported": {...},
"warnings": [...]}`` or ``{"ok": false, "error": "..."}``.

After the import, what the importer gets wrong about UsdLux and UsdGeom (measured with
bpy 5.2) is set right from the parent's reading of the stage, and said in
``warnings``: a DistantLight's sun strength (the importer gives 4x its UsdLux
illuminance, and twice its angle), a camera's depth of field (on, where USD's
``fStop`` 0 means a pinhole) and an orthographic camera's width (its aperture taken
in scene units, not tenths). Materials are left as the importer made them, unless
``osl`` names them: then each is a Script node running that OSL (Cycles' OSL backend,
CPU only), its ``mx_uv`` input fed by the mesh's ``st`` UV map.

The frame is written as a 32-bit float OpenEXR (linear; Cycles' view transform does
not touch EXR output), the path tracer's own sampling: box pixel filter of one pixel,
no denoising, no adaptive sampling.
"""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile
import time

# Run as a script, this file's folder leads sys.path, and it holds the project's
# cycles.py: Blender's own cycles add-on would import that instead.
sys.path[:] = [p for p in sys.path
               if os.path.realpath(p or ".") != os.path.dirname(os.path.realpath(__file__))]


def _reset():
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    import addon_utils

    if not addon_utils.check("cycles")[1]:  # a factory reset can leave it off
        addon_utils.enable("cycles", default_set=True)
    # A world must exist for the importer to turn a DomeLight into it; a new one is grey.
    world = bpy.data.worlds.new("World")
    for node in world.node_tree.nodes:
        if node.bl_idname == "ShaderNodeBackground":
            node.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    bpy.context.scene.world = world


def _imported() -> dict:
    """What the import brought: per material its node types and the Principled BSDF's
    linked inputs; per object its type."""
    import bpy

    materials = {}
    for material in bpy.data.materials:
        tree = material.node_tree
        nodes = sorted({n.bl_idname for n in tree.nodes}) if tree else []
        linked = sorted(i.name for n in (tree.nodes if tree else ())
                        if n.bl_idname == "ShaderNodeBsdfPrincipled"
                        for i in n.inputs if i.is_linked)
        materials[material.name] = {"nodes": nodes, "principled_linked": linked}
    objects = {o.name: o.type for o in bpy.data.objects}
    return {"materials": materials, "objects": objects}


def _fix_lights(lights: dict, warnings: list) -> None:
    import bpy

    for name, light in lights.items():
        obj = bpy.data.objects.get(name)
        if obj is None or obj.type != "LIGHT" or obj.data.type != "SUN":
            warnings.append(f"Cycles: the import made no sun of the DistantLight {name}")
            continue
        sun = obj.data
        rgb = [float(c) for c in light["irradiance"]]
        strength = max(rgb)
        if abs(sun.energy - strength) > 1e-6 * max(strength, 1e-12):
            warnings.append(f"Cycles: Blender's importer gave the sun {name} strength "
                            f"{sun.energy:g} where UsdLux says {strength:g} W/m^2; set to it")
        sun.energy = strength
        sun.color = [c / strength for c in rgb] if strength > 0 else [1.0, 1.0, 1.0]
        sun.angle = math.radians(float(light["angle_deg"]))
        if hasattr(sun, "normalize"):
            sun.normalize = True  # the strength is the irradiance, whatever the angle
        if hasattr(sun, "exposure"):
            sun.exposure = 0.0


def _fix_camera(name: str, camera: dict, warnings: list):
    import bpy

    obj = bpy.data.objects.get(name)
    if obj is None or obj.type != "CAMERA":
        raise RuntimeError(f"the import made no camera {name}")
    data = obj.data
    if data.dof.use_dof and camera["fstop"] <= 0:
        warnings.append(f"Cycles: Blender's importer turned depth of field on for {name} "
                        "(USD fStop 0: a pinhole); off")
        data.dof.use_dof = False
    data.sensor_fit = "HORIZONTAL"
    if camera["projection"] == "orthographic":
        if abs(data.ortho_scale - camera["width"]) > 1e-6 * camera["width"]:
            warnings.append(f"Cycles: Blender's importer made {name} {data.ortho_scale:g} "
                            f"wide where its aperture says {camera['width']:g}; set to it")
        data.ortho_scale = camera["width"]
    return obj


def _osl_modules():
    """Blender's own ``oslquery`` (and the OpenImageIO it was built with), which compiling a
    Script node needs; the wheel keeps them in its bundled site-packages."""
    import bpy

    site = os.path.join(bpy.utils.system_resource("PYTHON"), "lib",
                        "python{}.{}".format(*sys.version_info[:2]), "site-packages")
    sys.path.insert(0, site)
    try:
        import OpenImageIO  # noqa: F401 - the build oslquery links against
        import oslquery  # noqa: F401
    finally:
        sys.path.remove(site)


def _use_osl(sources: dict, warnings: list) -> None:
    import bpy
    import cycles.osl

    _osl_modules()
    scene = bpy.context.scene
    scene.cycles.shading_system = True
    for name, source in sources.items():
        material = bpy.data.materials.get(name)
        if material is None:
            raise RuntimeError(f"the import made no material {name} to run OSL in")
        material.use_nodes = True
        tree = material.node_tree
        tree.nodes.clear()
        script = tree.nodes.new("ShaderNodeScript")
        script.mode = "INTERNAL"
        script.script = bpy.data.texts.new(f"{name}.osl")
        script.script.from_string(source)
        messages: list[str] = []
        cycles.osl.update_script_node(script, lambda level, text, out=messages: out.append(
            f"{level}: {text}"))
        if not script.outputs:
            raise RuntimeError(f"OSL of {name} does not compile: "
                               f"{messages[0] if messages else 'no outputs'}")
        if "mx_uv" in script.inputs:
            uv = tree.nodes.new("ShaderNodeUVMap")
            uv.uv_map = "st"
            tree.links.new(uv.outputs["UV"], script.inputs["mx_uv"])
        output = tree.nodes.new("ShaderNodeOutputMaterial")
        tree.links.new(script.outputs[0], output.inputs["Surface"])
        warnings.extend(f"Cycles OSL: {m}" for m in messages if "ERROR" in m.upper())


def _render(request: dict) -> dict:
    import bpy

    warnings: list[str] = []
    _reset()
    if "FINISHED" not in bpy.ops.wm.usd_import(filepath=request["stage"]):
        raise RuntimeError(f"{request['stage']}: Blender's USD importer failed")
    imported = _imported()
    scene = bpy.context.scene
    scene.camera = _fix_camera(request["camera"], request["cameras"][request["camera"]],
                               warnings)
    _fix_lights(request.get("lights", {}), warnings)
    if request.get("osl"):
        _use_osl(request["osl"], warnings)
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = int(request["samples"])
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.use_denoising = False
    scene.cycles.pixel_filter_type = "BOX"
    scene.cycles.filter_width = 1.0
    scene.render.film_transparent = True
    scene.render.resolution_x, scene.render.resolution_y = request["width"], request["height"]
    scene.render.resolution_percentage = 100
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    settings = scene.render.image_settings
    settings.file_format, settings.color_depth, settings.color_mode = "OPEN_EXR", "32", "RGBA"
    frame = float(request["frame"])
    scene.frame_set(math.floor(frame), subframe=frame - math.floor(frame))
    scene.render.filepath = request["out"]
    start = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    seconds = time.perf_counter() - start
    if not os.path.isfile(request["out"]):
        raise RuntimeError("Cycles wrote no image")
    return {"ok": True, "seconds": seconds, "imported": imported, "warnings": warnings}


def main() -> int:
    out = sys.stdout
    try:
        import bpy

        hello = {"ok": True, "blender": bpy.app.version_string,
                 "osl": bool(bpy.app.build_options.cycles_osl)}
    except Exception as exc:  # reported to the parent in one line
        hello = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
    out.write(json.dumps(hello) + "\n")
    out.flush()
    if not hello["ok"]:
        return 1
    for line in sys.stdin:
        if not line.strip():
            continue
        request = json.loads(line)
        # Blender prints its progress to fd 1, which is the answers' line: while it
        # renders, fd 1 goes to a file, kept with the answer when something fails.
        with tempfile.TemporaryFile(mode="w+b") as capture:
            saved = os.dup(1)
            out.flush()
            os.dup2(capture.fileno(), 1)
            try:
                reply = _render(request)
            except Exception as exc:  # reported to the parent in one line
                reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
            finally:
                sys.stdout.flush()
                os.dup2(saved, 1)
                os.close(saved)
            capture.seek(0)
            log = capture.read().decode("utf-8", "replace").splitlines()
        if not reply["ok"]:
            reply["log"] = [ln for ln in log if ln.strip()][-5:]
        out.write(json.dumps(reply) + "\n")
        out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
