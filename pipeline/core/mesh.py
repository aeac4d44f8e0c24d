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
