"""Storm, OpenUSD's Hydra GL renderer, as a renderer of the project (``--renderer storm``).

Storm ships inside the ``bpy`` wheel (Blender as a Python module, OpenUSD
26.03 with usdImaging, hdStorm and hdMtlx). Its ``pxr`` lives in the wheel,
apart from ``sys.path``, and cannot share a process with usd-core's, so
:class:`StormRenderer` runs :mod:`pipeline.render.storm_worker` in a child
process with only that ``pxr`` on ``PYTHONPATH`` and the project's USD schema
and MaterialX library on ``PXR_PLUGINPATH_NAME`` and
``PXR_MTLX_PLUGIN_SEARCH_PATHS`` (what a studio sets for its own Storm),
under this process's Xvfb. The child renders the USD stage itself, as
``usdrecord`` would: Storm reads the stage, its lights and materials; nothing
of the project's scene translation is involved. No sampling override is
passed on: Storm filters textures as it does for any user.

A frame whose material Storm cannot compile (it would draw it flat grey) is
an error, with Storm's reason.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import numpy as np

from ..core.errors import StafError
from .child import ChildProcess

WORKER = Path(__file__).with_name("storm_worker.py")
START_TIMEOUT_S = 120.0
FRAME_TIMEOUT_S = 600.0
# Mesa settings that would make texture sampling exact: never handed to Storm.
SAMPLING_OVERRIDES = ("MESA_EXTENSION_OVERRIDE", "LP_PERF")
# What Storm prints when a material does not compile or lacks an input: the frame would
# show a fallback, so these end the render.
MATERIAL_FAILURES = ("Failed to compile shader", "MxException", "Could not find a nodedef",
                     "NodeDef not found", "Unable to create the Glslfx",
                     "Could not find texture", "Failed to compile")
# usdMtlx does not know the BSDF type of a custom BSDF node's output; harmless.
HARMLESS = ("unrecognized type BSDF",)


def storm_pxr_path() -> Path:
    """The ``site-packages`` folder of the ``bpy`` wheel that holds its ``pxr``.

    Raises
    ------
    StafError
        When bpy is not installed or has no pxr.
    """
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise StafError("Storm needs the bpy wheel (Blender as a module, Python 3.13): "
                        "pip install 'bpy>=5.2.3,<5.3'")
    root = Path(spec.submodule_search_locations[0])
    found = sorted(root.glob("*/python/lib/python3.*/site-packages/pxr/__init__.py"))
    if not found:
        raise StafError(f"{root}: the bpy wheel holds no pxr package "
                        "(expected VERSION/python/lib/python3.13/site-packages/pxr)")
    return found[-1].parent.parent


def worker_environment(display: str, *, project_files: bool = True) -> dict[str, str]:
    """The child's environment: bpy's pxr first on PYTHONPATH, the display, no sampling
    overrides, and the project's schema plugin and MaterialX library on USD's search
    paths, or (``project_files=False``) none of the project's files on any path: what
    another studio's Storm has."""
    from ..core.shading.schema import environment, environment_without

    env = {k: v for k, v in os.environ.items() if k not in SAMPLING_OVERRIDES}
    paths = [str(storm_pxr_path())] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep)
                                        if p]
    env["PYTHONPATH"] = os.pathsep.join(paths)
    env = {**env, **environment()} if project_files else environment_without(env)
    env["DISPLAY"] = display
    return env


class StormRenderer(ChildProcess):
    """A Storm child process rendering frames of USD stages (use as a context manager).

    With the project's files on its paths (the project's own renders) every material's
    ``stafNetwork`` is set to ``library`` in the stage's session layer: the exact lobe.
    ``project_files=False`` keeps every file of this project off Storm's paths (no
    schema plugin, no MaterialX library: what another studio's Storm has, where only
    standard-library networks compile) and renders what the stage selects: the
    asset's default, ``portable``, unless the shot chose otherwise.

    Raises
    ------
    StafError
        When bpy, Xvfb or a GL 4.5 context is missing, in one line.
    """

    def __init__(self, *, project_files: bool = True):
        from .display import start_xvfb

        self.network = "library" if project_files else None
        super().__init__(WORKER, worker_environment(start_xvfb(), project_files=project_files),
                         "Storm", start_timeout=START_TIMEOUT_S)
        self.version = self.hello["usd"]
        self.gl = self.hello["gl"]
        self.name = f"storm (OpenUSD {self.version}, {self.gl})"

    def render(self, stage_path, camera: str, resolution, code: float) -> np.ndarray:
        """``(height, width, 4)`` float32 linear RGBA of ``stage_path`` at time ``code``."""
        from ..core.exr import read_exr_channels

        width, height = map(int, resolution)
        out = self.scratch / "frame.exr"
        out.unlink(missing_ok=True)
        request = {"stage": str(Path(stage_path).resolve()), "camera": camera,
                   "width": width, "height": height, "code": float(code), "out": str(out),
                   "network": self.network}
        reply = self.ask(request, FRAME_TIMEOUT_S, f"frame at time code {code:g}")
        diagnostics = reply.get("diagnostics", [])
        failures = [d for d in diagnostics if any(f in d for f in MATERIAL_FAILURES)]
        if not reply.get("ok"):
            raise StafError(f"Storm could not render {stage_path}: "
                            f"{reply.get('error', '').split(': ', 1)[-1]}")
        if failures or reply.get("errors"):
            reason = (failures or reply["errors"])[0].strip()
            raise StafError(f"Storm could not render {stage_path} at time code {code:g}: "
                            f"{reason[:300]}")
        self.warnings.extend(f"Storm: {d.strip()[:300]}" for d in diagnostics
                             if not any(h in d for h in HARMLESS))
        rgba = read_exr_channels(out, tuple("RGBA")).astype(np.float32)
        if rgba.shape[:2] != (height, width):
            raise StafError(f"Storm wrote a {rgba.shape[1]}x{rgba.shape[0]} frame, "
                            f"{width}x{height} was asked")
        return rgba
