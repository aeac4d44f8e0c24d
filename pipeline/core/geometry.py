"""Camera and sample geometry shared by the stages: pinhole cameras, rotations, the texel grid.

Capture produces these (calibration), the BRDF fit consumes them
(resampling every camera view onto the sample's texel grid, with per-texel
light and view directions), so they live in core with their file format.

The texel grid covers the sample square (side ``size_m``, centred at the
origin of the plane z = 0) with ``n x n`` texels, row 0 at +y (the top row of
an image, as EXR stores it), column 0 at -x.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError
from .folders import read_header, write_text_atomic

DISTORTION_COEFFICIENTS = ("k1", "k2", "p1", "p2", "k3")
"""Names of :attr:`PinholeCamera.distortion`'s coefficients, in OpenCV's order."""

NO_DISTORTION = (0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics and pose of a pinhole camera, dome frame (metres, z up).

    Attributes
    ----------
    width, height
        Image size in pixels.
    focal_px
        Focal length in pixels (square pixels).
    principal
        ``(cx, cy)`` principal point in pixels (pixel centres at integer + 0.5).
    rotation
        ``(3, 3)`` world-to-camera rotation; camera axes x right, y down,
        z forward (OpenCV convention).
    center
        ``(3,)`` camera centre in the dome frame.
    distortion
        ``(k1, k2, p1, p2, k3)``: the lens's radial (``k``) and tangential (``p``)
        distortion in OpenCV's model (Brown-Conrady), on normalized image
        coordinates ``(x, y) = (X / Z, Y / Z)``: with ``r^2 = x^2 + y^2``,
        ``x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)``
        and ``y_d = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y``;
        a pixel is then ``focal_px * (x_d, y_d) + principal``. All zero: a pinhole.
    """

    width: int
    height: int
    focal_px: float
    principal: tuple[float, float]
    rotation: np.ndarray
    center: np.ndarray
    distortion: tuple[float, float, float, float, float] = NO_DISTORTION

    @classmethod
    def look_at(cls, center, target=(0.0, 0.0, 0.0), *, width: int = 64, height: int = 48,
                fov_deg: float = 20.0, up=(0.0, 0.0, 1.0)) -> PinholeCamera:
        """A camera at ``center`` looking at ``target``, horizontal field of view ``fov_deg``."""
        center = np.asarray(center, np.float64)
        forward = np.asarray(target, np.float64) - center
        forward /= np.linalg.norm(forward)
        up = np.asarray(up, np.float64)
        if abs(np.dot(up, forward)) > 0.999:  # looking straight down: any other up will do
            up = np.array([0.0, 1.0, 0.0])
        right = np.cross(forward, up)
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        rotation = np.stack([right, down, forward])
        focal = 0.5 * width / np.tan(np.radians(fov_deg) / 2)
        return cls(width, height, float(focal), (width / 2, height / 2), rotation, center)

    def to_dict(self) -> dict:
        """JSON-ready form (see :meth:`from_dict`); ``distortion`` maps each of
        :data:`DISTORTION_COEFFICIENTS` to its value."""
        return {"width": self.width, "height": self.height, "focal_px": self.focal_px,
                "principal": [float(v) for v in self.principal],
                "rotation": np.asarray(self.rotation).tolist(),
                "center": np.asarray(self.center).tolist(),
                "distortion": dict(zip(DISTORTION_COEFFICIENTS,
                                       (float(k) for k in self.distortion), strict=True))}

    @classmethod
    def from_dict(cls, d: dict, what: str = "camera") -> PinholeCamera:
        """Inverse of :meth:`to_dict` (a camera without ``distortion`` is a pinhole);
        :class:`InputError` naming ``what`` when malformed."""
        try:
            given = d.get("distortion", {})
            unknown = set(given) - set(DISTORTION_COEFFICIENTS)
            if unknown:
                raise ValueError(f"unknown distortion coefficients {sorted(unknown)}")
            cam = cls(int(d["width"]), int(d["height"]), float(d["focal_px"]),
                      tuple(float(v) for v in d["principal"]),
                      np.asarray(d["rotation"], np.float64), np.asarray(d["center"], np.float64),
                      tuple(float(given.get(k, 0.0)) for k in DISTORTION_COEFFICIENTS))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise InputError(f"{what}: malformed ({exc!r})") from None
        if cam.rotation.shape != (3, 3) or cam.center.shape != (3,) or len(cam.principal) != 2 \
                or not (np.isfinite(cam.rotation).all() and np.isfinite(cam.center).all()) \
                or not np.isfinite(cam.distortion).all() \
                or not cam.focal_px > 0 or cam.width < 1 or cam.height < 1:
            raise InputError(f"{what}: malformed pinhole camera")
        return cam

    @property
    def distorted(self) -> bool:
        """Whether the lens has any distortion (else :meth:`project` is a pinhole's)."""
        return any(k != 0 for k in self.distortion)

    def project(self, points: np.ndarray) -> np.ndarray:
        """``(N, 3)`` dome points -> ``(N, 2)`` pixel coordinates (u right, v down),
        through the lens's distortion."""
        cam = (np.asarray(points, np.float64) - self.center) @ self.rotation.T
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = cam[:, :2] / cam[:, 2:3]
        if self.distorted:
            xy = distort(xy, self.distortion)
        return xy * self.focal_px + np.asarray(self.principal)

    def rays(self, uv: np.ndarray) -> np.ndarray:
        """``(..., 2)`` pixel coordinates -> ``(..., 3)`` unit ray directions (dome
        frame) of the scene points they image: the inverse of :meth:`project`."""
        uv = np.asarray(uv, np.float64)
        xy = (uv - np.asarray(self.principal)) / self.focal_px
        if self.distorted:
            xy = undistort(xy, self.distortion)
        rays = np.concatenate([xy, np.ones_like(xy[..., :1])], axis=-1) @ self.rotation
        return rays / np.linalg.norm(rays, axis=-1, keepdims=True)

    def pixel_rays(self) -> np.ndarray:
        """``(H, W, 3)`` unit ray directions (dome frame) through the pixel centres."""
        v, u = np.mgrid[0:self.height, 0:self.width] + 0.5
        return self.rays(np.stack([u, v], axis=-1))


