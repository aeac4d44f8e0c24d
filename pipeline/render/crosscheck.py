"""One look in every renderer: Storm, MaterialX GLSL and Cycles against Mitsuba on a sphere.

:func:`crosscheck` renders an asset's ``sphere`` lookdev layout (the sphere,
the camera and the key light: what every renderer draws alike) with Mitsuba
(the reference: the exact BSDF, path traced) and the others at the given times,
and reports per time and renderer the per-pixel relative difference to Mitsuba
over the sphere's lit interior: the mean ratio, the mean of ``|x / mitsuba -
1|``, its 95th percentile and the share of pixels more than 25% off.

The renderers (:data:`RENDERERS`): Storm and MaterialX GLSL with the library
network (the exact lobe), Storm with none of the project's files on its paths
and GLSL with the standard library only (the portable network, what another
studio's renderer draws), and Cycles through Blender's importer (the
UsdPreviewSurface fallback) and through its OSL (the portable network).

From Mitsuba's position/normal/uv AOVs it also evaluates, per pixel, the
exact BRDF at the pixel's mean surface point (what a renderer shading pixel
centres should give: Mitsuba against it is Monte Carlo noise and pixel
footprint) and the portable network's lobe
(:func:`pipeline.core.shading.ggx.portable_rho`: what the standard library's
closures can do, without any renderer's texture sampling).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..core.errors import InputError
from ..core.folders import atomic_output_dir, check_output_dir

LIT_FRACTION = 0.02  # pixels darker than this share of the brightest are left out
#: Each renderer of the comparison: ``staf render``'s renderer and its ``portable`` flag.
RENDERERS = {"mitsuba": ("mitsuba", False), "glsl": ("glsl", False),
             "storm": ("storm", False), "storm_portable": ("storm", True),
             "glsl_portable": ("glsl", True), "cycles": ("cycles", False),
             "cycles_osl": ("cycles-osl", False)}
#: What ``staf render --compare`` renders.
DEFAULT_RENDERERS = ("mitsuba", "glsl", "storm", "storm_portable")
#: A pixel this far off counts as off.
FAR_OFF = 0.25


def _read_rgba(path: Path) -> np.ndarray:
    from ..core.exr import read_exr_channels

    return read_exr_channels(path, tuple("RGBA")).astype(np.float64)


def _bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Sample a top-row-first ``(H, W, C)`` image at USD ``st`` (clamped at the edges)."""
    h, w = image.shape[:2]
    x = np.clip(uv[..., 0] * w - 0.5, 0, w - 1)
    y = np.clip((1.0 - uv[..., 1]) * h - 0.5, 0, h - 1)
    x0, y0 = np.minimum(np.floor(x).astype(int), w - 2 if w > 1 else 0), \
        np.minimum(np.floor(y).astype(int), h - 2 if h > 1 else 0)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    top = image[y0, x0] * (1 - fx) + image[y0, x1] * fx
    bottom = image[y1, x0] * (1 - fx) + image[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def predicted(description, resolution, t):
    """Per pixel: exact and portable-lobe radiance from Mitsuba's AOVs, ``(H, W, 3)`` each
    (:func:`per_pixel`'s ``exact`` and ``portable_lobe``)."""
    images = per_pixel(description, resolution, t)
    return images["exact"], images["portable_lobe"]


def per_pixel(description, resolution, t, *, floor_lobes: dict | None = None) -> dict:
    """What a renderer shading each pixel's centre should give, from Mitsuba's AOVs, under
    the distant lights: ``{"exact", "portable_lobe"}`` radiance ``(H, W, 3)`` (the paper's
    BRDF, :func:`pipeline.core.shading.ggx.portable_rho`), with ``floor_lobes`` (a cache
    for :func:`pipeline.core.shading.ggx.floor_rho`) also ``"floor"``; ``"st"`` ``(H, W,
    2)`` and ``"covered"`` (pixels wholly on a surface: a box-filtered silhouette pixel's
    normal is shorter than 1, its ``st`` a blend).

    The factor maps are interpolated bilinearly at each pixel's mean ``st`` and the
    model evaluated there, as the renderers do. The floor is a lobe per (sigma, Ks / Kd):
    at each pixel's closest texel, not at the blends between texels.
    """
    from ..core.brdf import rho_normalized
    from ..core.shading.ggx import floor_rho, portable_rho
    from .mitsuba_scene import MitsubaScene

    aov = MitsubaScene(description, resolution, 64, integrator={
        "type": "aov", "aovs": "p:position,n:sh_normal,st:uv"})
    # Box-filtered AOVs average each pixel; GL renderers shade the pixel centre.
    out = aov.render(t)
    p, n, st = out[..., 0:3], out[..., 3:6], out[..., 6:8]
    covered = np.linalg.norm(n, axis=-1) > 0.999
    n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    eye = description.camera.to_world[:3, 3]
    wo = eye - p
    wo /= np.maximum(np.linalg.norm(wo, axis=-1, keepdims=True), 1e-12)
    material = description.staf_materials()[0]
    model = material.model
    time = material.staf_time(t)
    factors = {f: _bilinear(getattr(model, f).astype(np.float64), st) for f in "ADRO"}
    tp = factors["R"] * time - factors["O"]
    params = np.stack([factors["A"][..., k] * model.phi_values(k, tp[..., k])
                       + factors["D"][..., k] for k in range(tp.shape[-1])], -1)
    images = {"exact": np.zeros(p.shape), "portable_lobe": np.zeros(p.shape)}
    if floor_lobes is not None:
        images["floor"] = np.zeros(p.shape)
        rows, cols = model.shape
        texel = model.evaluate(time).astype(np.float64)[
            np.clip(((1 - st[..., 1]) * rows).astype(int), 0, rows - 1),
            np.clip((st[..., 0] * cols).astype(int), 0, cols - 1)]
    for light in description.lights:
        if light.kind != "distant":
            continue
        wi = -(light.to_world[:3, :3] @ np.array([0.0, 0.0, -1.0]))
        wi = np.broadcast_to(wi / np.linalg.norm(wi), p.shape)
        irradiance = np.clip(np.sum(wi * n, -1), 0, None)[..., None] * light.color / np.pi
        args = (params[..., :3], params[..., 3], params[..., 4], wi, wo, n)
        images["exact"] += rho_normalized(*args) * irradiance
        images["portable_lobe"] += portable_rho(*args) * irradiance
        if floor_lobes is not None:
            images["floor"] += floor_rho(texel[..., :3], texel[..., 3], texel[..., 4], wi,
                                         wo, n, lobes=floor_lobes) * irradiance
    return {**images, "st": st, "covered": covered}


def _interior(coverage: np.ndarray) -> np.ndarray:
    """Fully covered pixels whose four neighbours are too (no silhouette edge)."""
    covered = coverage > 0.999
    interior = covered.copy()
    for axis in (0, 1):
        for shift in (1, -1):
            interior &= np.roll(covered, shift, axis)
    return interior


def compare(image: np.ndarray, reference: np.ndarray, mask: np.ndarray) -> dict:
    """Per-pixel relative difference of ``image`` to ``reference`` (RGB) where ``mask``:
    ``{"mean_ratio", "mean", "p95", "over_25"}`` over the channels of the masked pixels
    (``over_25``: the share of pixels with a channel more than :data:`FAR_OFF` off)."""
    m = mask[..., None] & (reference > 0)
    m = np.broadcast_to(m, reference.shape)
    ratio = image[m] / reference[m]
    rel = np.abs(ratio - 1.0)
    far = (np.abs(image / np.where(reference > 0, reference, 1.0) - 1.0) > FAR_OFF) & m
    pixels = max(int(mask.sum()), 1)
    return {"mean_ratio": float(ratio.mean()), "mean": float(rel.mean()),
            "p95": float(np.percentile(rel, 95)),
            "over_25": float(far.any(-1).sum() / pixels)}


def crosscheck(asset_layer: str | os.PathLike, out_dir: str | os.PathLike, times, *,
               resolution=(256, 256), spp: int = 64, renderers=DEFAULT_RENDERERS,
               overwrite: bool = False) -> dict:
    """Render with each renderer (keys of :data:`RENDERERS`), compare with Mitsuba; writes
    ``crosscheck.json`` and the renders (a folder each) into ``out_dir``, whole
    (:func:`pipeline.core.folders.atomic_output_dir`: a non-empty one only with
    ``overwrite``).

    Returns
    -------
    The report: per time the pixels compared and, per renderer (and for the
    per-pixel exact and portable-lobe predictions), ``mean_ratio``, ``mean``,
    ``p95`` and ``over_25`` of the relative difference to Mitsuba; the renderers'
    names, networks and seconds per frame.
    """
    if "mitsuba" not in renderers:
        raise InputError("crosscheck: Mitsuba is the reference; it must be among the renderers")
    unknown = [r for r in renderers if r not in RENDERERS]
    if unknown:
        raise InputError(f"crosscheck: unknown renderer {unknown[0]!r}; expected some of "
                         f"{', '.join(RENDERERS)}")
    times = [float(t) for t in times]
    with atomic_output_dir(check_output_dir(out_dir, overwrite=overwrite,
                                            inputs=[asset_layer]),
                           overwrite=overwrite) as staging:
        report = _crosscheck_into(staging, asset_layer, times, resolution, spp, renderers)
    return report


def _crosscheck_into(out_dir: Path, asset_layer, times, resolution, spp, renderers) -> dict:
    from ..core.usd_stage import open_stage
    from .shot import render
    from .usd_scene import read_scene

    reports = {name: render(asset_layer, out_dir / name, times, renderer=RENDERERS[name][0],
                            portable=RENDERERS[name][1], spp=spp, resolution=resolution,
                            layout="sphere") for name in renderers}
    stage = open_stage(out_dir / "mitsuba" / "lookdev.usda")
    description = read_scene(stage, times[0])
    rows = []
    for i, t in enumerate(times):
        images = {name: _read_rgba(out_dir / name / reports[name]["frames"][i]["file"])
                  for name in renderers}
        m = images["mitsuba"]
        exact, mapped = predicted(description, resolution, t)
        lum = m[..., :3].mean(-1)
        interior = _interior(m[..., 3])
        lit = interior & (lum > LIT_FRACTION * lum[interior].max())
        if lit.sum() < 10:
            raise InputError(f"t={t:g}: fewer than 10 lit sphere pixels to compare")
        reference = m[..., :3]
        row = {"time": t, "pixels": int(lit.sum()),
               "exact": compare(exact, reference, lit),
               "portable_lobe": compare(mapped, reference, lit)}
        for name in renderers:
            if name != "mitsuba":
                row[name] = compare(images[name][..., :3], reference, lit)
        rows.append(row)
    report = {"asset": str(asset_layer), "resolution": list(resolution), "spp": spp,
              "reference": reports["mitsuba"]["renderer"],
              "renderers": {name: {"renderer": r["renderer"], "network": r["network"],
                                   "seconds_per_frame": float(np.median(
                                       [f["seconds"] for f in r["frames"]]))}
                            for name, r in reports.items()},
              "lit_fraction": LIT_FRACTION, "times": rows}
    (out_dir / "crosscheck.json").write_text(json.dumps(report, indent=1) + "\n")
    return report
