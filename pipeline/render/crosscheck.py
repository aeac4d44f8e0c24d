"""Mitsuba (exact lobe) against MaterialX GLSL (GGX-mapped lobe) on the lookdev sphere.

:func:`crosscheck` renders an asset's ``sphere`` lookdev layout with both
renderers at the given times and reports, per time, their per-pixel relative
difference over the sphere's lit interior, and how much of it the sigma -> GGX
mapping explains: from Mitsuba's position/normal/uv AOVs it evaluates, per
pixel, the exact BRDF and the mapped one (:func:`pipeline.core.shading.ggx.mapped_rho`)
and compares their ratio with the renderers' ratio. What is left (the
residual) is everything else: texture filtering, pixel footprint, MaterialX's
GGX energy compensation, Monte Carlo noise.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..core.errors import InputError
from ..core.folders import write_text_atomic

LIT_FRACTION = 0.02  # pixels darker than this share of the brightest are left out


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


def _predicted(description, resolution, t):
    """Per pixel: exact and GGX-mapped radiance from Mitsuba's AOVs."""
    from ..core.brdf import rho_normalized
    from ..core.shading.ggx import mapped_rho
    from .mitsuba_scene import MitsubaScene

    aov = MitsubaScene(description, resolution, 64, integrator={
        "type": "aov", "aovs": "p:position,n:sh_normal,st:uv"})
    # Box-filtered AOVs average each pixel; GLSL shades the pixel centre.
    out = aov.render(t)
    p, n, st = out[..., 0:3], out[..., 3:6], out[..., 6:8]
    n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    eye = description.camera.to_world[:3, 3]
    wo = eye - p
    wo /= np.maximum(np.linalg.norm(wo, axis=-1, keepdims=True), 1e-12)
    material = description.staf_materials()[0]
    params = _bilinear(material.model.evaluate(material.staf_time(t)), st)
    exact = np.zeros(p.shape)
    mapped = np.zeros(p.shape)
    for light in description.lights:
        if light.kind != "distant":
            continue
        wi = -(light.to_world[:3, :3] @ np.array([0.0, 0.0, -1.0]))
        wi = np.broadcast_to(wi / np.linalg.norm(wi), p.shape)
        cos_i = np.clip(np.sum(wi * n, -1), 0, None)[..., None]
        args = (params[..., :3], params[..., 3], params[..., 4], wi, wo, n)
        exact += rho_normalized(*args) / np.pi * cos_i * light.color
        mapped += mapped_rho(*args) / np.pi * cos_i * light.color
    return exact, mapped


def crosscheck(asset_layer: str | os.PathLike, out_dir: str | os.PathLike, times, *,
               resolution=(256, 256), spp: int = 64) -> dict:
    """Render both ways, compare, attribute; writes ``crosscheck.json`` and difference EXRs.

    Returns the report: per time the mean and 95th-percentile relative
    difference ``|mitsuba - glsl| / glsl`` over the lit sphere interior, the
    same for the mapping's prediction ``|exact - mapped| / mapped``, and the
    residual mean ``|ratio_measured - ratio_predicted|``.
    """
    from ..core.exr import write_exr
    from .shot import render
    from .usd_scene import open_stage, read_scene

    out_dir = Path(out_dir)
    times = [float(t) for t in times]
    reports = {}
    for name in ("mitsuba", "glsl"):
        reports[name] = render(asset_layer, out_dir / name, times, renderer=name, spp=spp,
                               resolution=resolution, layout="sphere")
    stage = open_stage(out_dir / "mitsuba" / "lookdev.usda")
    description = read_scene(stage, times[0])
    rows = []
    for i, t in enumerate(times):
        m = _read_rgba(out_dir / "mitsuba" / f"frame_{i:04d}.exr")
        g = _read_rgba(out_dir / "glsl" / f"frame_{i:04d}.exr")
        exact, mapped = _predicted(description, resolution, t)
        # The sphere's interior: fully covered pixels whose neighbours are too (no edge).
        covered = m[..., 3] > 0.999
        interior = covered.copy()
        for axis in (0, 1):
            for shift in (1, -1):
                interior &= np.roll(covered, shift, axis)
        lum_g = g[..., :3].mean(-1)
        lit = interior & (lum_g > LIT_FRACTION * lum_g[interior].max())
        if lit.sum() < 10:
            raise InputError(f"t={t:g}: fewer than 10 lit sphere pixels to compare")
        with np.errstate(divide="ignore", invalid="ignore"):
            measured = (m[..., :3] - g[..., :3]) / g[..., :3]
            predicted = (exact - mapped) / mapped
        mask = lit[..., None] & (g[..., :3] > 0) & (mapped > 0)
        meas, pred = np.abs(measured[mask]), np.abs(predicted[mask])
        residual = np.abs(measured[mask] - predicted[mask])
        write_exr(out_dir / f"difference_{i:04d}.exr",
                  {"measured": np.where(lit, measured.mean(-1), 0.0).astype(np.float32),
                   "predicted": np.where(lit, predicted.mean(-1), 0.0).astype(np.float32)},
                  attributes={"staf:time": f"{t:g}"})
        rows.append({"time": t, "pixels": int(lit.sum()),
                     "mean_relative_difference": float(meas.mean()),
                     "p95_relative_difference": float(np.percentile(meas, 95)),
                     "mapping_predicted_mean": float(pred.mean()),
                     "residual_mean": float(residual.mean()),
                     "relative_l1": float(np.abs(m[..., :3] - g[..., :3])[lit].sum() /
                                          g[..., :3][lit].sum())})
    report = {"asset": str(asset_layer), "resolution": list(resolution), "spp": spp,
              "renderers": [reports["mitsuba"]["renderer"], reports["glsl"]["renderer"]],
              "lit_fraction": LIT_FRACTION, "times": rows}
    write_text_atomic(out_dir / "crosscheck.json", json.dumps(report, indent=1) + "\n")
    return report
