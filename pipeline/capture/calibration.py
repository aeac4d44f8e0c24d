"""Geometric calibration of the dome (paper section 4.1).

Two captures calibrate the geometry:

* **Cameras**: a small LED on a positioning stage is moved through the
  working volume and imaged by every camera at every stop. Its sub-pixel
  spot in each image (:func:`detect_spot`) feeds a bundle adjustment
  (:func:`bundle_adjust`) that solves every camera's pose (rotation and
  centre) and intrinsics (focal length, principal point) and every wand
  position together. The stage's commanded positions enter as priors with
  the stage's repeatability as their standard deviation: they fix the dome
  frame (origin, orientation, scale) that image measurements alone cannot.
* **Lights**: a mirror ball of known centre and radius on the sample holder
  is imaged under each LED in turn. Each calibrated camera sees the LED's
  highlight; the pixel ray, reflected off the ball there, passes through the
  LED. :func:`locate_leds` intersects those rays (least squares, with a weak
  prior at the nominal position along the poorly constrained depth).

The result is a :class:`~pipeline.core.geometry.GeometricCalibration`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares

from ..core.capture_folder import CALIBRATION, MANIFEST, CaptureFolder, led_channel
from ..core.errors import InputError
from ..core.geometry import GeometricCalibration, PinholeCamera

CAMERA_PARAMETERS = 9  # rotation vector (3), centre (3), focal, cx, cy


# ------------------------------------------------------------------------------ spots
def detect_spot(image: np.ndarray, *, min_peak: float, radius: int = 4,
                valid: np.ndarray | None = None):
    """Sub-pixel centre of the one bright spot in an image, or ``None``.

    Parameters
    ----------
    image
        ``(H, W)`` linear image (e.g. merged radiance), background near 0.
    min_peak
        The brightest pixel must exceed this for a spot to count.
    radius
        Half size of the window around the brightest pixel whose
        background-subtracted intensities weigh the centroid; at least three
        times the spot's standard deviation for an unbiased centre.
    valid
        Optional ``(H, W)`` bool mask; a window touching an unusable pixel
        (saturated everywhere, missing) or the image border gives no spot.

    Returns
    -------
    ``(u, v)`` pixel coordinates (pixel centres at integer + 0.5) or ``None``.
    """
    image = np.asarray(image, np.float64)
    h, w = image.shape
    finite = np.where(np.isfinite(image), image, -np.inf)
    r, c = np.unravel_index(np.argmax(finite), image.shape)
    if not finite[r, c] > min_peak:
        return None
    if r < radius or c < radius or r >= h - radius or c >= w - radius:
        return None
    window = image[r - radius:r + radius + 1, c - radius:c + radius + 1]
    if valid is not None and not np.asarray(valid, bool)[
            r - radius:r + radius + 1, c - radius:c + radius + 1].all():
        return None
    if not np.isfinite(window).all():
        return None
    # The window's rim estimates the background under the spot.
    rim = np.concatenate([window[0], window[-1], window[1:-1, 0], window[1:-1, -1]])
    weight = np.clip(window - np.median(rim), 0.0, None)
    total = weight.sum()
    offsets = np.arange(-radius, radius + 1)
    du = (weight.sum(axis=0) * offsets).sum() / total
    dv = (weight.sum(axis=1) * offsets).sum() / total
    return float(c + 0.5 + du), float(r + 0.5 + dv)


# --------------------------------------------------------------------- rotations
def _skew(v: np.ndarray) -> np.ndarray:
    """``(..., 3)`` -> ``(..., 3, 3)`` cross-product matrices."""
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1),
                     np.stack([-y, x, z], -1)], -2)


def rotation_exp(omega: np.ndarray) -> np.ndarray:
    """Rodrigues: ``(..., 3)`` rotation vectors -> ``(..., 3, 3)`` rotation matrices."""
    omega = np.asarray(omega, np.float64)
    theta = np.linalg.norm(omega, axis=-1)[..., None, None]
    K = _skew(omega)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0, np.sin(safe) / safe)
    b = np.where(small, 0.5, (1 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * K + b * (K @ K)


def _left_jacobian(omega: np.ndarray) -> np.ndarray:
    """``J_l(omega)``: ``Exp(omega + d) = Exp(J_l d) Exp(omega)`` to first order."""
    theta = np.linalg.norm(omega, axis=-1)[..., None, None]
    K = _skew(omega)
    small = theta < 1e-6
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 0.5, (1 - np.cos(safe)) / safe**2)
    b = np.where(small, 1.0 / 6.0, (safe - np.sin(safe)) / safe**3)
    return np.eye(3) + a * K + b * (K @ K)


# ------------------------------------------------------------------ bundle adjustment
@dataclass
class BundleResult:
    """Outcome of :func:`bundle_adjust`.

    Attributes
    ----------
    cameras
        Calibrated cameras, in the order given.
    points
        ``(P, 3)`` adjusted wand positions.
    rms_px
        RMS reprojection error over all observations (pixels).
    camera_rms_px
        ``(C,)`` RMS per camera.
    observations
        ``(C,)`` observations used per camera.
    outliers
        Observations rejected as outliers (more than 5 robust standard deviations
        off after a robust first solve).
    """

    cameras: list[PinholeCamera]
    points: np.ndarray
    rms_px: float
    camera_rms_px: np.ndarray
    observations: np.ndarray
    outliers: int


def _unpack(x: np.ndarray, n_cams: int):
    cams = x[:n_cams * CAMERA_PARAMETERS].reshape(n_cams, CAMERA_PARAMETERS)
    return cams, x[n_cams * CAMERA_PARAMETERS:].reshape(-1, 3)


def _project(cams, points, R0, cam_idx, pt_idx):
    """Pixel coordinates of observations and what their Jacobian needs."""
    R = rotation_exp(cams[:, :3]) @ R0  # (C, 3, 3)
    Rc = R[cam_idx]
    Xc = np.einsum("nij,nj->ni", Rc, points[pt_idx] - cams[cam_idx, 3:6])
    z = Xc[:, 2]
    f = cams[cam_idx, 6]
    uv = f[:, None] * Xc[:, :2] / z[:, None] + cams[cam_idx, 7:9]
    return uv, Xc, Rc, f, z


def bundle_adjust(initial: list[PinholeCamera], observations: np.ndarray,
                  stage_positions: np.ndarray, *, pixel_sigma: float = 0.1,
                  stage_sigma_m: float = 2e-4) -> BundleResult:
    """Jointly refine camera poses, intrinsics and wand positions.

    Parameters
    ----------
    initial
        C cameras to start from (the nominal dome); their image sizes are kept.
    observations
        ``(C, P, 2)`` detected spot centres in pixels, NaN where camera c did
        not see wand position p.
    stage_positions
        ``(P, 3)`` commanded wand positions in the dome frame (metres).
    pixel_sigma
        Standard deviation of a spot centre (pixels).
    stage_sigma_m
        Repeatability of the stage (metres): the prior on each wand position.

    Returns
    -------
    BundleResult

    Raises
    ------
    InputError
        When a camera sees fewer than 6 wand positions (its 9 parameters
        are not determined).
    """
    obs = np.asarray(observations, np.float64)
    stage = np.asarray(stage_positions, np.float64)
    n_cams, n_pts = len(initial), stage.shape[0]
    if obs.shape != (n_cams, n_pts, 2):
        raise InputError(f"bundle adjustment: observations are {obs.shape}, expected "
                         f"({n_cams}, {n_pts}, 2)")
    seen = np.isfinite(obs).all(axis=-1)
    for c in np.flatnonzero(seen.sum(axis=1) < 6):
        raise InputError(f"bundle adjustment: camera {c} saw {seen[c].sum()} wand positions; "
                         "at least 6 are needed")
    R0 = np.stack([cam.rotation for cam in initial])
    x0 = np.concatenate([
        np.array([[0, 0, 0, *cam.center, cam.focal_px, *cam.principal] for cam in initial],
                 np.float64).ravel(), stage.ravel()])
    # A robust (soft L1) solve first, so that a gross mis-detection cannot drag its
    # camera away; then solve plainly without what lies over 5 robust deviations off,
    # re-admitting observations the plain solution fits (at most three rounds).
    result = _solve(x0, R0, obs, seen, stage, pixel_sigma, stage_sigma_m, loss="soft_l1")
    cam_idx, pt_idx = np.nonzero(seen)
    keep = None  # the final solution is always a plain (linear-loss) one
    for _ in range(3):
        cams, points = _unpack(result.x, n_cams)
        uv = _project(cams, points, R0, cam_idx, pt_idx)[0]
        err = np.linalg.norm(uv - obs[cam_idx, pt_idx], axis=-1)
        spread = 1.4826 * np.median(err)
        new_keep = np.zeros_like(seen)
        new_keep[cam_idx, pt_idx] = err <= max(5 * spread, 5 * pixel_sigma)
        if keep is not None and (new_keep == keep).all():
            break
        keep = new_keep
        for c in np.flatnonzero(keep.sum(axis=1) < 6):
            raise InputError(f"bundle adjustment: camera {c} keeps {keep[c].sum()} wand "
                             "positions after outlier rejection; at least 6 are needed")
        result = _solve(result.x, R0, obs, keep, stage, pixel_sigma, stage_sigma_m)
    cams, points = _unpack(result.x, n_cams)
    outliers = int(seen.sum() - keep.sum())
    cam_idx, pt_idx = np.nonzero(keep)
    uv = _project(cams, points, R0, cam_idx, pt_idx)[0]
    sq = np.sum((uv - obs[cam_idx, pt_idx]) ** 2, axis=-1)
    counts = np.bincount(cam_idx, minlength=n_cams)
    per_cam = np.sqrt(np.bincount(cam_idx, sq, minlength=n_cams) / np.maximum(counts, 1) / 2)
    R = rotation_exp(cams[:, :3]) @ R0
    calibrated = [PinholeCamera(cam.width, cam.height, float(p[6]), (float(p[7]), float(p[8])),
                                R[c], p[3:6].copy())
                  for c, (cam, p) in enumerate(zip(initial, cams, strict=True))]
    return BundleResult(calibrated, points, float(np.sqrt(sq.mean() / 2)), per_cam, counts,
                        outliers)


def _solve(x0, R0, obs, keep, stage, pixel_sigma, stage_sigma, loss="linear"):
    n_cams = R0.shape[0]
    n_pts = stage.shape[0]
    cam_idx, pt_idx = np.nonzero(keep)
    n_obs = cam_idx.size
    n_cam_par = n_cams * CAMERA_PARAMETERS
    target = obs[cam_idx, pt_idx]

    def residuals(x):
        cams, points = _unpack(x, n_cams)
        uv = _project(cams, points, R0, cam_idx, pt_idx)[0]
        return np.concatenate([((uv - target) / pixel_sigma).ravel(),
                               ((points - stage) / stage_sigma).ravel()])

    # Sparsity: each observation's 2 rows touch its camera's 9 and its point's 3 columns.
    obs_rows = np.repeat(np.arange(2 * n_obs).reshape(n_obs, 2, 1), 12, axis=2)
    obs_cols = np.concatenate([cam_idx[:, None] * CAMERA_PARAMETERS + np.arange(9),
                               n_cam_par + pt_idx[:, None] * 3 + np.arange(3)], axis=1)
    obs_cols = np.broadcast_to(obs_cols[:, None, :], (n_obs, 2, 12))
    prior_rows = 2 * n_obs + np.arange(3 * n_pts)
    prior_cols = n_cam_par + np.arange(3 * n_pts)
    rows = np.concatenate([obs_rows.ravel(), prior_rows])
    cols = np.concatenate([obs_cols.ravel(), prior_cols])
    shape = (2 * n_obs + 3 * n_pts, x0.size)

    def jacobian(x):
        cams, points = _unpack(x, n_cams)
        _, Xc, Rc, f, z = _project(cams, points, R0, cam_idx, pt_idx)
        # d(u, v)/d(camera-frame point): f / z [[1, 0, -x/z], [0, 1, -y/z]]
        dP = np.zeros((n_obs, 2, 3))
        dP[:, 0, 0] = dP[:, 1, 1] = f / z
        dP[:, :, 2] = -f[:, None] * Xc[:, :2] / z[:, None] ** 2
        d_omega = -dP @ _skew(Xc) @ _left_jacobian(cams[cam_idx, :3])
        d_point = dP @ Rc
        block = np.empty((n_obs, 2, 12))
        block[:, :, 0:3] = d_omega
        block[:, :, 3:6] = -d_point
        block[:, :, 6] = Xc[:, :2] / z[:, None]
        block[:, :, 7:9] = np.eye(2)
        block[:, :, 9:12] = d_point
        values = np.concatenate([(block / pixel_sigma).ravel(),
                                 np.full(3 * n_pts, 1.0 / stage_sigma)])
        return sp.csr_matrix((values, (rows, cols)), shape=shape)

    return least_squares(residuals, x0, jac=jacobian, method="trf", tr_solver="lsmr",
                         x_scale="jac", loss=loss, f_scale=3.0, xtol=1e-12, ftol=1e-12,
                         gtol=1e-10, max_nfev=100)


# ------------------------------------------------------------------------- lights
@dataclass(frozen=True)
class MirrorBall:
    """A mirror sphere on the sample holder, of known centre and radius (metres)."""

    center: tuple[float, float, float]
    radius_m: float

    def __post_init__(self) -> None:
        if not self.radius_m > 0:
            raise InputError(f"mirror ball: radius must be positive, got {self.radius_m}")

    def highlight_points(self, eye: np.ndarray, lights: np.ndarray, iterations: int = 30):
        """Where a point light reflects towards an eye: ``(..., 3)`` surface points.

        Solves the reflection law on the sphere (the surface normal bisects the
        directions to ``eye`` and to the light) by fixed-point iteration, which
        contracts by about radius / distance per step.
        """
        s = np.asarray(self.center, np.float64)
        eye, lights = np.asarray(eye, np.float64), np.asarray(lights, np.float64)

        def unit(v):
            return v / np.linalg.norm(v, axis=-1, keepdims=True)

        n = unit(unit(eye - s) + unit(lights - s))
        for _ in range(iterations):
            x = s + self.radius_m * n
            n = unit(unit(eye - x) + unit(lights - x))
        return s + self.radius_m * n

    def reflected_rays(self, camera: PinholeCamera, uv: np.ndarray):
        """Pixel rays of ``(N, 2)`` highlight positions reflected off the ball.

        Returns
        -------
        (origins, directions, ok) : ``(N, 3)``, ``(N, 3)`` unit, ``(N,)`` bool
        (False where the ray misses the ball).
        """
        d = camera.rays(np.asarray(uv, np.float64).reshape(-1, 2))
        oc = camera.center - np.asarray(self.center)
        b = d @ oc
        disc = b**2 - (oc @ oc - self.radius_m**2)
        ok = disc > 0
        t = -b - np.sqrt(np.where(ok, disc, 0.0))
        x = camera.center + t[:, None] * d
        n = (x - np.asarray(self.center)) / self.radius_m
        r = d - 2 * np.sum(d * n, axis=-1, keepdims=True) * n
        return x, r, ok


@dataclass
class LightResult:
    """Outcome of :func:`locate_leds`.

    Attributes
    ----------
    positions
        ``(L, 3)`` LED positions; the nominal one where an LED was not located.
    located
        ``(L,)`` bool, seen by at least two cameras.
    views
        ``(L,)`` cameras that saw each LED.
    ray_rms_m
        ``(L,)`` RMS distance of its reflected rays from the solution (metres).
    """

    positions: np.ndarray
    located: np.ndarray
    views: np.ndarray
    ray_rms_m: np.ndarray


def locate_leds(cameras: list[PinholeCamera], highlights: np.ndarray, ball: MirrorBall,
                nominal: np.ndarray, *, prior_sigma_m: float = 0.01,
                ray_sigma_m: float = 2e-4) -> LightResult:
    """Intersect the reflected highlight rays of every LED.

    Parameters
    ----------
    cameras
        C calibrated cameras.
    highlights
        ``(C, L, 2)`` highlight centres in pixels, NaN where not seen.
    nominal
        ``(L, 3)`` nominal LED positions: the weak prior that fixes the
        position along the rays, which leave a small ball nearly parallel.
    prior_sigma_m, ray_sigma_m
        Standard deviations of the prior and of a ray's lateral position at
        the LED.
    """
    hl = np.asarray(highlights, np.float64)
    nominal = np.asarray(nominal, np.float64)
    n_leds = nominal.shape[0]
    if hl.shape != (len(cameras), n_leds, 2):
        raise InputError(f"light calibration: highlights are {hl.shape}, expected "
                         f"({len(cameras)}, {n_leds}, 2)")
    # Normal equations of "distance to each ray" plus the prior, summed per LED.
    A = np.broadcast_to(np.eye(3) / prior_sigma_m**2, (n_leds, 3, 3)).copy()
    b = nominal / prior_sigma_m**2
    views = np.zeros(n_leds, int)
    rays = []
    for c, cam in enumerate(cameras):
        seen = np.isfinite(hl[c]).all(axis=-1)
        leds = np.flatnonzero(seen)
        origin, direction, ok = ball.reflected_rays(cam, hl[c, leds])
        leds, origin, direction = leds[ok], origin[ok], direction[ok]
        P = (np.eye(3) - direction[:, :, None] * direction[:, None, :]) / ray_sigma_m**2
        np.add.at(A, leds, P)
        np.add.at(b, leds, np.einsum("nij,nj->ni", P, origin))
        np.add.at(views, leds, 1)
        rays.append((leds, origin, direction))
    positions = np.linalg.solve(A, b[..., None])[..., 0]
    located = views >= 2
    positions = np.where(located[:, None], positions, nominal)
    sq = np.zeros(n_leds)
    for leds, origin, direction in rays:
        off = positions[leds] - origin
        off -= np.sum(off * direction, axis=-1, keepdims=True) * direction
        np.add.at(sq, leds, np.sum(off**2, axis=-1))
    rms = np.where(views > 0, np.sqrt(sq / np.maximum(views, 1)), np.nan)
    return LightResult(positions, located, views, rms)


# ------------------------------------------------------------------ capture folders
def _noise_floor(image: np.ndarray) -> float:
    """Robust standard deviation of an image's mostly dark background."""
    finite = image[np.isfinite(image)]
    if finite.size == 0:
        return np.inf
    return float(1.4826 * np.median(np.abs(finite - np.median(finite))))


