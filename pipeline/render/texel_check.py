"""Do an asset's factor maps filter? A board render against its texels' own radiances.

A renderer interpolates the factor maps A, D, R, O between texel centres and
evaluates ``A phi(R t - O) + D`` there. Where neighbouring texels hold
different branches of the solution (a sign flip of A, an offset on the other
side of a bump of phi), the interpolated factors give a value neither texel
has: blotches. :func:`check_filtering` renders the asset's material on a
board filling an orthographic view at ``k`` pixels per texel under a sun and
counts the pixels whose radiance falls outside the range of the radiances of
the four texels around them (beyond a tolerance), and negative or black
pixels, at each time.

The texels' own radiances are the model at the texel centres through the
paper's BRDF with the shot's geometry (:func:`texel_radiance`); the render
is Mitsuba's (the exact BSDF, bilinear factor maps).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..core.params import clamp_parameters

INCIDENCE_DEG = 30.0
CAMERA_DISTANCE = 80.0


def board_shot(asset_layer: str | os.PathLike, path: str | os.PathLike, shape, times, *,
               incidence_deg: float = INCIDENCE_DEG) -> Path:
    """Write a shot: the asset's material on a board of the maps' aspect filling an
    orthographic view from +z, a normalized sun at ``incidence_deg`` in the xz-plane,
    ``inputs:staf:time`` = time code at each of ``times``."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

    from ..core.shading.schema import API_NAME, register
    from .lookdev import board, define_mesh, look_at

    register()
    rows, cols = shape
    path = Path(path)
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    asset = stage.DefinePrim("/Check/Asset")
    asset.GetReferences().AddReference(str(Path(asset_layer).resolve()))
    prim = next(p for p in Usd.PrimRange(asset) if p.HasAPI(API_NAME))
    material = UsdShade.Material(prim)
    time_input = material.CreateInput("staf:time", Sdf.ValueTypeNames.Float)
    for t in times:
        time_input.Set(float(t), Usd.TimeCode(float(t)))
    h = rows / cols
    define_mesh(stage, "/Check/Board", board(h), material)
    camera = UsdGeom.Camera.Define(stage, "/Check/Camera")
    camera.CreateProjectionAttr(UsdGeom.Tokens.orthographic)
    camera.CreateHorizontalApertureAttr(20.0)
    camera.CreateVerticalApertureAttr(20.0 * h)
    camera.CreateClippingRangeAttr(Gf.Vec2f(1.0, 2 * CAMERA_DISTANCE))
    camera.AddTranslateOp().Set(Gf.Vec3d(0, 0, CAMERA_DISTANCE))
    sun = UsdLux.DistantLight.Define(stage, "/Check/Sun")
    sun.CreateIntensityAttr(1.0)
    sun.CreateNormalizeAttr(True)
    sun.AddTransformOp().Set(Gf.Matrix4d(*look_at((0, 0, 0), -_light(incidence_deg))
                                         .ravel().tolist()))
    stage.GetRootLayer().Save()
    return path


def _light(incidence_deg: float) -> np.ndarray:
    ti = np.radians(incidence_deg)
    return np.array([np.sin(ti), 0.0, np.cos(ti)])


def _sun_radiance(params: np.ndarray, incidence_deg: float) -> np.ndarray:
    """``(..., 3)`` radiance of ``(..., 5)`` parameters seen head-on under a unit-illuminance
    sun at ``incidence_deg``."""
    from ..core.brdf import rho_normalized

    wi = np.broadcast_to(_light(incidence_deg), (*params.shape[:-1], 3))
    wo = np.broadcast_to([0.0, 0.0, 1.0], wi.shape)
    return rho_normalized(params[..., :3], params[..., 3], params[..., 4], wi, wo) / np.pi * \
        wi[..., 2:3]


def texel_radiance(model, t: float, incidence_deg: float = INCIDENCE_DEG) -> np.ndarray:
    """``(H, W, 3)`` radiance of every texel with its own parameters at time ``t``, seen
    head-on under a unit-illuminance sun at ``incidence_deg``."""
    return _sun_radiance(model.evaluate(t), incidence_deg)


