"""Rates from a mesh (the paper's Fig. 13): curvature times an edge map.

Weathering starts where a surface is most exposed: :func:`rates_from_mesh`
computes a discrete curvature per vertex of a USD mesh, rasterizes it into
the model's texel grid through the mesh's ``st`` (barycentric interpolation),
and multiplies it by the edge map of the model's first frame.
"""

from __future__ import annotations

import os

import numpy as np

from ..core.errors import InputError
from ..core.mesh import corner_values, fan_triangles, usd_mesh_topology, usd_primvar


def _read_mesh(path, prim_path: str | None):
    from pxr import Usd, UsdGeom

    from ..core.usd_stage import open_stage

    stage = open_stage(path)
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    if prim_path:
        meshes = [p for p in meshes if str(p.GetPath()) == prim_path]
    if not meshes:
        raise InputError(f"{path}: no mesh{' at ' + prim_path if prim_path else ''}")
    prim = meshes[0]
    where = f"{path}:{prim.GetPath()}"
    mesh = UsdGeom.Mesh(prim)
    points, counts, indices = usd_mesh_topology(mesh, Usd.TimeCode.Default(), where)
    fv, face = fan_triangles(counts, where)
    st, interp = usd_primvar(UsdGeom.PrimvarsAPI(prim), "st", Usd.TimeCode.Default(),
                             len(points), len(indices), len(counts), where)
    if st is None:
        raise InputError(f"{where}: the mesh has no st to map curvature into the texture")
    corner_st = corner_values(st[:, :2], interp, fv, face, indices)
    return points, indices[fv], corner_st


def vertex_curvature(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """``(N,)`` discrete curvature: ``|(L x) . n| / e^2`` with the umbrella Laplacian
    ``L x`` (mean of the neighbours minus the vertex), ``n`` the vertex normal and ``e``
    the mean edge length there. Only the normal part bends the surface: at an open
    boundary the Laplacian's tangential part is large and means nothing."""
    from ..core.mesh import vertex_normals

    n = len(points)
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    edges = np.unique(np.sort(edges, 1), axis=0)
    both = np.concatenate([edges, edges[:, ::-1]])
    degree = np.bincount(both[:, 0], minlength=n).astype(np.float64)
    neighbour_sum = np.zeros((n, 3))
    np.add.at(neighbour_sum, both[:, 0], points[both[:, 1]])
    length = np.linalg.norm(points[both[:, 0]] - points[both[:, 1]], axis=1)
    mean_edge = np.bincount(both[:, 0], weights=length, minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        lap = neighbour_sum / degree[:, None] - points
        mean_edge = mean_edge / degree
        normal_part = np.abs(np.einsum("ij,ij->i", lap, vertex_normals(points, triangles)))
        curvature = normal_part / mean_edge**2
    return np.where(degree > 0, np.nan_to_num(curvature), 0.0)


def rasterize(values: np.ndarray, triangles: np.ndarray, corner_st: np.ndarray,
              shape) -> np.ndarray:
    """Per-vertex ``values`` interpolated over each triangle in texture space, at texel
    centres of an ``(H, W)`` grid (row 0 at v = 1); texels no triangle covers take their
    nearest covered texel's value."""
    from scipy import ndimage

    h, w = shape
    out = np.full((h, w), np.nan)
    xy = np.stack([corner_st[..., 0] * w - 0.5, (1.0 - corner_st[..., 1]) * h - 0.5], -1)
    for tri, (a, b, c) in zip(triangles, xy, strict=True):
        x0, x1 = int(np.ceil(min(a[0], b[0], c[0]))), int(np.floor(max(a[0], b[0], c[0])))
        y0, y1 = int(np.ceil(min(a[1], b[1], c[1]))), int(np.floor(max(a[1], b[1], c[1])))
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w - 1), min(y1, h - 1)
        if x1 < x0 or y1 < y0:
            continue
        gy, gx = np.mgrid[y0:y1 + 1, x0:x1 + 1]
        det = (b[1] - c[1]) * (a[0] - c[0]) + (c[0] - b[0]) * (a[1] - c[1])
        if abs(det) < 1e-12:
            continue
        l0 = ((b[1] - c[1]) * (gx - c[0]) + (c[0] - b[0]) * (gy - c[1])) / det
        l1 = ((c[1] - a[1]) * (gx - c[0]) + (a[0] - c[0]) * (gy - c[1])) / det
        l2 = 1.0 - l0 - l1
        inside = (l0 >= -1e-9) & (l1 >= -1e-9) & (l2 >= -1e-9)
        v = l0 * values[tri[0]] + l1 * values[tri[1]] + l2 * values[tri[2]]
        out[gy[inside], gx[inside]] = v[inside]
    missing = np.isnan(out)
    if missing.all():
        raise InputError("control: the mesh's st covers no texel of the model")
    if missing.any():
        idx = ndimage.distance_transform_edt(missing, return_distances=False,
                                             return_indices=True)
        out = out[idx[0], idx[1]]
    return out


def rates_from_mesh(model, mesh_layer: str | os.PathLike, *, prim: str | None = None,
                    ) -> np.ndarray:
    """``(H, W)`` rate field: rasterized curvature (normalized) times the edge map."""
    from ..core.shading.schema import register
    from .edits import _unit_field, edge_map

    register()  # the USD schema, before the stage opens

    points, triangles, corner_st = _read_mesh(mesh_layer, prim)
    curvature = rasterize(vertex_curvature(points, triangles), triangles, corner_st,
                          model.shape)
    return _unit_field(curvature, "curvature") * edge_map(model)
