"""Leaving out what a shot does not need (``staf publish --for-scene``).

A shot drives a published material through a range of global times (the
time samples of its ``inputs:staf:time`` over the shot's frames). Each
texel's effective time ``R t - O`` then stays within a sub-range of every
curve's domain J; :func:`trim_model` keeps only the curve samples that range
touches (snapped outward to whole samples, so the kept curve interpolates
exactly as the full one there), folds parameters whose kept curve is
constant into plain maps (``A = 0``, ``D`` = the value), and optionally
brings the maps down to the resolution the shot needs, each coarse texel
fitted to what its fine texels average to over the shot's times
(:func:`pipeline.core.downsample.fit_downsampled`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..core.errors import InputError
from ..core.params import PARAMETER_GROUPS as GROUPS
from ..core.params import PARAMETER_NAMES
from ..core.phi import PhiCurve
from ..core.staf import StafModel

TIME_INPUT = "inputs:staf:time"


def scene_times(scene: str | os.PathLike, asset_dir: str | os.PathLike | None = None
                ) -> np.ndarray:
    """Global times a shot drives its STAF materials through, as its geometry sees them.

    ``asset_dir``: only the materials of this asset (``ROOT/NAME``: a prim composed
    from a layer of any of its versions or packages); a shot that uses none of them is
    refused. Default: every STAF material of the shot.

    Reads every ``inputs:staf:time`` in the scene (composed or only authored
    as an ``over``) at each integer frame from the stage's start to end
    time code (or at its time samples when no range is authored), and moves
    them by every time-primvar pair the scene authors (``t' = staf_timeScale t
    + staf_timeOffset``: per prim, per instance of a PointInstancer, per
    vertex), so that nothing an instance reaches is trimmed away. The plain
    times stay in unless every prim authors the primvars.

    Raises
    ------
    InputError
        When the scene does not open or drives no STAF material's time.
    """
    from ..core.usd_stage import open_stage

    scene = Path(scene)
    if not scene.is_file():
        raise InputError(f"{scene}: no such scene")
    stage = open_stage(scene, load_all=False)
    prims = [p for p in stage.Traverse() if p.HasAttribute(TIME_INPUT)]
    if asset_dir is not None:
        asset_dir = Path(asset_dir).resolve()
        prims = [p for p in prims if _composed_from(p, asset_dir)]
        if not prims:
            raise InputError(f"{scene}: does not use the asset {asset_dir.name} (no material "
                             f"of {asset_dir} in the shot); trim it for a shot that "
                             "references it")
    attrs = [a for a in (p.GetAttribute(TIME_INPUT) for p in prims) if a.HasAuthoredValue()]
    if not attrs:
        raise InputError(f"{scene}: drives no {TIME_INPUT} (no STAF material is animated)")
    values = np.array([[a.Get(float(f)) for f in _frames(stage, attrs)] for a in attrs],
                      np.float64).reshape(-1)
    scales, offsets = _time_primvar_pairs(stage)
    if scales.size == 0:
        return values
    if scales.size * values.size > 1_000_000:  # the range is what trimming keeps
        values = np.array([values.min(), values.max()])
    return (scales[:, None] * values + offsets[:, None]).ravel()  # the plain pair among them


def _composed_from(prim, asset_dir: Path) -> bool:
    """Whether a layer under ``asset_dir`` holds a spec of ``prim`` (a ``.usdz``
    member's layer counts by its package's path)."""
    from pxr import Ar

    for spec in prim.GetPrimStack():
        path = spec.layer.realPath
        if Ar.IsPackageRelativePath(path):
            path = Ar.SplitPackageRelativePathOuter(path)[0]
        if path and Path(path).resolve().is_relative_to(asset_dir):
            return True
    return False


def _time_primvar_pairs(stage) -> tuple[np.ndarray, np.ndarray]:
    """Every distinct ``(staf_timeScale, staf_timeOffset)`` the stage's rendered prims
    see (constant, per vertex or per instance; the missing one of a pair at its
    default); with the defaults for the prims that author neither. Empty when none
    does."""
    from pxr import Usd, UsdGeom

    from ..core.mesh import instance_primvar, primvar_values
    from ..core.shading.materialx import TIME_PRIMVARS
    from ..core.usd_stage import instance_placements, rendered_prims

    def authored(prim):  # per time primvar: (values (n,), interpolation) or None
        api = UsdGeom.PrimvarsAPI(prim)
        out = []
        for name in TIME_PRIMVARS:
            values, interp = primvar_values(api, name, None, str(prim.GetPath()),
                                            inherited=True)
            out.append(None if values is None else (values.reshape(len(values), -1)[:, 0],
                                                    interp))
        return out

    pairs = []
    for prim in rendered_prims(stage):
        if prim.IsA(UsdGeom.PointInstancer):
            where = str(prim.GetPath())
            prototypes, indices, _ = instance_placements(prim)
            api = UsdGeom.PrimvarsAPI(prim)
            found = [instance_primvar(api, name, None, len(indices), where)
                     for name in TIME_PRIMVARS]
            found = [None if v is None else (v.reshape(len(v), -1)[:, 0], "vertex")
                     for v in found]
            # What the instancer does not author, its prototypes' own primvars give.
            gprims = [p for root in prototypes for p in Usd.PrimRange(root)
                      if p.IsA(UsdGeom.Gprim)]
            own = [authored(p) for p in gprims] if None in found else []
            for k, default in enumerate(TIME_PRIMVARS.values()):
                if found[k] is None and own:
                    values = [p[k][0] for p in own if p[k] is not None]
                    if any(p[k] is None for p in own):
                        values.append(np.array([default]))
                    found[k] = (np.unique(np.concatenate(values)), "choices")
        elif prim.IsA(UsdGeom.Gprim):
            found = authored(prim)
        else:
            continue
        pairs.append(_pairs(*(np.array([default]) if f is None else f[0]
                              for f, default in zip(found, TIME_PRIMVARS.values(),
                                                    strict=True)),
                            *(f and f[1] for f in found)))
    if not pairs:
        return np.zeros(0), np.zeros(0)
    unique = np.unique(np.concatenate(pairs), axis=0)
    if len(unique) == 1 and tuple(unique[0]) == tuple(TIME_PRIMVARS.values()):
        return np.zeros(0), np.zeros(0)  # nothing moves any prim's time
    return unique[:, 0], unique[:, 1]


def _pairs(scale, offset, scale_interp, offset_interp) -> np.ndarray:
    """``(P, 2)`` (scale, offset) pairs of one prim: element by element where both give
    one value per the same element (or one is a single value), else every combination
    (more than the prim sees, never less: what trimming keeps covers it)."""
    if len(scale) == 1 or len(offset) == 1 or \
            (scale_interp == offset_interp != "choices" and len(scale) == len(offset)):
        return np.stack(np.broadcast_arrays(scale, offset), 1)
    grid = np.meshgrid(np.unique(scale), np.unique(offset), indexing="ij")
    return np.stack([g.ravel() for g in grid], 1)


def _frames(stage, attrs) -> np.ndarray:
    """The shot's frames: every integer time code of its authored range, else the time
    samples of ``attrs`` (its materials' time inputs)."""
    if stage.HasAuthoredTimeCodeRange():
        return np.arange(np.floor(stage.GetStartTimeCode()), np.ceil(stage.GetEndTimeCode()) + 1)
    return np.unique(np.concatenate([a.GetTimeSamples() or [0.0] for a in attrs]))


#: Most triangles per mesh whose footprint :func:`scene_resolution` measures (evenly
#: strided beyond that: a dense mesh's neighbouring triangles see the same density);
#: a PointInstancer's prototype mesh: 16 times that over all its instances.
FOOTPRINT_TRIANGLES = 4096
#: Where on each triangle the footprint is measured (barycentric): the centroid and
#: towards each corner, so a triangle seen in steep perspective counts its near end.
_BARYCENTRIC = np.array([[1 / 3, 1 / 3, 1 / 3], [2 / 3, 1 / 6, 1 / 6],
                         [1 / 6, 2 / 3, 1 / 6], [1 / 6, 1 / 6, 2 / 3]])


def scene_resolution(scene: str | os.PathLike, shape: tuple[int, int]) -> dict:
    """The map resolution a shot needs, from its cameras: texels per pixel over its frames.

    Every mesh of the shot that renders (visible, purpose default or render;
    a PointInstancer's prototypes at each of their instances) with a STAF material is
    projected through the shot's camera (the render settings' camera, else every
    camera) at each frame; at points of its triangles inside the image,
    the Jacobian of pixel position against texture coordinates gives how many pixels
    one unit of u and of v covers. The fewest texels per pixel seen anywhere, ``F``,
    says the maps can be ``floor(F)`` times coarser without a pixel ever spanning
    less than one texel. Images are the render settings' resolution, else
    ``DEFAULT_IMAGE_WIDTH`` wide with the camera's aspect (as ``staf render``).

    Parameters
    ----------
    shape
        ``(H, W)`` texels of the asset's maps (``st`` in [0, 1] spans them).

    Returns
    -------
    dict
        ``resolution`` (the largest map side to keep, or ``None`` for the full
        maps), ``texels_per_pixel`` (``F``; ``None`` when nothing is seen),
        ``image``, ``cameras``, ``frames``, ``surfaces``, and ``reason``.
    """
    from pxr import Usd, UsdGeom, UsdShade

    from ..core.shading.schema import API_NAME
    from ..core.usd_stage import (
        DEFAULT_IMAGE_WIDTH,
        instance_placements,
        open_stage,
        render_settings,
        rendered_prims,
    )

    def staf_mesh(prim) -> bool:
        if not prim.IsA(UsdGeom.Mesh):
            return False
        bound = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]
        return bool(bound) and bound.GetPrim().HasAPI(API_NAME)

    stage = open_stage(scene)  # with payloads: the geometry
    settings_camera, image = render_settings(stage)
    cameras = [stage.GetPrimAtPath(settings_camera)] if settings_camera else \
        [p for p in stage.Traverse(Usd.TraverseInstanceProxies()) if p.IsA(UsdGeom.Camera)]
    # (mesh, None) for a mesh drawn where it is; (mesh, (instancer, prototype index,
    # prototype root)) for one drawn through a PointInstancer's instances.
    surfaces = []
    for prim in rendered_prims(stage):
        if prim.IsA(UsdGeom.PointInstancer):
            prototypes = instance_placements(prim)[0]
            surfaces += [(mesh, (prim, j, root)) for j, root in enumerate(prototypes)
                         for mesh in Usd.PrimRange(root) if staf_mesh(mesh)]
        elif staf_mesh(prim):
            surfaces.append((prim, None))
    attrs = [p.GetAttribute(TIME_INPUT) for p in stage.Traverse() if p.HasAttribute(TIME_INPUT)]
    frames = _frames(stage, [a for a in attrs if a.HasAuthoredValue()] or attrs)
    out = {"resolution": None, "texels_per_pixel": None, "image": image,
           "cameras": [str(c.GetPath()) for c in cameras], "frames": len(frames),
           "surfaces": len(surfaces)}
    if not cameras or not surfaces:
        return {**out, "reason": "no camera" if not cameras else
                "no rendered mesh with a STAF material"}
    texels = np.array([shape[1], shape[0]], np.float64)  # along u, v
    measured = [(prim, _triangles(prim), instanced) for prim, instanced in surfaces]
    fewest = np.inf
    for code in map(float, frames):
        cache = UsdGeom.XformCache(code)
        placements = {}  # per instancer at this frame: (indices, transforms)
        for prim, triangles, instanced in measured:
            if triangles is None:
                continue
            if instanced is None:
                to_world = np.array(cache.GetLocalToWorldTransform(prim))[None]
                points, duv = triangles(code, FOOTPRINT_TRIANGLES)
            else:  # USD row vectors: mesh -> prototype root -> instance -> instancer -> world
                instancer, j, root = instanced
                key = instancer.GetPath()
                if key not in placements:
                    placements[key] = instance_placements(instancer, code)[1:]
                indices, transforms = placements[key]
                placed = transforms[indices == j].transpose(0, 2, 1)
                if not len(placed):
                    continue
                to_world = np.array(cache.ComputeRelativeTransform(prim, root)[0]) @ placed @ \
                    np.array(cache.GetLocalToWorldTransform(instancer))
                # A dense prototype's triangles spread over its instances.
                points, duv = triangles(code, max(1, FOOTPRINT_TRIANGLES * 16 // len(placed)))
            points = (np.einsum("pj,kji->kpi", points, to_world[:, :3, :3]) +
                      to_world[:, None, 3, :3]).reshape(-1, 3)
            duv = np.einsum("kji,pjc->kpic", to_world[:, :3, :3], duv).reshape(-1, 3, 2)
            for camera in cameras:
                gf = UsdGeom.Camera(camera).GetCamera(code)
                width = image[0] if image else DEFAULT_IMAGE_WIDTH
                height = image[1] if image else \
                    max(1, round(width * gf.verticalAperture / gf.horizontalAperture))
                px_per_uv = _pixels_per_uv(gf, width, height, points, duv)
                if px_per_uv.size:
                    fewest = min(fewest, float((texels / px_per_uv).min()))
    if not np.isfinite(fewest):
        return {**out, "reason": "no camera sees a STAF surface on any frame"}
    out["texels_per_pixel"] = fewest
    # Exactly 4 texels per pixel is 4, not 3.99999: float32 points and st round at ~6e-8.
    factor = int(np.floor(fewest * (1 + 1e-6)))
    if factor < 2:
        return {**out, "reason": "a pixel sees less than two texels somewhere: full maps"}
    side = max(shape)
    return {**out, "resolution": int(np.ceil(side / factor)),
            "reason": f"every pixel spans at least {factor} texels"}


def _triangles(prim):
    """For a mesh with ``st``, a function of the time code and the most triangles to
    measure giving, per measured point, its position ``(P, 3)`` and ``d position /
    d (u, v)`` ``(P, 3, 2)`` in the mesh's space; ``None`` without ``st``."""
    from pxr import UsdGeom

    from ..core.mesh import corner_values, fan_triangles, usd_mesh_topology, usd_primvar

    mesh, where = UsdGeom.Mesh(prim), str(prim.GetPath())
    api = UsdGeom.PrimvarsAPI(prim)

    def at(code, most: int):
        points, counts, indices = usd_mesh_topology(mesh, code, where)
        fv, face = fan_triangles(counts, where)
        st, interp = usd_primvar(api, "st", code, len(points), len(indices), len(counts), where)
        if st is None:
            return np.zeros((0, 3)), np.zeros((0, 3, 2))
        stride = max(1, -(-len(fv) // most))
        fv, face = fv[::stride], face[::stride]
        corners = points[indices[fv]]                                    # (T, 3, 3)
        uv = corner_values(st[:, :2], interp, fv, face, indices)         # (T, 3, 2)
        edges = np.stack([corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]], -1)
        uv_edges = np.stack([uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]], -1)  # (T, 2, 2)
        det = np.linalg.det(uv_edges)
        keep = np.abs(det) > 1e-12  # triangles with no texture area are not measured
        duv = edges[keep] @ np.linalg.inv(uv_edges[keep])               # (T, 3, 2)
        samples = np.einsum("bk,tkj->tbj", _BARYCENTRIC, corners[keep])  # (T, 4, 3)
        return samples.reshape(-1, 3), np.repeat(duv, len(_BARYCENTRIC), 0)

    return at if api.GetPrimvar("st").HasValue() else None


def _pixels_per_uv(gf, width: int, height: int, points, duv) -> np.ndarray:
    """``(P', 2)`` pixels per unit of u and of v at the ``points`` (world, ``(P, 3)``)
    inside the image of camera ``gf`` (a ``Gf.Camera``), with ``duv`` ``(P, 3, 2)``
    their world-space derivatives against (u, v)."""
    from pxr import Gf

    to_camera = np.array(gf.transform.GetInverse())
    xc = points @ to_camera[:3, :3] + to_camera[3, :3]
    dc = np.einsum("ji,njk->nik", to_camera[:3, :3], duv)  # (P, 3, 2), camera space
    depth = -xc[:, 2]
    near, far = gf.clippingRange.min, gf.clippingRange.max
    if gf.projection == Gf.Camera.Orthographic:
        scale = width / (gf.horizontalAperture / 10.0)  # apertures: tenths of a unit
        image = xc[:, :2] * scale
        jac = dc[:, :2] * scale
    else:
        scale = width * gf.focalLength / gf.horizontalAperture
        safe = np.where(depth > 0, depth, 1.0)
        image = xc[:, :2] / safe[:, None] * scale
        # d(x / -z) = dx / -z + x dz / z^2
        jac = (dc[:, :2] / safe[:, None, None] +
               xc[:, :2, None] * dc[:, 2:3] / safe[:, None, None] ** 2) * scale
    inside = (depth >= near) & (depth <= far) & \
        (np.abs(image[:, 0]) <= width / 2) & (np.abs(image[:, 1]) <= height / 2)
    return np.linalg.norm(jac[inside], axis=1)  # (P', 2): |d px / du|, |d px / dv|


def trim_model(model: StafModel, times, *, resolution: int | None = None):
    """The model restricted to global ``times``; and what was left out.

    With several curve sets, each set keeps what the texels labelled with it reach
    (a set no texel follows keeps nothing); bringing those to a lower
    ``resolution`` is refused (:func:`pipeline.core.downsample.fit_downsampled` fits one set).

    Returns
    -------
    (trimmed, report) : a :class:`StafModel` that evaluates like ``model`` at
    every time in ``[min(times), max(times)]`` (exactly, at full resolution),
    and a JSON-ready report per parameter.
    """
    times = np.asarray(times, np.float64)
    if times.size == 0 or not np.isfinite(times).all():
        raise InputError("trim: the scene's times must be finite and at least one")
    if resolution is not None and model.n_curves > 1:
        raise InputError(f"trim: the model has {model.n_curves} curve sets; bringing those "
                         "to a lower resolution is not supported yet (trim without "
                         "--resolution)")
    t0, t1 = float(times.min()), float(times.max())
    # Copies in float32, what the model stores (the folds below sum in float64): four
    # float64 maps were 2.7 GB beside a 4096^2 model's 1.3 GB.
    A, D, R, O = (np.array(m, np.float32) for m in (model.A, model.D, model.R, model.O))
    sets = [list(model.phi), *(list(curves) for curves in model.extra_phi)]
    labels = model.labels if model.n_curves > 1 else np.zeros(A.shape[:2])
    entries = []
    for c, curves in enumerate(sets):
        # Each set is trimmed to what the texels that follow it reach.
        entries.append(_trim_set(curves, labels == c, A, D, R, O, t0, t1))
    report = {"time_range": [t0, t1], "parameters": entries[0]}
    if model.n_curves > 1:
        report["curve_sets"] = entries[1:]
    # The model's own confidence and masks (shared, not copied), and no other reference
    # to the copies: a 4096^2 model brought to a shot's 1024^2 frees them once fitted.
    trimmed = StafModel(A, D, R, O, tuple(sets[0]), model.time,
                        confidence=model.confidence, valid=model.valid,
                        identifiable=model.identifiable,
                        metadata={**(model.metadata or {}), "trimmed_for": [t0, t1]},
                        labels=model.labels, extra_phi=tuple(tuple(c) for c in sets[1:]))
    del A, D, R, O
    if resolution is not None:
        if resolution < 1:
            raise InputError(f"trim: resolution must be positive, got {resolution}")
        factor = int(np.ceil(max(model.shape) / resolution))
        if factor > 1:
            # Coarse texels fitted to what the fine ones average to over the shot's times
            # (pipeline.core.downsample), not averaged factors through the curve.
            from ..core.downsample import fit_downsampled

            shape = (-(-model.shape[0] // factor), -(-model.shape[1] // factor))
            span = np.linspace(t0, t1, 33) if t1 - t0 > 1e-6 else t0 + np.array([-1e-3, 1e-3])
            trimmed = fit_downsampled(trimmed, [shape], span)[0]
            report["downsampled_by"] = factor
            report["downsampling"] = "fitted over the shot's times"
    report["shape"] = list(trimmed.A.shape[:2])
    report["error_against_full"] = shot_error(model, trimmed, times)
    return trimmed, report


#: Most of a shot's frame times the trim report's error is measured at.
ERROR_TIMES = 64


def shot_error(model: StafModel, trimmed: StafModel, times) -> dict:
    """How far ``trimmed`` is from ``model`` on the shot's frames: per parameter the RMS
    and largest difference against the full model's average over each trimmed texel
    (itself at full resolution), relative to the parameter's range, at up to
    :data:`ERROR_TIMES` of the distinct ``times``."""
    from ..core.downsample import downsample_error

    check = np.unique(np.asarray(times, np.float64))
    if check.size > ERROR_TIMES:
        check = check[np.linspace(0, check.size - 1, ERROR_TIMES).round().astype(int)]
    return {"times": int(check.size), "parameters": downsample_error(model, trimmed, check)}


def _trim_set(curves: list, texels, A, D, R, O, t0: float, t1: float) -> dict:
    """Trim one curve set (``curves``, by parameter) in place to the samples the
    ``texels`` (boolean, H x W) that follow it reach over ``[t0, t1]``; fold the
    parameters whose kept curve is constant into those texels' maps. The report
    entry per parameter name."""
    entries = {}
    for ks in GROUPS.values():
        if texels.any():
            ranges = {k: _reached_samples(curves[k], R[texels, k], O[texels, k], t0, t1)
                      for k in ks}
        else:  # no texel follows the set: nothing of it is reached
            ranges = {k: (0, 1) for k in ks}
        # A colour's channels share one curve texture: equal sample counts.
        count = max(k1 - k0 for k0, k1 in ranges.values())
        for k, (k0, k1) in ranges.items():
            n = len(curves[k].samples)
            k1 = min(k0 + count, n - 1)
            ranges[k] = (k1 - count, k1)
        kept = {k: np.asarray(curves[k].samples, np.float64)[k0:k1 + 1]
                for k, (k0, k1) in ranges.items()}
        constant = not texels.any() or all(
            np.ptp(kept[k]) <= 1e-7 * max(float(np.abs(curves[k].samples).max()), 1e-30)
            for k in ks)
        for k in ks:
            name, curve = PARAMETER_NAMES[k], curves[k]
            j0, j1 = curve.domain
            n = len(curve.samples)
            step = (j1 - j0) / (n - 1)
            entry = {"J": [j0, j1], "samples": n}
            if constant:
                # Constant over what the shot reaches: the value is A phi + D, a plain map.
                D[texels, k] = A[texels, k] * np.float64(kept[k].mean()) + D[texels, k]
                A[texels, k], R[texels, k], O[texels, k] = 0.0, 1.0, 0.0
                curves[k] = PhiCurve((0.0, 1.0), np.zeros(2))
                entry.update(folded=True, kept_samples=2)
            else:
                k0, k1 = ranges[k]
                curves[k] = PhiCurve((j0 + k0 * step, j0 + k1 * step), kept[k])
                entry.update(folded=False, J_kept=list(curves[k].domain),
                             kept_samples=k1 - k0 + 1)
            entries[name] = entry
    return entries


def _reached_samples(curve: PhiCurve, R, O, t0: float, t1: float) -> tuple[int, int]:
    """First and last curve sample index the effective times ``R t - O`` reach."""
    j0, j1 = curve.domain
    n = len(curve.samples)
    step = (j1 - j0) / (n - 1)
    reached = np.stack([R * t0 - O, R * t1 - O])  # R > 0: the extremes are at t0, t1
    lo = float(np.clip(reached.min(), j0, j1))
    hi = float(np.clip(reached.max(), j0, j1))
    k0 = int(np.clip(np.floor((lo - j0) / step + 1e-9), 0, n - 2))
    k1 = int(np.clip(np.ceil((hi - j0) / step - 1e-9), k0 + 1, n - 1))
    return k0, k1
