"""The Storm render process: OpenUSD's Hydra Storm, driven the way ``usdrecord`` drives it.

Run by :mod:`pipeline.render.storm` as ``python storm_worker.py`` with the
``pxr`` of the ``bpy`` wheel (Blender as a module: OpenUSD with usdImaging,
hdStorm and hdMtlx) first on ``PYTHONPATH``, never with usd-core's: the two
cannot share a process. It imports nothing of the project.

It opens a hidden GL 4.5 core window (glfw, under Xvfb with Mesa llvmpipe
here), then reads one JSON request per line on stdin::

    {"stage": PATH, "camera": PRIM_PATH, "width": W, "height": H,
     "code": TIME_CODE, "out": EXR_PATH, "network": VARIANT or null}

and answers one JSON line per request on stdout: ``{"ok": true, "seconds":
S, "diagnostics": [...]}`` (what Storm printed while rendering, one entry per
line) or ``{"ok": false, "error": "..."}``. Frames are recorded by
``UsdAppUtils.FrameRecorder`` with the scene's own lights (no camera light),
colour correction off (linear RGBA, half-float EXR), purposes default and
render, dome lights visible to the camera. The camera's vertical aperture is
set, in a session layer, to give the requested aspect (the horizontal field
of view is kept, as Mitsuba's ``fov_axis="x"`` does); so is, when the request
names one, every material's ``stafNetwork`` variant.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time

# Every frame posts this harmless GL error from Storm's indirect draw on Mesa (the
# images are right); anything else Storm raises is reported.
BENIGN = ("_ExecuteDrawIndirect",)


def _gl_context():
    import glfw

    if not glfw.init():
        raise RuntimeError("glfw could not initialise (no X display?)")
    glfw.window_hint(glfw.VISIBLE, glfw.FALSE)
    glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, 4)
    glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, 5)
    glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
    glfw.window_hint(glfw.OPENGL_FORWARD_COMPAT, True)
    window = glfw.create_window(64, 64, "staf storm", None, None)
    if not window:
        raise RuntimeError("glfw could not create a GL 4.5 core context")
    glfw.make_context_current(window)
    return window


def _gl_renderer() -> str:
    import ctypes

    try:
        gl = ctypes.CDLL("libGL.so.1")
        gl.glGetString.restype = ctypes.c_char_p
        return " / ".join(gl.glGetString(name).decode() for name in (0x1F01, 0x1F02))
    except (OSError, AttributeError):
        return "unknown GL"


def _vertical_aperture(horizontal: float, width: int, height: int) -> float:
    """The vertical aperture for which FrameRecorder's ``int(width / aspect)`` (float
    arithmetic) is exactly ``height``."""
    import numpy as np

    vertical = horizontal * height / width
    for step in range(64):
        for sign in (1, -1):
            v = np.float32(vertical) * np.float32(1 + sign * step * 1e-7)
            aspect = np.float32(horizontal) / v
            if int(np.float32(width) / aspect) == height:
                return float(v)
    return vertical


def _unknown_shaders(stage) -> list[str]:
    """``"ID (material PATH)"`` for every shader of a bound MaterialX network that Storm's
    shader registry (Sdr, with UsdMtlx's nodedefs) does not know: Storm would drop such
    a material without a word and draw a fallback."""
    from pxr import Sdr, Usd, UsdGeom, UsdShade

    registry = Sdr.Registry()
    materials = {}
    for prim in Usd.PrimRange(stage.GetPseudoRoot(), Usd.TraverseInstanceProxies()):
        if prim.IsA(UsdGeom.Gprim):
            bound = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]
            if bound:
                materials[str(bound.GetPath())] = bound
    unknown = []
    for path, material in sorted(materials.items()):
        output = material.GetSurfaceOutput("mtlx")
        if not output or not output.HasConnectedSource():
            continue
        todo, seen = [output], set()
        while todo:
            for source in todo.pop().GetConnectedSources()[0]:
                prim = source.source.GetPrim()
                if prim.GetPath() in seen or prim.IsA(UsdShade.Material):
                    continue
                seen.add(prim.GetPath())
                connectable = UsdShade.ConnectableAPI(prim)
                if prim.IsA(UsdShade.Shader):
                    shader_id = UsdShade.Shader(prim).GetIdAttr().Get()
                    if not registry.GetShaderNodeByIdentifierAndType(shader_id, "mtlx"):
                        unknown.append(f"{shader_id} (material {path})")
                todo.extend(connectable.GetInputs())
                todo.extend(connectable.GetOutputs())
    return unknown


def _recorder():
    from pxr import UsdAppUtils

    recorder = UsdAppUtils.FrameRecorder("HdStormRendererPlugin", True)
    recorder.SetCameraLightEnabled(False)
    recorder.SetColorCorrectionMode("disabled")
    recorder.SetIncludedPurposes(["default", "render"])
    recorder.SetDomeLightVisibility(True)
    recorder.SetComplexity(1.0)
    return recorder


class _Session:
    """The open stage (with a session layer for the camera's aperture) and its recorder.

    A FrameRecorder's imaging engine populates its scene once: handed another stage it
    would keep drawing the first. So each stage gets its own recorder.
    """

    def __init__(self):
        self.key = None
        self.stage = None
        self.recorder = None

    def open(self, path: str, network: str | None):
        from pxr import Usd

        if (path, network) != self.key:
            stage = Usd.Stage.Open(path, Usd.Stage.LoadAll)
            if stage is None:
                raise RuntimeError(f"{path}: cannot open as USD")
            if network:
                _select_network(stage, network)
            unknown = _unknown_shaders(stage)
            if unknown:
                raise RuntimeError(f"Storm knows no MaterialX nodedef {unknown[0]} (is its "
                                   "library on PXR_MTLX_PLUGIN_SEARCH_PATHS?)")
            self.recorder = None  # the old engine goes before the new one starts
            self.key, self.stage, self.recorder = (path, network), stage, _recorder()
        return self.stage, self.recorder


def _select_network(stage, network: str) -> None:
    """Every material's ``stafNetwork`` variant set to ``network``, in the session layer
    (the stage's files unchanged)."""
    from pxr import Usd

    materials = [p for p in stage.Traverse() if p.GetVariantSets().HasVariantSet("stafNetwork")]
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        for prim in materials:  # collected first: each selection recomposes the stage
            variants = prim.GetVariantSets()
            if network not in variants.GetVariantSet("stafNetwork").GetVariantNames():
                raise RuntimeError(f"{prim.GetPath()}: no stafNetwork variant {network!r}")
            variants.SetSelection("stafNetwork", network)


def _camera(stage, path: str, width: int, height: int, code):
    from pxr import Usd, UsdGeom

    prim = stage.GetPrimAtPath(path)
    if not prim or not prim.IsA(UsdGeom.Camera):
        raise RuntimeError(f"no camera at {path}")
    camera = UsdGeom.Camera(prim)
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        horizontal = camera.GetHorizontalApertureAttr().Get(code)
        camera.GetVerticalApertureAttr().Set(_vertical_aperture(horizontal, width, height),
                                             code)
    return camera


def _posted_errors(exc) -> list[str]:
    """The errors of a ``Tf.ErrorException`` that are not the benign indirect-draw one."""
    entries = [e.strip() for e in str(exc).split("Error in ") if e.strip()]
    return [e.splitlines()[0][:300] for e in entries if not any(b in e for b in BENIGN)]


def _render(session, request) -> dict:
    from pxr import Tf, Usd

    stage, recorder = session.open(request["stage"], request.get("network"))
    code = Usd.TimeCode(float(request["code"]))
    width, height = int(request["width"]), int(request["height"])
    camera = _camera(stage, request["camera"], width, height, code)
    recorder.SetImageWidth(width)
    start = time.perf_counter()
    errors = []
    try:
        ok = recorder.Record(stage, camera, code, request["out"])
    except Tf.ErrorException as exc:  # errors Storm posted; the frame may still be written
        ok, errors = True, _posted_errors(exc)
    seconds = time.perf_counter() - start
    if not ok or not os.path.isfile(request["out"]):
        raise RuntimeError("Storm wrote no image" + (f": {errors[0]}" if errors else ""))
    return {"ok": True, "seconds": seconds, "errors": errors}


def main() -> int:
    out, err = sys.stdout, sys.stderr
    try:
        _gl_context()
        from pxr import Usd

        hello = {"ok": True, "renderer": _recorder().GetCurrentRendererId(),
                 "usd": "{}.{:02d}".format(*Usd.GetVersion()[1:]), "gl": _gl_renderer()}
    except Exception as exc:  # reported to the parent in one line
        hello = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
    out.write(json.dumps(hello) + "\n")
    out.flush()
    if not hello["ok"]:
        return 1
    session = _Session()
    for line in sys.stdin:
        if not line.strip():
            continue
        request = json.loads(line)
        # What Storm prints (material compile failures, missing textures) goes to fd 2:
        # captured per frame and returned with the answer.
        with tempfile.TemporaryFile(mode="w+b") as capture:
            saved = os.dup(2)
            err.flush()
            os.dup2(capture.fileno(), 2)
            try:
                reply = _render(session, request)
            except Exception as exc:  # reported to the parent in one line
                reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
            finally:
                err.flush()
                os.dup2(saved, 2)
                os.close(saved)
            capture.seek(0)
            text = capture.read().decode("utf-8", "replace")
        reply["diagnostics"] = [ln.rstrip() for ln in text.splitlines() if ln.strip()]
        out.write(json.dumps(reply) + "\n")
        out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
