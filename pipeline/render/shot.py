"""``staf render``: frames of a USD shot or of a published asset in the lookdev scene.

:func:`render` decides what it was given: a stage with a camera is a shot; a
stage without one that holds a TimeVaryingMaterial (a published asset: its
entry layer or version folder) is rendered in the built-in lookdev scene
(:mod:`pipeline.render.lookdev`, written into the output as ``lookdev.usda``).
Per frame it writes ``frame_NNNN.exr`` (linear Rec.709 RGBA, the time code and
the STAF time in the header) and ``frame_NNNN.png`` (display-referred through
OpenColorIO), named by time code as usdrecord names them (:func:`frame_names`);
for more than one frame a labelled ``contact_sheet.png`` and an ``animation.gif``;
and ``render.json`` (renderer, variant, samples, the display/view, per-frame seconds,
warnings).

Frames are rendered into a staging folder beside the output, which replaces
the output folder in one rename only when all succeeded: a failed or
interrupted render leaves the output as it was, and a reader never sees
frames of two renders side by side. A render into the folder of an earlier
one replaces that render's files (listed by its ``render.json``); anything
else in the folder is carried over (hard links, before the swap).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from ..core import interrupts
from ..core.errors import InputError
from ..core.folders import check_output_dir, staging_dir, swap_in, write_text_atomic
from ..core.shading.usd_material import entry_layer
from ..core.usd_stage import DEFAULT_IMAGE_WIDTH

RENDERERS = ("mitsuba", "glsl", "storm", "cycles", "cycles-osl")
#: The renderers ``portable=True`` applies to (the others have no library to leave out:
#: Mitsuba reads the schema, Cycles has none of the project's files in any case).
PORTABLE_RENDERERS = ("glsl", "storm")


def parse_frames(text: str) -> list[float]:
    """``"A:B:STEP"`` (B included when the steps land on it) or ``"A:B"`` (step 1)."""
    parts = text.split(":")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"--frames {text!r}: expected A:B:STEP with numbers") from None
    if len(values) not in (2, 3):
        raise InputError(f"--frames {text!r}: expected A:B:STEP")
    start, stop, step = (*values, 1.0) if len(values) == 2 else values
    if not np.isfinite(values).all() or step <= 0 or stop < start:
        raise InputError(f"--frames {text!r}: needs A <= B and STEP > 0")
    count = int(np.floor((stop - start) / step + 1e-9)) + 1
    if count > 100000:
        raise InputError(f"--frames {text!r}: {count} frames is too many")
    return [round(start + i * step, 10) for i in range(count)]


def frame_names(codes) -> list[str]:
    """The file stems of frames at the time codes ``codes``, after usdrecord's
    ``frame_####`` / ``frame_####.###`` placeholders: the time code zero-padded to four
    digits, with as many decimals as the codes need (one count for the whole sequence, at
    most 6), so frame 7 of a shot is ``frame_0007`` and an asset's lookdev times
    0, 0.5, 1 are ``frame_0000.0``, ``frame_0000.5``, ``frame_0001.0``.

    Parameters
    ----------
    codes : sequence of float
        Finite, distinct time codes.

    Raises
    ------
    InputError
        For a time code given twice (two frames would share a file).
    """
    codes = [float(c) for c in codes]
    precision = next((p for p in range(7)
                      if all(abs(round(c, p) - c) <= 1e-9 * max(1.0, abs(c)) for c in codes)),
                     6)
    width = 4 + (precision + 1 if precision else 0)
    names = [f"frame_{c:0{width}.{precision}f}" for c in codes]
    if len(set(names)) < len(names):
        twice = next(c for c, n in zip(codes, names, strict=True) if names.count(n) > 1)
        raise InputError(f"--time / --frames: time code {twice:g} is given twice")
    return names


def rendered_frames(out_dir: str | os.PathLike, kind: str = "exr") -> list[Path]:
    """The frames a ``staf render`` wrote into ``out_dir``, in its order (its
    ``render.json``'s): the linear EXRs (``kind="exr"``) or the display PNGs (``"png"``)."""
    out_dir = Path(out_dir)
    try:
        frames = json.loads((out_dir / "render.json").read_text())["frames"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{out_dir / 'render.json'}: not a staf render's report "
                         f"({exc})") from None
    return [out_dir / f["file" if kind == "exr" else "png"] for f in frames]


#: Global times a published asset renders at in the lookdev scene when none are given.
ASSET_TIMES = (0.0, 0.5, 1.0)


def authored_codes(path: str | os.PathLike) -> tuple[list[float], list[str]]:
    """The frames a render draws when it is given none, and warnings about them.

    A shot: its own frame range, one frame per time code from its start to its end time
    code (its ``timeCodesPerSecond`` decide what a frame is); a shot that authors no
    range: its start time code alone, with a warning. A published asset:
    :data:`ASSET_TIMES` (the lookdev scene's global times).
    """
    from ..core.sizes import MAX_FRAMES
    from ..core.usd_stage import open_stage

    stage = open_stage(entry_layer(Path(path)))
    if _is_asset(stage):
        return list(ASSET_TIMES), []
    start, end = stage.GetStartTimeCode(), stage.GetEndTimeCode()
    if not stage.HasAuthoredTimeCodeRange():
        return [float(start)], [f"{path}: the stage authors no frame range (startTimeCode, "
                                f"endTimeCode); rendered time code {start:g} only (pass "
                                "--frames A:B to render others)"]
    count = int(np.floor(end - start + 1e-9)) + 1
    if count > MAX_FRAMES:
        raise InputError(f"{path}: its frame range {start:g}..{end:g} is {count} frames, more "
                         f"than {MAX_FRAMES}; pass --frames")
    return [float(start + i) for i in range(count)], []


def _is_asset(stage) -> bool:
    """A published asset (its default prim a component holding the STAF material, no
    camera), which renders in the lookdev scene; anything else is a shot."""
    from pxr import Kind, Usd, UsdGeom

    from ..core.shading.schema import API_NAME

    root = stage.GetDefaultPrim()
    if not root or Usd.ModelAPI(root).GetKind() != Kind.Tokens.component:
        return False
    prims = list(Usd.PrimRange(root))
    return (not any(p.IsA(UsdGeom.Camera) for p in prims)
            and any(p.HasAPI(API_NAME) for p in prims))


def _contact_sheet(images, labels, path: Path, columns: int | None = None) -> None:
    from PIL import Image, ImageDraw

    h, w = images[0].shape[:2]
    columns = columns or int(np.ceil(np.sqrt(len(images))))
    rows = int(np.ceil(len(images) / columns))
    label_h = 14
    sheet = Image.new("RGB", (columns * w, rows * (h + label_h)), (24, 24, 24))
    draw = ImageDraw.Draw(sheet)
    for i, (image, label) in enumerate(zip(images, labels, strict=True)):
        x, y = (i % columns) * w, (i // columns) * (h + label_h)
        sheet.paste(Image.fromarray(image), (x, y))
        draw.text((x + 3, y + h + 1), label, fill=(220, 220, 220))
    sheet.save(path)


def _animation(images, path: Path, fps: float) -> None:
    from PIL import Image

    frames = [Image.fromarray(i) for i in images]
    frames[0].save(path, save_all=True, append_images=frames[1:], loop=0,
                   duration=max(20, round(1000 / fps)), optimize=False)


def _write_png(path: Path, image: np.ndarray, meta: dict) -> None:
    from ..core.interrupts import native

    oiio = native("OpenImageIO")

    spec = oiio.ImageSpec(image.shape[1], image.shape[0], 3, "uint8")
    for key, value in meta.items():
        spec.attribute(key, str(value))
    out = oiio.ImageOutput.create(str(path))
    if out is None or not out.open(str(path), spec):
        raise InputError(f"{path}: cannot write PNG ({oiio.geterror()})")
    out.write_image(np.ascontiguousarray(image))
    out.close()


def render(path: str | os.PathLike, out_dir: str | os.PathLike, codes, *,
           renderer: str = "mitsuba", spp: int = 64, resolution=None,
           camera: str | None = None, display: str | None = None, view: str | None = None,
           layout: str = "full", fps: float = 12.0, progress=None,
           portable: bool = False, overwrite: bool = False) -> dict:
    """Render frames of a shot or an asset; returns the report written as ``render.json``.

    Parameters
    ----------
    path : path
        A USD shot (a stage with a camera) or a published asset (entry layer
        or version folder), rendered in the lookdev scene.
    codes : sequence of float or None
        USD time codes (for an asset: global times); None: the shot's own frame range,
        an asset's :data:`ASSET_TIMES` (:func:`authored_codes`).
    renderer : {"mitsuba", "glsl", "storm", "cycles", "cycles-osl"}
        Mitsuba 3 (the exact BSDF, path traced), MaterialX's GlslRenderer (the
        library's GLSL, distant lights only), Hydra Storm rendering the USD stage
        itself (:mod:`pipeline.render.storm`), or Cycles after Blender's own USD import
        (the UsdPreviewSurface fallback; ``cycles-osl``: the portable network through
        Cycles' OSL, :mod:`pipeline.render.cycles`).
    portable : bool
        Render as a renderer without this project's files would (Storm, GLSL): the
        standard-library-only network, Storm with none of the project's files on its
        paths. Default: the exact library network.
    resolution : (int, int) or None
        Default: the stage's render settings, else 512 wide at the camera's aspect.
    progress : callable(done, total) or None
    overwrite : bool
        Replace an existing render in ``out_dir`` (the folder's other files are kept);
        otherwise a non-empty ``out_dir`` is refused, before anything is rendered and
        again at the commit (another run's output made meanwhile stays).

    Raises
    ------
    InputError
        For an unreadable stage, a bad option, a failing frame or a taken
        ``out_dir``; the output is left as it was.
    """
    from ..core.color import display_view, ocio_config

    if renderer not in RENDERERS:
        raise InputError(f"--renderer must be one of {RENDERERS}, got {renderer!r}")
    if portable and renderer not in PORTABLE_RENDERERS:
        raise InputError(f"--portable applies to {' and '.join(PORTABLE_RENDERERS)}; "
                         f"{renderer} renders "
                         + ("the exact model through the schema" if renderer == "mitsuba"
                            else "without the project's files anyway"))
    notes = []
    if codes is None:
        codes, notes = authored_codes(path)
    codes = [float(c) for c in codes]
    if not codes:
        raise InputError("no frames to render")
    if not np.isfinite(codes).all():
        raise InputError(f"--time / --frames: time codes must be finite, got "
                         f"{next(c for c in codes if not np.isfinite(c))}")
    names = frame_names(codes)  # a repeated time code is refused before anything renders
    path = entry_layer(Path(path))
    out_dir = check_output_dir(out_dir, overwrite=overwrite, inputs=[path])
    config = ocio_config()
    display, view = display_view(config, display, view)
    with staging_dir(out_dir.parent, f".{out_dir.name}.staging-") as staging:
        report = _render_into(staging, path, codes, names, renderer, spp, resolution,
                              camera, layout, config, display, view, fps, progress, portable,
                              notes)
        # Overwriting: what the folder holds besides an earlier render's output comes
        # along, as hard links (the originals stay where they are until the swap).
        for name in sorted(_present(out_dir) - _previous_outputs(out_dir) - {"render.json"}
                           - _present(staging)) if overwrite else ():
            _link_tree(out_dir / name, staging / name)
        # The whole folder at once (an earlier render's frames go with it): a reader
        # never sees some frames of this render beside some of the last one.
        swap_in(staging, out_dir, overwrite=overwrite)
    return report


#: A frame whose 99th-percentile luminance is below this renders near black: ten stops
#: under what a unit illuminance gives an 18% grey (0.057).
NEAR_BLACK = 5.6e-5


def _near_black(rgba: np.ndarray, description, code: float) -> float | None:
    """The frame's 99th-percentile luminance when it is near black while what it shows
    reflects light (a STAF material's mean diffuse albedo at its time of at least 1%, or
    any other material): a light too dim for the scene, not a black surface; else None.
    A scene with nothing to draw is not one (its reader says so)."""
    from ..core.color import luminance

    if not description.meshes and not description.spheres:
        return None
    top = float(np.percentile(luminance(rgba[..., :3]), 99))
    if top >= NEAR_BLACK:
        return None
    staf = description.staf_materials()
    albedo = max((float(luminance(m.model.evaluate(m.staf_time(code))[..., :3]).mean())
                  for m in staf), default=0.0)
    if staf and len(staf) == len(description.materials) and albedo < 0.01:
        return None
    return top


def _dark_note(dark: list[tuple[int, float, float]], codes) -> list[str]:
    """One warning for the near-black frames ``(index, time code, luminance)``."""
    if not dark:
        return []
    advice = ("while their materials reflect light: check the lights' intensity, exposure "
              "and normalize")
    top = max(d[2] for d in dark)
    if len(dark) == 1:
        (index, code, _), = dark
        return [f"frame {index} (time code {code:g}) is near black (99th-percentile "
                f"luminance {top:.2g}) {advice.replace('their', 'its')}"]
    return [f"{len(dark)} of {len(codes)} frames are near black (time codes "
            f"{dark[0][1]:g} to {dark[-1][1]:g}; 99th-percentile luminance at most "
            f"{top:.2g}) {advice}"]


def _present(folder: Path) -> set[str]:
    return {p.name for p in folder.iterdir()} if folder.is_dir() else set()


def _link_tree(src: Path, dst: Path) -> None:
    """``src`` (a file, link or folder) at ``dst`` by hard links where the filesystem allows."""
    if src.is_symlink():
        os.symlink(os.readlink(src), dst)
    elif src.is_dir():
        shutil.copytree(src, dst, symlinks=True, copy_function=_link_or_copy)
    else:
        _link_or_copy(src, dst)


def _link_or_copy(src, dst) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def _render_into(staging: Path, path: Path, codes, names, renderer, spp, resolution, camera,
                 layout, config, display, view, fps, progress, portable, notes) -> dict:
    """Render every frame (at time codes ``codes``, files named ``names``), the contact
    sheet, animation and ``render.json`` into ``staging``; the report (``notes``:
    warnings found before, among its own)."""
    from ..core.color import display_image
    from ..core.exr import write_exr
    from ..core.manifest import check_used_versions
    from ..core.usd_stage import open_stage
    from .usd_scene import read_scene

    stage = open_stage(path)
    check_used_versions(stage)  # a damaged texture is refused, not drawn black
    stage_path = path
    source = {"input": str(path)}
    shot = not _is_asset(stage)
    if not shot:
        stage_path = staging / "lookdev.usda"
        from .lookdev import lookdev_stage

        lookdev_stage(path, stage_path, codes, layout=layout)
        stage = open_stage(stage_path)
        source.update(lookdev=stage_path.name, layout=layout)
    description = read_scene(stage, codes[0], camera=camera)
    if resolution is None:
        resolution = description.resolution or (
            DEFAULT_IMAGE_WIDTH, max(1, round(DEFAULT_IMAGE_WIDTH / description.camera.aspect)))
    width, height = resolution
    frames, pngs, labels, dark = [], [], [], []
    with _Renderer(renderer, description, resolution, spp, stage_path, portable) as \
            (draw, rebuild, info):
        for i, (code, name) in enumerate(zip(codes, names, strict=True)):
            start = time.perf_counter()
            if i and description.animated:
                description = read_scene(stage, code, camera=camera)
                rebuild(description)
            rgba = draw(code)
            seconds = time.perf_counter() - start
            if not np.isfinite(rgba).all():
                bad = np.argwhere(~np.isfinite(rgba).all(-1))[0]
                raise InputError(f"frame {i} (time code {code:g}): pixel (row {bad[0]}, "
                                 f"column {bad[1]}) is NaN or Inf")
            staf_times = {m.path: m.staf_time(code) for m in description.staf_materials()}
            if (top := _near_black(rgba, description, code)) is not None:
                dark.append((i, code, top))
            attrs = {"staf:timeCode": f"{code:g}", "staf:renderer": info["renderer"],
                     "staf:times": json.dumps(staf_times)}
            write_exr(staging / f"{name}.exr",
                      {c: rgba[..., k] for k, c in enumerate("RGBA"[:rgba.shape[-1]])},
                      attributes=attrs)
            image = display_image(rgba[..., :3], config=config, display=display, view=view)
            _write_png(staging / f"{name}.png", image,
                       {"Software": "staf render", "staf:timeCode": f"{code:g}",
                        "staf:display": display, "staf:view": view})
            pngs.append(image)
            labels.append(f"t {code:g}")
            frames.append({"file": f"{name}.exr", "png": f"{name}.png", "time_code": code,
                           "staf_time": staf_times, "seconds": round(seconds, 3)})
            if progress:
                progress(i + 1, len(codes))
        warnings = [*info["warnings"], *description.warnings, *notes, *_dark_note(dark, codes)]
        if renderer == "storm" and shot and len(description.meshes) + \
                len(description.spheres) > 1 and any(light.kind != "dome"
                                                     for light in description.lights):
            warnings.append("Storm (usdrecord's FrameRecorder) draws no shadows: what the "
                            "lights would not reach is lit anyway (Mitsuba and Cycles cast "
                            "them)")
    if len(pngs) > 1:
        _contact_sheet(pngs, labels, staging / "contact_sheet.png")
        _animation(pngs, staging / "animation.gif", fps)
    report = {**source, "renderer": info["renderer"], "camera": description.camera.path,
              "network": info["network"], "resolution": [width, height],
              "spp": spp if renderer in ("mitsuba", "cycles", "cycles-osl") else 1,
              "ocio": {"display": display, "view": view, "source": "lin_rec709"},
              "frames": frames, "animated_scene": description.animated,
              "warnings": sorted(set(warnings))}
    if info.get("imported"):
        report["imported"] = info["imported"]  # what Blender's importer made of the stage
    write_text_atomic(staging / "render.json", json.dumps(report, indent=1) + "\n")
    return report


def _previous_outputs(out_dir: Path) -> set[str]:
    """The files an earlier ``staf render`` into ``out_dir`` wrote (from its render.json)."""
    try:
        previous = json.loads((out_dir / "render.json").read_text())
    except (OSError, ValueError):
        return set()
    names = {"contact_sheet.png", "animation.gif", "lookdev.usda", "lookdev_sky.exr"}
    for frame in previous.get("frames", []):
        names.update(str(frame.get(k, "")) for k in ("file", "png"))
    return {n for n in names if n and "/" not in n and not n.startswith(".")}


class _Renderer:
    """The chosen renderer as ``(draw(code) -> rgba, rebuild(description), info)``;
    ``info``: the renderer's name, the network it draws and its warnings."""

    def __init__(self, name, description, resolution, spp, stage_path, portable=False):
        self.name, self.description, self.resolution, self.spp = \
            name, description, resolution, spp
        self.stage_path = stage_path
        self.portable = portable
        # Left by an error or an interrupt, a child renderer is killed, not waited for:
        # the stack hands its exit the exception.
        self._stack = contextlib.ExitStack()

    def __enter__(self):
        if self.name == "storm":
            return self._storm()
        if self.name in ("cycles", "cycles-osl"):
            return self._cycles()
        if self.name == "mitsuba":
            from .mitsuba_scene import MitsubaScene

            state = {"scene": MitsubaScene(self.description, self.resolution, self.spp)}
            info = {"renderer": f"mitsuba {state['scene'].mi.variant()}",
                    "network": "exact (the schema's maps and curves)",
                    "warnings": state["scene"].warnings}

            def rebuild(description):
                state["scene"] = MitsubaScene(description, self.resolution, self.spp)

            # One mi.render is one long call (5 s for 128 spp at 320 x 240): in a thread,
            # so that an interrupt does not wait for it (Dr.Jit releases the GIL).
            return (lambda code: interrupts.interruptible(state["scene"].render, code),
                    rebuild, info)
        from .glsl import SceneGlslRender, virtual_display

        try:
            self._stack.enter_context(virtual_display())
            tmp = tempfile.mkdtemp(prefix="staf-glsl-textures-")
            self._stack.callback(shutil.rmtree, tmp, ignore_errors=True)
            glsl = SceneGlslRender(self.description, self.resolution, texture_dir=tmp,
                                   portable=self.portable)
            self._stack.callback(glsl.close)
        except BaseException:
            self._stack.close()
            raise
        info = {"renderer": "materialx glsl" + (" (standard library only)"
                                                if self.portable else ""),
                "network": "portable" if self.portable else "library",
                "warnings": glsl.warnings}
        draw = glsl.render

        def rebuild(description):
            raise InputError("the GLSL renderer draws static scenes only (transforms or "
                             "points vary in time); use --renderer mitsuba")

        return draw, rebuild, info

    def _storm(self):
        from .storm import StormRenderer

        storm = self._stack.enter_context(StormRenderer(project_files=not self.portable))
        camera = self.description.camera
        for light in self.description.lights:
            if light.kind == "dome" and np.ptp(light.color) > 1e-6 * max(light.color):
                storm.warnings.append(
                    f"{light.path}: Storm lights MaterialX materials with the dome's "
                    "brightest colour channel only (its tint is lost; Mitsuba keeps it)")
        if self.portable and camera.projection == "orthographic":
            storm.warnings.append(
                f"{camera.path}: orthographic; Storm shades the portable network with the "
                "view vector from the camera's position, not along its axis (the library "
                "network corrects it): its specular lobe is off unless the camera is far")
        info = {"renderer": storm.name + (" without the project's files"
                                          if self.portable else ""),
                "network": "portable (the asset's default)" if self.portable else "library",
                "warnings": storm.warnings}

        def draw(code):
            return storm.render(self.stage_path, camera.path, self.resolution, code)

        return draw, (lambda description: None), info  # Storm reads the stage itself

    def _cycles(self):
        from .cycles import CyclesRenderer

        cycles = self._stack.enter_context(CyclesRenderer(self.name))
        state = {"description": self.description}
        info = {"renderer": cycles.name,
                "network": "portable, through OSL" if self.name == "cycles-osl" else
                "UsdPreviewSurface fallback (Blender's importer)",
                "warnings": cycles.warnings, "imported": cycles.imported}

        def draw(code):
            description = state["description"]
            rgba = cycles.render(self.stage_path, description, self.resolution, code, self.spp)
            info["imported"] = cycles.imported
            return rgba

        def rebuild(description):
            state["description"] = description

        return draw, rebuild, info

    def __exit__(self, *exc):
        self._stack.__exit__(*exc)
        return False