def interpolated_parameters(model, t: float, k: int) -> np.ndarray:
    """``(k H, k W, 5)`` parameters at every pixel centre of a ``k`` pixels-per-texel view
    of the maps: the factor maps interpolated bilinearly (clamped at the edges), the model
    evaluated there, not clamped (what the maps define between texel centres)."""
    rows, cols = model.shape
    y = np.clip((np.arange(rows * k) + 0.5) / k - 0.5, 0, rows - 1)
    x = np.clip((np.arange(cols * k) + 0.5) / k - 0.5, 0, cols - 1)
    y0 = np.minimum(np.floor(y).astype(int), max(rows - 2, 0))
    x0 = np.minimum(np.floor(x).astype(int), max(cols - 2, 0))
    y1, x1 = np.minimum(y0 + 1, rows - 1), np.minimum(x0 + 1, cols - 1)
    fy, fx = (y - y0)[:, None, None], (x - x0)[None, :, None]

    def bilinear(m):
        m = m.astype(np.float64)
        return ((m[y0][:, x0] * (1 - fx) + m[y0][:, x1] * fx) * (1 - fy)
                + (m[y1][:, x0] * (1 - fx) + m[y1][:, x1] * fx) * fy)

    A, D, R, O = (bilinear(getattr(model, f)) for f in "ADRO")
    tp = R * t - O
    return np.stack([A[..., c] * model.phi_values(c, tp[..., c]) + D[..., c]
                     for c in range(tp.shape[-1])], -1)


def interpolated_radiance(model, t: float, k: int,
                          incidence_deg: float = INCIDENCE_DEG) -> np.ndarray:
    """``(k H, k W, 3)``: what a renderer shows of the board at ``k`` pixels per texel, in
    numpy: :func:`interpolated_parameters` made valid (Kd, Ks >= 0, sigma > 0) through the
    BRDF under the sun (for checks that need no renderer; :func:`check_filtering` renders
    with Mitsuba)."""
    p = interpolated_parameters(model, t, k)
    return _sun_radiance(clamp_parameters(p)[0], incidence_deg)


def outside_texel_range(image: np.ndarray, texels: np.ndarray, k: int,
                        tolerance: float = 0.03) -> dict:
    """How many pixels of a ``k`` pixels-per-texel view fall outside their texels' range.

    Parameters
    ----------
    image
        ``(k H, k W, 3)`` linear radiance, top row first.
    texels
        ``(H, W, 3)`` radiance of each texel (:func:`texel_radiance`).
    tolerance
        Relative margin: a pixel is outside when a channel exceeds the largest of
        the four texels around it by more than ``tolerance`` of that value, or
        falls below the smallest by more.

    Returns
    -------
    ``{"outside": share of pixels, "negative": pixels with a channel < 0,
    "black": pixels with every channel <= 1e-6, "pixels": count}``.
    """
    rows, cols = texels.shape[:2]
    y = np.clip((np.arange(rows * k) + 0.5) / k - 0.5, 0, rows - 1)
    x = np.clip((np.arange(cols * k) + 0.5) / k - 0.5, 0, cols - 1)
    y0 = np.minimum(np.floor(y).astype(int), max(rows - 2, 0))
    x0 = np.minimum(np.floor(x).astype(int), max(cols - 2, 0))
    y1, x1 = np.minimum(y0 + 1, rows - 1), np.minimum(x0 + 1, cols - 1)
    corners = np.stack([texels[y0][:, x0], texels[y0][:, x1], texels[y1][:, x0],
                        texels[y1][:, x1]])
    lo, hi = corners.min(0), corners.max(0)
    margin_lo = tolerance * np.abs(lo) + 1e-6
    margin_hi = tolerance * np.abs(hi) + 1e-6
    outside = ((image < lo - margin_lo) | (image > hi + margin_hi)).any(-1)
    return {"outside": float(outside.mean()), "negative": int((image < 0).any(-1).sum()),
            "black": int((image <= 1e-6).all(-1).sum()), "pixels": int(outside.size)}


def check_filtering(asset_layer: str | os.PathLike, out_dir: str | os.PathLike, times, *,
                    pixels_per_texel: int = 4, spp: int = 4,
                    incidence_deg: float = INCIDENCE_DEG) -> list[dict]:
    """Render the asset's material on the board with Mitsuba at ``times`` and count, per
    time, the pixels outside their texels' range (:func:`outside_texel_range`)."""
    from ..core.exr import read_exr_channels
    from ..core.shading.usd_material import read_asset
    from .shot import render

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    model = read_asset(asset_layer)
    rows, cols = model.shape
    times = [float(t) for t in times]
    shot = board_shot(asset_layer, out_dir / "board.usda", (rows, cols), times,
                      incidence_deg=incidence_deg)
    k = int(pixels_per_texel)
    report = render(shot, out_dir / "frames", times, renderer="mitsuba", spp=spp,
                    resolution=(k * cols, k * rows), overwrite=True)
    rows_out = []
    for t, frame in zip(times, report["frames"], strict=True):
        image = read_exr_channels(out_dir / "frames" / frame["file"], tuple("RGB"))
        stats = outside_texel_range(image.astype(np.float64),
                                    texel_radiance(model, t, incidence_deg), k)
        rows_out.append({"time": t, **stats})
    return rows_out
