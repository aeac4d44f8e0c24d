"""Polygon-mesh helpers shared by the stages that read USD meshes (render, edit)."""

from __future__ import annotations

import numpy as np

from .errors import InputError


def fan_triangles(counts: np.ndarray, where: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """Fan triangulation of polygons with ``counts`` vertices each.

    Returns
    -------
    fv : (T, 3) int
        Per triangle corner, its face-vertex index (position in faceVertexIndices).
    face : (T,) int
        The polygon each triangle came from.

    Raises
    ------
    InputError
        When a polygon has fewer than 3 vertices (naming ``where`` and the face).
    """
    counts = np.asarray(counts, np.int64)
    if counts.size and counts.min() < 3:
        bad = int(np.argmin(counts))
        raise InputError(f"{where}: face {bad} has {counts[bad]} vertices (needs >= 3)")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    face = np.repeat(np.arange(len(counts)), counts - 2)
    k = np.arange(len(face)) - np.repeat(np.cumsum(counts - 2) - (counts - 2), counts - 2)
    first = starts[face]
    return np.stack([first, first + k + 1, first + k + 2], 1), face


def vertex_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """``(N, 3)`` area-weighted unit vertex normals of ``(T, 3)`` point-index triangles."""
    p0, p1, p2 = (points[triangles[:, k]] for k in range(3))
    face_n = np.cross(p1 - p0, p2 - p0)  # length = 2 x area: area weighting
    acc = np.zeros_like(points, dtype=np.float64)
    for k in range(3):
        np.add.at(acc, triangles[:, k], face_n)
    length = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.divide(acc, length, out=np.zeros_like(acc), where=length > 0)


def _expected(interp: str, n_points: int, n_face_vertices: int, n_faces: int, where: str,
              name: str) -> int:
    need = {"vertex": n_points, "varying": n_points, "faceVarying": n_face_vertices,
            "uniform": n_faces, "constant": 1}.get(interp)
    if need is None:
        raise InputError(f"{where}: {name} has unknown interpolation {interp!r}")
    return need


def usd_mesh_topology(mesh, code, where: str):
    """``(points (N, 3), counts (F,), indices (I,))`` of a ``UsdGeom.Mesh`` at time ``code``.

    Raises
    ------
    InputError
        When counts and indices disagree, an index is outside the points, or a
        point is NaN/Inf (naming ``where``).
    """
    points = np.asarray(mesh.GetPointsAttr().Get(code) or [], np.float64).reshape(-1, 3)
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(code) or [], np.int64)
    indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(code) or [], np.int64)
    if counts.sum() != len(indices):
        raise InputError(f"{where}: faceVertexCounts sum to {counts.sum()}, "
                         f"faceVertexIndices has {len(indices)}")
    if len(indices) and (indices.min() < 0 or indices.max() >= len(points)):
        raise InputError(f"{where}: a face vertex index is outside the {len(points)} points")
    if not np.isfinite(points).all():
        raise InputError(f"{where}: points hold NaN or Inf")
    return points, counts, indices


def primvar_values(api, name: str, code, where: str, *, inherited: bool = False):
    """``(values, interpolation)`` of a primvar through a ``UsdGeom.PrimvarsAPI``:
    flattened (indices applied), float64 with one row per element (a scalar primvar:
    one row); ``(None, None)`` when it has no value. ``inherited``: also a constant
    primvar of an ancestor, as renderers read them. ``code``: a time code, None for
    the default time.

    Raises
    ------
    InputError
        When a value is NaN or Inf (naming ``where`` and the primvar).
    """
    primvar = api.FindPrimvarWithInheritance(name) if inherited else api.GetPrimvar(name)
    if not primvar or not primvar.HasValue():
        return None, None
    values = primvar.ComputeFlattened() if code is None else primvar.ComputeFlattened(code)
    if values is None:
        return None, None
    values = np.asarray(values, np.float64)
    if not primvar.GetTypeName().isArray:
        values = values[None]
    if not np.isfinite(values).all():
        raise InputError(f"{where}: primvars:{name} holds NaN or Inf")
    return values, primvar.GetInterpolation()


def usd_primvar(api, name: str, code, n_points: int, n_face_vertices: int, n_faces: int,
                where: str, *, inherited: bool = False):
    """:func:`primvar_values` of a mesh, checked against its interpolation."""
    values, interp = primvar_values(api, name, code, where, inherited=inherited)
    if values is None:
        return None, None
    values = checked_interpolation(values, interp, n_points,
                                   n_face_vertices, n_faces, where, f"primvars:{name}")
    return values, interp


def instance_primvar(api, name: str, code, n_instances: int, where: str):
    """``(K,)`` or ``(K, ...)`` per-instance values of a PointInstancer's primvar
    (``vertex`` or ``varying``: one per instance; ``constant``: one for all, repeated);
    None when it has no value.

    Raises
    ------
    InputError
        Another interpolation or count, or a NaN/Inf value (naming ``where``).
    """
    values, interp = primvar_values(api, name, code, where, inherited=True)
    if values is None:
        return None
    if interp == "constant":
        return np.repeat(values[:1], n_instances, 0)
    if interp not in ("vertex", "varying") or len(values) != n_instances:
        raise InputError(f"{where}: primvars:{name} is {interp} with {len(values)} values; "
                         f"an instancer takes one per instance ({n_instances}, vertex or "
                         "varying) or a constant")
    return values


def checked_interpolation(values, interp: str, n_points: int, n_face_vertices: int,
                          n_faces: int, where: str, name: str) -> np.ndarray:
    """``values`` if their count fits ``interp``, else an InputError naming them."""
    need = _expected(interp, n_points, n_face_vertices, n_faces, where, name)
    if len(values) != need:
        raise InputError(f"{where}: {name} has {len(values)} values, {interp} "
                         f"interpolation needs {need}")
    return values


def corner_values(values, interp: str, fv: np.ndarray, face: np.ndarray,
                  indices: np.ndarray) -> np.ndarray:
    """Per triangle corner ``(T, 3, ...)`` values of an interpolated primvar
    (``fv``, ``face``: :func:`fan_triangles`)."""
    if interp in ("vertex", "varying"):
        return values[indices[fv]]
    if interp == "faceVarying":
        return values[fv]
    if interp == "uniform":
        return np.repeat(values[face][:, None], 3, 1)
    return np.broadcast_to(values[0], fv.shape + values.shape[1:])
