"""Resampling camera views onto the sample's uniform texel grid (section 4.1).

Every camera sees the flat sample obliquely; the BRDF fit needs, per texel,
the value each light/camera pair measured there and the light and view
directions at that texel. The texel grid covers the sample square (side
``size_m``, centred at the origin of the plane z = 0) with ``n x n`` texels,
row 0 at +y (the top row of an image, as EXR stores it), column 0 at -x.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import map_coordinates

from .camera import PinholeCamera


@dataclass(frozen=True)
class TexelGrid:
    """Centres of the ``n x n`` texels of a sample of side ``size_m``."""

    n: int
    size_m: float

    def __post_init__(self) -> None:
        if self.n < 1 or not self.size_m > 0:
            raise ValueError(f"texel grid needs n >= 1 and a positive size, got {self}")

    def points(self) -> np.ndarray:
        """``(n, n, 3)`` texel centres in the dome frame (z = 0)."""
        step = self.size_m / self.n
        coords = (np.arange(self.n) + 0.5) * step - self.size_m / 2
        y, x = np.meshgrid(coords[::-1], coords, indexing="ij")  # row 0 at +y
        return np.stack([x, y, np.zeros_like(x)], axis=-1)

    def directions_to(self, position) -> np.ndarray:
        """``(n, n, 3)`` unit vectors from every texel to ``position`` (an LED, a camera)."""
        d = np.asarray(position, np.float64) - self.points()
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


def resample_view(image: np.ndarray, camera: PinholeCamera, grid: TexelGrid,
                  valid: np.ndarray | None = None):
    """Bilinear samples of a camera image at every texel of the grid.

    Parameters
    ----------
    image
        ``(H, W)`` image of that camera (e.g. merged radiance), top row first.
    valid
        Optional ``(H, W)`` bool mask of usable pixels.

    Returns
    -------
    (values, ok) : ``(n, n)`` float32 samples and a bool mask, False where the
    texel projects outside the image, behind the camera, or next to an
    unusable pixel.
    """
    image = np.asarray(image, np.float64)
    h, w = image.shape
    uv = camera.project(grid.points().reshape(-1, 3))
    in_front = ((grid.points().reshape(-1, 3) - camera.center) @ camera.rotation[2]) > 0
    # Pixel centres sit at integer + 0.5: array index = coordinate - 0.5.
    rows, cols = uv[:, 1] - 0.5, uv[:, 0] - 0.5
    inside = in_front & (rows >= 0) & (rows <= h - 1) & (cols >= 0) & (cols <= w - 1)
    coords = [np.where(inside, rows, 0), np.where(inside, cols, 0)]
    values = map_coordinates(np.nan_to_num(image), coords, order=1, mode="nearest")
    # A texel is usable only if all four pixels it interpolates are.
    usable = np.isfinite(image) if valid is None else np.isfinite(image) & np.asarray(valid, bool)
    spoiled = map_coordinates((~usable).astype(np.float64), coords, order=1, mode="nearest")
    ok = inside & (spoiled == 0)
    values = np.where(ok, values, np.nan).reshape(grid.n, grid.n)
    return values.astype(np.float32), ok.reshape(grid.n, grid.n)
