"""``staf scatter``: a shot of many props weathering differently from one asset.

One ``UsdGeom.PointInstancer`` instances a card of the sample's aspect, bound to
the asset's material, on a grid; each instance draws its own rate and offset
(``primvars:staf_timeScale`` / ``staf_timeOffset``, one per instance: ``t' =
rate t + offset``) from the given ranges. A camera frames the grid, a
normalized sun lights it, and the material's ``inputs:staf:time`` runs from 0
at the first frame to 1 at the last, so the shot renders as it is
(``staf render SHOT.usda --frames 1:24``).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from ..core.errors import InputError
from ..core.folders import atomic_output_file
from .lookdev import _staf_material, board, define_mesh, look_at

#: Gap between neighbouring cards, as a share of a card's width.
GAP = 0.2
#: Towards the sun (from above right, in front): the light travels the other way.
SUN_DIRECTION = np.array([0.3, 0.4, 1.0]) / np.linalg.norm([0.3, 0.4, 1.0])


def parse_range(text: str, what: str) -> tuple[float, float]:
    """``"A:B"`` with finite ``A <= B``."""
    try:
        low, high = (float(v) for v in text.split(":"))
    except ValueError:
        raise InputError(f"--{what}-range {text!r}: expected A:B with numbers") from None
    if not (math.isfinite(low) and math.isfinite(high)) or high < low:
        raise InputError(f"--{what}-range {text!r}: needs finite A <= B")
    return low, high


def scatter(asset: str | os.PathLike, out: str | os.PathLike, *, count: int,
            rate_range=(1.0, 1.0), offset_range=(0.0, 0.0), seed: int = 0,
            frames: int = 24, overwrite: bool = False) -> dict:
    """Write the shot; what it holds (per-instance rates and offsets included).

    Parameters
    ----------
    asset
        A published asset: a version's entry layer or folder, or its latest pointer.
    count
        Instances (>= 1), on a grid about as wide as it is high.
    rate_range, offset_range
        Uniform ranges of each instance's timeScale (> 0) and timeOffset.
    frames
        Time codes 1..frames; the global time goes from 0 to 1 over them.

    Raises
    ------
    InputError
        A bad count, range or frame count, an asset without the STAF material, or an
        existing ``out`` (unless ``overwrite``); nothing is written.
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, Vt

    from ..core.shading.usd_material import entry_layer, read_asset

    if count < 1:
        raise InputError(f"--count must be at least 1, got {count}")
    if frames < 2:
        raise InputError(f"--frames must be at least 2, got {frames}")
    if rate_range[0] <= 0:
        raise InputError(f"--rate-range {rate_range[0]}:{rate_range[1]}: rates must be > 0 "
                         "(time runs forward on every prop)")
    layer = entry_layer(asset).resolve()
    model = read_asset(layer)  # an asset it can read, before anything is written
    rng = np.random.default_rng(seed)
    rates = rng.uniform(*rate_range, count)
    offsets = rng.uniform(*offset_range, count)
    rows, cols = model.shape
    half_height = rows / cols  # the card: x in [-1, 1], its height by the maps' aspect
    across = math.ceil(math.sqrt(count * half_height))  # a grid about as wide as high
    down = math.ceil(count / across)
    step = 2 * (1 + GAP)
    i = np.arange(count)
    xs = (i % across - (across - 1) / 2) * step
    ys = ((down - 1) / 2 - i // across) * step * half_height
    out = Path(out)
    with atomic_output_file(out, overwrite=overwrite) as tmp:
        stage = Usd.Stage.CreateNew(str(tmp))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        stage.SetStartTimeCode(1)
        stage.SetEndTimeCode(frames)
        root = UsdGeom.Xform.Define(stage, "/Shot")
        stage.SetDefaultPrim(root.GetPrim())
        source = stage.DefinePrim("/Shot/Asset")
        try:  # relative, so that the shot and the assets move together
            reference = os.path.relpath(layer, out.resolve().parent)
        except ValueError:  # another drive
            reference = str(layer)
        source.GetReferences().AddReference(reference)
        for prim in Usd.PrimRange(source):  # its own preview card stays out of the shot
            if prim.IsA(UsdGeom.Gprim):
                UsdGeom.Imageable(prim).MakeInvisible()
        material = _staf_material(stage, source)
        time = material.CreateInput("staf:time", Sdf.ValueTypeNames.Float)
        for frame in range(1, frames + 1):
            time.Set((frame - 1) / (frames - 1), Usd.TimeCode(frame))
        props = UsdGeom.PointInstancer.Define(stage, "/Shot/Props")
        stage.DefinePrim("/Shot/Props/Prototypes", "Scope")
        define_mesh(stage, "/Shot/Props/Prototypes/Card", board(half_height), material)
        props.CreatePrototypesRel().SetTargets(["/Shot/Props/Prototypes/Card"])
        props.CreateProtoIndicesAttr(Vt.IntArray.FromNumpy(np.zeros(count, np.int32)))
        props.CreatePositionsAttr(Vt.Vec3fArray.FromNumpy(
            np.stack([xs, ys, np.zeros(count)], 1).astype(np.float32)))
        api = UsdGeom.PrimvarsAPI(props)
        for name, values in (("staf_timeScale", rates), ("staf_timeOffset", offsets)):
            api.CreatePrimvar(name, Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex).Set(
                Vt.FloatArray.FromNumpy(values.astype(np.float32)))
        width = across * step
        height = down * step * half_height
        camera = UsdGeom.Camera.Define(stage, "/Shot/Camera")
        focal, aperture = 35.0, 36.0
        distance = 1.1 * max(width, height * aperture / (aperture * 9 / 16)) * focal / aperture
        camera.CreateFocalLengthAttr(focal)
        camera.CreateHorizontalApertureAttr(aperture)
        camera.CreateVerticalApertureAttr(aperture * 9 / 16)
        camera.CreateClippingRangeAttr(Gf.Vec2f(0.01 * distance, 10 * distance))
        camera.AddTranslateOp().Set(Gf.Vec3d(0, 0, distance))
        sun = UsdLux.DistantLight.Define(stage, "/Shot/Sun")
        sun.CreateIntensityAttr(1.0)
        sun.CreateNormalizeAttr(True)
        sun.AddTransformOp().Set(Gf.Matrix4d(*look_at((0, 0, 0), -SUN_DIRECTION)
                                             .ravel().tolist()))
        stage.GetRootLayer().Save()
    return {"shot": str(out), "asset": str(layer), "count": count, "frames": frames,
            "grid": [across, down], "seed": seed, "rates": rates.tolist(),
            "offsets": offsets.tolist()}


__all__ = ["parse_range", "scatter"]