def _detect_all(images: dict[str, np.ndarray], names: list[str], *, snr: float) -> np.ndarray:
    out = np.full((len(names), 2), np.nan)
    for k, name in enumerate(names):
        image = images.get(name)
        if image is None:
            continue
        image = np.asarray(image, np.float64)
        found = detect_spot(image, min_peak=snr * max(_noise_floor(image), 1e-12),
                            valid=np.isfinite(image))
        if found is not None:
            out[k] = found
    return out


def calibrate_capture(path: str | os.PathLike, *, snr: float = 20.0) -> GeometricCalibration:
    """Geometric calibration from the calibration units of a capture folder.

    Detects the wand spot in every camera at every stage position, bundle
    adjusts, then locates the LEDs from the mirror-ball highlights seen by the
    calibrated cameras. Without a wand unit the cameras stay nominal; without
    a mirror-ball unit the LEDs do (the report says so).

    Parameters
    ----------
    snr
        A spot's peak must exceed this many background noise deviations.
    """
    folder = CaptureFolder(path)
    plan = folder.plan
    cams = folder.camera_indices
    nominal = folder.nominal_cameras()
    dome = folder.manifest.get("dome", {})
    try:
        nominal_leds = np.asarray(dome["leds"], np.float64).reshape(-1, 3)
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{folder.path / MANIFEST}: no dome LED positions") from None
    report: dict = {}
    cameras = nominal
    if plan.get("wand"):
        stage = np.asarray(plan["wand"], np.float64)
        names = [f"pos{p:03d}" for p in range(len(stage))]
        obs = np.stack([_detect_all(folder.images("calibration/wand", c), names, snr=snr)
                        for c in cams])
        result = bundle_adjust(nominal, obs, stage)
        cameras = result.cameras
        report["cameras"] = {
            "rms_reprojection_px": result.rms_px,
            "camera_rms_px": result.camera_rms_px.round(5).tolist(),
            "observations": result.observations.tolist(), "outliers": result.outliers,
            "wand_positions": len(stage)}
    else:
        report["cameras"] = "nominal (no wand capture)"
    leds = nominal_leds.copy()
    located = np.zeros(len(leds), bool)
    ball = plan.get("mirror_ball")
    if ball is not None:
        used = [int(i) for i in plan["leds"]]
        names = [led_channel(i) for i in used]
        highlights = np.stack([_detect_all(folder.images("calibration/mirror_ball", c), names,
                                           snr=snr) for c in cams])
        lights = locate_leds(cameras, highlights,
                             MirrorBall(tuple(ball["center"]), float(ball["radius_m"])),
                             nominal_leds[used])
        leds[used] = lights.positions
        located[used] = lights.located
        report["leds"] = {
            "located": int(lights.located.sum()), "of": len(used),
            "views": lights.views.tolist(),
            "max_ray_rms_mm": float(np.nanmax(lights.ray_rms_m) * 1e3)
            if np.isfinite(lights.ray_rms_m).any() else None}
    else:
        report["leds"] = "nominal (no mirror-ball capture)"
    calibration = GeometricCalibration(list(cameras), leds, located, report)
    calibration.write(folder.path / CALIBRATION)
    return calibration
