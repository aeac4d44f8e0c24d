"""``staf scatter``: a shot of many props weathering differently from one asset.

One ``UsdGeom.PointInstancer`` instances a card of the sample's aspect (or a
given prop, ``--on LAYER[:/PRIM]``), bound to the asset's material, on a grid;
each instance draws its own rate and offset (``primvars:staf_timeScale`` /
``staf_timeOffset``, one per instance: ``t' = rate t + offset``) from the given
ranges. A camera frames the grid, a normalized sun lights it, and the
material's ``inputs:staf:time`` runs from 0 at the first frame to 1 at the
last, so the shot renders as it is (``staf render SHOT.usda --frames 1:24``).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from ..core.errors import InputError
from ..core.folders import atomic_output_file
from .lookdev import (
    _staf_material,
    board,
    define_camera,
    define_mesh,
    look_at,
    referenced_asset,
    relative_reference,
)

#: Gap between neighbouring props, as a share of a prop's width (and height).
GAP = 0.2
#: The camera's image aspect (width / height); the grid is laid out to fill it.
IMAGE_ASPECT = 16 / 9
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


def parse_prototype(text: str) -> tuple[Path, str | None]:
    """``"LAYER"`` or ``"LAYER:/PRIM"``: the layer and the prim path (None: its default
    prim)."""
    layer, sep, prim = text.partition(":/")
    return Path(layer), ("/" + prim if sep else None)


def _prototype(stage, path: str, layer: Path, prim_path: str | None, material,
               out: Path):
    """Reference ``layer``'s prim (or default prim) at ``path`` as the instances'
    prototype, bound to ``material`` over any binding of its own; its box
    ``(min (3,), max (3,))`` in the prototype root's parent space.

    Raises
    ------
    InputError
        A layer that does not open, no such prim, or no mesh with ``st`` under it (the
        maps need texture coordinates).
    """
    from pxr import Sdf, Usd, UsdGeom, UsdShade

    from ..core.usd_stage import open_stage

    source = open_stage(layer)
    prim = source.GetPrimAtPath(prim_path) if prim_path else source.GetDefaultPrim()
    what = f"--on {layer}" + (f":{prim_path}" if prim_path else "")
    if not prim:
        raise InputError(f"{what}: no such prim" if prim_path else
                         f"{what}: the layer has no default prim (name one: LAYER:/PRIM)")
    if not any(p.IsA(UsdGeom.Mesh) and UsdGeom.PrimvarsAPI(p).GetPrimvar("st").HasValue()
               for p in Usd.PrimRange(prim)):
        raise InputError(f"{what}: no mesh with primvars:st under {prim.GetPath()} (the "
                         "material's maps need texture coordinates)")
    bounds = UsdGeom.BBoxCache(Usd.TimeCode.Default(),
                               [UsdGeom.Tokens.default_, UsdGeom.Tokens.render])
    box = bounds.ComputeLocalBound(prim).ComputeAlignedRange()
    if box.IsEmpty():
        raise InputError(f"{what}: {prim.GetPath()} has no extent")
    root = stage.DefinePrim(path)
    root.GetReferences().AddReference(relative_reference(layer.resolve(), out),
                                      Sdf.Path(prim_path) if prim_path else Sdf.Path())
    UsdShade.MaterialBindingAPI.Apply(root).Bind(
        material, UsdShade.Tokens.strongerThanDescendants)
    return np.array(box.GetMin(), np.float64), np.array(box.GetMax(), np.float64)


def scatter(asset: str | os.PathLike, out: str | os.PathLike, *, count: int,
            rate_range=(1.0, 1.0), offset_range=(0.0, 0.0), seed: int = 0,
            frames: int = 24, prototype: str | None = None,
            overwrite: bool = False) -> dict:
    """Write the shot; what it holds (per-instance rates and offsets included).

    Parameters
    ----------
    asset
        A published asset: a version's entry layer or folder, or its latest pointer.
    count
        Instances (>= 1), on a grid of about the image's aspect (16:9).
    rate_range, offset_range
        Uniform ranges of each instance's timeScale (> 0) and timeOffset.
    frames
        Time codes 1..frames; the global time goes from 0 to 1 over them.
    prototype
        ``"LAYER"`` or ``"LAYER:/PRIM"``: the prop to instance (its default prim or
        the named one, referenced, every mesh under it bound to the asset's material;
        its meshes need ``st``) instead of the card. Instances stand on a grid in x and
        y by its box, facing the camera down -z as it is modelled.

    Raises
    ------
    InputError
        A bad count, range or frame count, an asset without the STAF material, a
        prototype that does not open or has no mesh with ``st``, or an existing ``out``
        (unless ``overwrite``); nothing is written.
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
    out = Path(out)
    with atomic_output_file(out, overwrite=overwrite) as tmp:
        stage = Usd.Stage.CreateNew(str(tmp))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        stage.SetStartTimeCode(1)
        stage.SetEndTimeCode(frames)
        root = UsdGeom.Xform.Define(stage, "/Shot")
        stage.SetDefaultPrim(root.GetPrim())
        source = referenced_asset(stage, "/Shot/Asset", layer, out)
        material = _staf_material(stage, source)
        time = material.CreateInput("staf:time", Sdf.ValueTypeNames.Float)
        for frame in range(1, frames + 1):
            time.Set((frame - 1) / (frames - 1), Usd.TimeCode(frame))
        props = UsdGeom.PointInstancer.Define(stage, "/Shot/Props")
        stage.DefinePrim("/Shot/Props/Prototypes", "Scope")
        if prototype is None:
            # The card: x in [-1, 1], its height by the maps' aspect.
            half_height = rows / cols
            proto = "/Shot/Props/Prototypes/Card"
            define_mesh(stage, proto, board(half_height), material)
            low, high = np.array([-1.0, -half_height, 0.0]), np.array([1.0, half_height, 0.0])
        else:
            proto = "/Shot/Props/Prototypes/Prop"
            low, high = _prototype(stage, proto, *parse_prototype(prototype), material, out)
        size = np.maximum(high - low, 1e-6 * max(float(np.max(high - low)), 1e-30))
        step = size[:2] * (1 + GAP)
        across = math.ceil(math.sqrt(count * IMAGE_ASPECT * step[1] / step[0]))  # fills it
        down = math.ceil(count / across)
        i = np.arange(count)
        centre = (low + high) / 2
        positions = np.stack([(i % across - (across - 1) / 2) * step[0] - centre[0],
                              ((down - 1) / 2 - i // across) * step[1] - centre[1],
                              np.full(count, -high[2])], 1)  # fronts in the z = 0 plane
        props.CreatePrototypesRel().SetTargets([proto])
        props.CreateProtoIndicesAttr(Vt.IntArray.FromNumpy(np.zeros(count, np.int32)))
        props.CreatePositionsAttr(Vt.Vec3fArray.FromNumpy(positions.astype(np.float32)))
        api = UsdGeom.PrimvarsAPI(props)
        for name, values in (("staf_timeScale", rates), ("staf_timeOffset", offsets)):
            api.CreatePrimvar(name, Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex).Set(
                Vt.FloatArray.FromNumpy(values.astype(np.float32)))
        width, height = across * step[0], down * step[1]
        focal, aperture = 35.0, 36.0
        distance = 1.1 * max(width, height * IMAGE_ASPECT) * focal / aperture
        define_camera(stage, "/Shot/Camera", (0, 0, distance), (0, 0, 0), focal=focal,
                      aperture=(aperture, aperture / IMAGE_ASPECT),
                      clipping=(0.01 * distance, 10 * distance))
        sun = UsdLux.DistantLight.Define(stage, "/Shot/Sun")
        sun.CreateIntensityAttr(1.0)
        sun.CreateNormalizeAttr(True)
        sun.AddTransformOp().Set(Gf.Matrix4d(*look_at((0, 0, 0), -SUN_DIRECTION)
                                             .ravel().tolist()))
        stage.GetRootLayer().Save()
    return {"shot": str(out), "asset": str(layer), "count": count, "frames": frames,
            "prototype": prototype, "grid": [across, down], "seed": seed,
            "rates": rates.tolist(), "offsets": offsets.tolist()}


__all__ = ["parse_prototype", "parse_range", "scatter"]