# --------------------------------------------------------------------- rotations
# (the poses of cameras and boards: capture's calibration, the simulated dome)
def skew(v: np.ndarray) -> np.ndarray:
    """``(..., 3)`` -> ``(..., 3, 3)`` cross-product matrices."""
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1),
                     np.stack([-y, x, z], -1)], -2)


def rotation_exp(omega: np.ndarray) -> np.ndarray:
    """Rodrigues: ``(..., 3)`` rotation vectors -> ``(..., 3, 3)`` rotation matrices."""
    omega = np.asarray(omega, np.float64)
    theta = np.linalg.norm(omega, axis=-1)[..., None, None]
    K = skew(omega)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0, np.sin(safe) / safe)
    b = np.where(small, 0.5, (1 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * K + b * (K @ K)


def left_jacobian(omega: np.ndarray) -> np.ndarray:
    """``J_l(omega)``: ``Exp(omega + d) = Exp(J_l d) Exp(omega)`` to first order."""
    theta = np.linalg.norm(omega, axis=-1)[..., None, None]
    K = skew(omega)
    small = theta < 1e-6
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 0.5, (1 - np.cos(safe)) / safe**2)
    b = np.where(small, 1.0 / 6.0, (safe - np.sin(safe)) / safe**3)
    return np.eye(3) + a * K + b * (K @ K)


def distort(xy: np.ndarray, distortion) -> np.ndarray:
    """OpenCV's lens distortion of ``(..., 2)`` normalized image coordinates (see
    :attr:`PinholeCamera.distortion`; each coefficient a number, or an array of ``xy``'s
    leading shape for a lens per point); ``(..., 2)`` distorted ones."""
    return _distort(np.asarray(xy, np.float64), distortion)[0]


def distortion_jacobian(xy: np.ndarray, distortion) -> np.ndarray:
    """``(..., 2, 2)`` derivative of :func:`distort` with respect to its ``(x, y)``
    (coefficients as :func:`distort` takes them, or one lens per point)."""
    return _distort(np.asarray(xy, np.float64), distortion, jacobian=True)[1]


def undistort(xy_d: np.ndarray, distortion, *, iterations: int = 20) -> np.ndarray:
    """Inverse of :func:`distort`: ``(..., 2)`` distorted normalized coordinates ->
    undistorted ones, by Newton's method from ``xy_d`` (exact to ~1e-15 within a few
    steps wherever the lens's mapping is invertible, i.e. over any real image).

    NaN where it does not converge to 1e-12 (a point past the radius where the
    polynomial folds back: no ray images there).
    """
    xy_d = np.asarray(xy_d, np.float64)
    xy = xy_d.copy()
    for _ in range(iterations):
        f, jac = _distort(xy, distortion, jacobian=True)
        r = f - xy_d
        # Solve the 2x2 system jac @ step = r per point (Cramer's rule).
        a, b, c, d = jac[..., 0, 0], jac[..., 0, 1], jac[..., 1, 0], jac[..., 1, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            det = a * d - b * c
            step = np.stack([(d * r[..., 0] - b * r[..., 1]) / det,
                             (a * r[..., 1] - c * r[..., 0]) / det], axis=-1)
        xy = xy - step
        if not np.nanmax(np.abs(step), initial=0.0) > 1e-15:  # NaN input stays NaN
            break
    f = _distort(xy, distortion)[0]
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(f - xy_d).max(axis=-1) <= 1e-12)
    xy[bad] = np.nan
    return xy


def _distort(xy: np.ndarray, distortion, jacobian: bool = False):
    """:func:`distort` and, with ``jacobian``, its ``(..., 2, 2)`` derivative.
    Each coefficient may be an array of ``xy``'s leading shape (a lens per point, as
    the bundle adjustment's observations of many cameras have)."""
    k1, k2, p1, p2, k3 = (np.asarray(k, np.float64) for k in distortion)
    x, y = xy[..., 0], xy[..., 1]
    x2, y2, xy1 = x * x, y * y, x * y
    r2 = x2 + y2
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    out = np.stack([x * radial + 2 * p1 * xy1 + p2 * (r2 + 2 * x2),
                    y * radial + p1 * (r2 + 2 * y2) + 2 * p2 * xy1], axis=-1)
    if not jacobian:
        return out, None
    d_radial = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # d radial / d r2
    jac = np.empty((*xy.shape[:-1], 2, 2))
    jac[..., 0, 0] = radial + 2 * x2 * d_radial + 2 * p1 * y + 6 * p2 * x
    jac[..., 0, 1] = 2 * xy1 * d_radial + 2 * p1 * x + 2 * p2 * y
    jac[..., 1, 0] = 2 * xy1 * d_radial + 2 * p1 * x + 2 * p2 * y
    jac[..., 1, 1] = radial + 2 * y2 * d_radial + 6 * p1 * y + 2 * p2 * x
    return out, jac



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


class TexelResampler:
    """Bilinear resampling of one camera's images onto a texel grid.

    The four neighbouring pixels and their weights are found once per camera
    (``__init__``), so resampling a stack of images is one gather.

    Parameters
    ----------
    camera
        The (calibrated) camera; its image size is the images' size.
    grid
        The texel grid.

    Attributes
    ----------
    inside
        ``(n * n,)`` bool: the texel projects into the image, in front of the camera.
    index, weight
        ``(4, n * n)``: each texel's four pixels (flat indices, row-major) and
        bilinear weights.
    """

    def __init__(self, camera: PinholeCamera, grid: TexelGrid):
        self.camera, self.grid = camera, grid
        h, w = camera.height, camera.width
        points = grid.points().reshape(-1, 3)
        uv = camera.project(points)
        in_front = ((points - camera.center) @ camera.rotation[2]) > 0
        # Pixel centres sit at integer + 0.5: array index = coordinate - 0.5.
        rows, cols = uv[:, 1] - 0.5, uv[:, 0] - 0.5
        self.inside = in_front & (rows >= 0) & (rows <= h - 1) & (cols >= 0) & (cols <= w - 1)
        rows, cols = np.where(self.inside, rows, 0.0), np.where(self.inside, cols, 0.0)
        r0 = np.clip(np.floor(rows), 0, max(h - 2, 0)).astype(np.intp)
        c0 = np.clip(np.floor(cols), 0, max(w - 2, 0)).astype(np.intp)
        fr, fc = rows - r0, cols - c0
        r1, c1 = np.minimum(r0 + 1, h - 1), np.minimum(c0 + 1, w - 1)
        self.index = np.stack([r0 * w + c0, r0 * w + c1, r1 * w + c0, r1 * w + c1])
        self.weight = np.stack([(1 - fr) * (1 - fc), (1 - fr) * fc, fr * (1 - fc), fr * fc])

    def __call__(self, images: np.ndarray, pixel_variance=None):
        """``(..., H, W)`` images -> ``(..., n * n)`` float32 texel values.

        NaN where the texel is outside the view or any pixel it interpolates
        (with a non-zero weight) is NaN. With ``pixel_variance`` (a function of
        pixel values, the noise model) also the values' variance, ``sum_k w_k^2
        var(I_k)`` over the four pixels (their noise independent): returns
        ``(values, variance)``. Each pixel's own variance, not the texel
        value's: near a highlight the four differ, and only some may come near
        saturation.
        """
        images = np.asarray(images)
        h, w = images.shape[-2:]
        if (h, w) != (self.camera.height, self.camera.width):
            raise InputError(f"resampling: image is {w}x{h}, the camera "
                             f"{self.camera.width}x{self.camera.height}")
        flat = images.reshape(*images.shape[:-2], h * w)
        gathered = flat[..., self.index].astype(np.float32)  # (..., 4, n*n)
        weight = self.weight.astype(np.float32)
        # A zero weight must not let a NaN neighbour through (0 * NaN is NaN).
        gathered = np.where(weight > 0, gathered, np.float32(0))
        values = np.einsum("...kt,kt->...t", gathered, weight)
        values[..., ~self.inside] = np.nan
        if pixel_variance is None:
            return values
        var = np.where(weight > 0, pixel_variance(gathered), np.float32(0))
        variance = np.einsum("...kt,kt->...t", var.astype(np.float32), weight**2)
        variance[..., ~self.inside] = np.inf
        return values, variance

    @property
    def rows(self) -> tuple[int, int]:
        """``(first, stop)``: the image rows holding every pixel the texels in view
        interpolate (``(0, 0)`` when none is in view): a reader need decode no others."""
        used = self.index[:, self.inside] // self.camera.width
        return (int(used.min()), int(used.max()) + 1) if used.size else (0, 0)

    @property
    def weight_energy(self) -> np.ndarray:
        """``(n * n,)`` sum of squared weights: a resampled value's variance is that
        times its pixels' variance where they share one."""
        return (self.weight**2).sum(0)


def resample_view(image: np.ndarray, camera: PinholeCamera, grid: TexelGrid,
                  valid: np.ndarray | None = None):
    """Bilinear samples of a camera image at every texel of the grid.

    Parameters
    ----------
    image
        ``(H, W)`` or ``(H, W, C)`` image of that camera (e.g. merged
        radiance), top row first; NaN marks unusable values.
    valid
        Optional ``(H, W)`` bool mask of usable pixels.

    Returns
    -------
    (values, ok) : ``(n, n)`` or ``(n, n, C)`` float32 samples and an ``(n, n)``
    bool mask, False where the texel projects outside the image, behind the
    camera, or next to an unusable pixel (in any channel).
    """
    image = np.asarray(image, np.float64)
    planes = image[..., None] if image.ndim == 2 else image
    usable = np.isfinite(planes).all(axis=-1)
    if valid is not None:
        usable &= np.asarray(valid, bool)
    planes = np.where(usable[..., None], planes, np.nan)
    values = TexelResampler(camera, grid)(np.moveaxis(planes, -1, 0))  # (C, n*n)
    ok = np.isfinite(values).all(axis=0)
    values = np.where(ok, values, np.nan).T.reshape(grid.n, grid.n, -1)
    if image.ndim == 2:
        values = values[..., 0]
    return values.astype(np.float32), ok.reshape(grid.n, grid.n)


@dataclass
class GeometricCalibration:
    """Calibrated cameras and LEDs of a dome, with the figures that qualify them.

    Attributes
    ----------
    cameras
        One :class:`PinholeCamera` per camera index.
    leds
        ``(L, 3)`` LED positions (metres, dome frame).
    led_located
        ``(L,)`` bool: positions measured (True) or nominal (False).
    report
        JSON-ready figures: reprojection RMS overall and per camera,
        observations, outliers, LED views and ray residuals.
    """

    cameras: list[PinholeCamera]
    leds: np.ndarray
    led_located: np.ndarray
    report: dict = field(default_factory=dict)

    FORMAT = "staf-calibration"
    VERSION = 1

    def to_dict(self) -> dict:
        return {
            "format": self.FORMAT, "version": self.VERSION,
            "cameras": [c.to_dict() for c in self.cameras],
            "leds": self.leds.tolist(), "led_located": self.led_located.tolist(),
            "report": self.report,
        }

    def write(self, path: str | os.PathLike) -> Path:
        return write_text_atomic(path, json.dumps(self.to_dict(), indent=1) + "\n")

    @classmethod
    def read(cls, path: str | os.PathLike) -> GeometricCalibration:
        """Read a calibration file; :class:`InputError` naming the file when malformed."""
        path = Path(path)
        data = read_header(path, cls.FORMAT, cls.VERSION, "calibration")
        try:
            cameras = [PinholeCamera.from_dict(c, f"{path}: camera {i}")
                       for i, c in enumerate(data["cameras"])]
            leds = np.asarray(data["leds"], np.float64)
            located = np.asarray(data["led_located"], bool)
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{path}: malformed calibration ({exc!r})") from None
        if leds.ndim != 2 or leds.shape[1] != 3 or located.shape != leds.shape[:1]:
            raise InputError(f"{path}: leds must be (L, 3) with one led_located flag each")
        return cls(cameras, leds, located, dict(data.get("report", {})))
