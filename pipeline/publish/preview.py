"""The UsdPreviewSurface fallback's textures: the model baked at a few keyframes.

Consumers that read only UsdPreviewSurface (Blender's USD importer, QuickLook and
RealityKit, game engines, DCC viewports) cannot evaluate the model. The publish bakes
it at :data:`KEYFRAMES` global times into small 8-bit PNGs (at most :data:`SIZE`
texels on a side): the diffuse colour (sRGB, through OpenColorIO), and roughness
and specular mapped from sigma and Ks by
:func:`pipeline.core.shading.ggx.preview_parameters` (raw data). The material's
UsdUVTexture file paths are time-sampled at the keyframes (time code = global time;
a consumer that follows time-sampled asset paths animates) with the
:data:`PREVIEW_TIME` maps as their default (what a consumer that reads one value
shows: Blender's importer reads the default).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.errors import StafError
from ..core.params import PARAMETER_GROUPS
from ..core.staf import StafModel

#: Global times of the baked keyframes (the capture's first frame, its last, between).
KEYFRAMES = (0.0, 0.25, 0.5, 0.75, 1.0)
#: The global time of the maps a consumer that reads no time samples shows.
PREVIEW_TIME = 0.5
#: The largest side of a preview texture, in texels.
SIZE = 256
MAPS = ("diffuse", "roughness", "specular")


def _resized(planes: np.ndarray, size: int) -> np.ndarray:
    """``(H, W, C)`` float planes scaled (OpenImageIO's filtered resize) so that the
    longer side is at most ``size``."""
    from ..core.interrupts import native

    oiio = native("OpenImageIO")
    h, w = planes.shape[:2]
    scale = size / max(h, w)
    if scale >= 1:
        return planes
    width, height = max(1, round(w * scale)), max(1, round(h * scale))
    source = oiio.ImageBuf(np.ascontiguousarray(planes.astype(np.float32)))
    out = oiio.ImageBufAlgo.resize(source, roi=oiio.ROI(0, width, 0, height, 0, 1, 0,
                                                        planes.shape[2]))
    if out.has_error:
        raise StafError(f"preview: OpenImageIO could not resize the maps ({out.geterror()})")
    return np.asarray(out.get_pixels(oiio.FLOAT), np.float64).reshape(height, width, -1)


def _write_png(path: Path, pixels: np.ndarray) -> None:
    """An 8-bit PNG of ``(H, W, C)`` values in [0, 1]."""
    from ..core.folders import write_failure_reason
    from ..core.interrupts import native
    from ..core.stderr import captured_stderr

    oiio = native("OpenImageIO")
    data = np.ascontiguousarray(np.round(np.clip(pixels, 0, 1) * 255).astype(np.uint8))
    spec = oiio.ImageSpec(data.shape[1], data.shape[0], data.shape[2], "uint8")
    spec.attribute("DateTime", "")  # no write time: the same maps, the same bytes
    out = oiio.ImageOutput.create(str(path))
    ok = False
    # Closed here, whatever happens: a write cut short (Ctrl-C) left the file to the
    # output's destructor, and libpng said "No IDATs written into file" on stderr then.
    with captured_stderr() as printed:
        try:
            ok = out is not None and out.open(str(path), spec) and out.write_image(data)
        finally:
            if out is not None:
                ok = out.close() and ok
    if not ok:
        raise StafError(f"{path}: OpenImageIO could not write the preview "
                        f"({write_failure_reason(path) or oiio.geterror() or '; '.join(printed)})")


def preview_maps(model: StafModel, t: float, size: int = SIZE) -> dict[str, np.ndarray]:
    """The UsdPreviewSurface maps of ``model`` at global time ``t``: ``"diffuse"`` (linear
    Rec.709 RGB), ``"roughness"`` and ``"specular"`` (``(h, w, 1)``), each at most
    ``size`` texels on a side."""
    from ..core.shading.ggx import preview_parameters

    p = _resized(model.evaluate(t), size)
    kd = np.clip(p[..., list(PARAMETER_GROUPS["Kd"])], 0.0, None)
    roughness, specular = preview_parameters(kd, p[..., 3], p[..., 4])
    return {"diffuse": kd, "roughness": roughness[..., None], "specular": specular[..., None]}


def bake(model: StafModel, folder: Path, *, keyframes=KEYFRAMES, size: int = SIZE,
         relative_to: Path | None = None) -> dict:
    """Write the preview PNGs of ``model`` into ``folder``; the textures spec
    :func:`pipeline.core.shading.usd_material.define_material` takes as ``"preview"``.

    Returns
    -------
    ``{"time": PREVIEW_TIME, "keyframes": [[t, {map: path}], ...], "bytes": n,
    "size": [w, h], "clipped": {map: texels}}``: paths relative to ``relative_to``
    (anchored, ``./...``) when given.
    """
    from ..core.color import RENDER_SPACE, ocio_config

    times = sorted({float(t) for t in keyframes} | {PREVIEW_TIME})  # checked by collect()
    folder.mkdir(parents=True, exist_ok=True)
    encode = ocio_config().getProcessor(RENDER_SPACE, "srgb_tx").getDefaultCPUProcessor()
    keys, total, clipped, shape = [], 0, dict.fromkeys(MAPS, 0), None
    for t in times:
        maps = preview_maps(model, t, size)
        shape = maps["diffuse"].shape[:2]
        diffuse = np.ascontiguousarray(maps["diffuse"].astype(np.float32))
        clipped["diffuse"] += int((diffuse > 1).any(-1).sum())
        encode.applyRGB(diffuse)
        clipped["specular"] += int((maps["specular"] >= 1).sum())
        files = {}
        for name, pixels in (("diffuse", diffuse), ("roughness", maps["roughness"]),
                             ("specular", np.repeat(maps["specular"], 3, -1))):
            path = folder / f"preview_{name}_t{t:.2f}.png"
            _write_png(path, pixels)
            total += path.stat().st_size
            files[name] = f"./{path.relative_to(relative_to)}" if relative_to else str(path)
        keys.append([t, files])
    return {"time": PREVIEW_TIME, "keyframes": keys, "bytes": total,
            "size": [int(shape[1]), int(shape[0])], "clipped": clipped}


__all__ = ["KEYFRAMES", "PREVIEW_TIME", "SIZE", "bake", "preview_maps"]
