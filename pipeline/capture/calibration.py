"""Geometric calibration of the dome (paper section 4.1).

Three captures calibrate the geometry:

* **Lenses and intrinsics**: a ChArUco board (:mod:`~pipeline.capture.board`) is
  put in some 25 poses and imaged by every camera. Its corners
  (:func:`~pipeline.capture.board.detect_corners`) calibrate each camera's
  focal length, principal point and lens distortion on its own (OpenCV's
  ``calibrateCamera``), which starts the joint solve below.
* **Cameras**: a small LED on a positioning stage is moved through the
  working volume and imaged by every camera at every stop. Its sub-pixel
  spot in each image (:func:`detect_spot`: a background-subtracted centroid,
  0.013 px RMS on a 1-pixel PSF where OpenCV's blob centroid is 0.09 px and its
  moments 0.017 px, ``benchmarks/bench_calibration.py``) and the board's
  corners feed a bundle adjustment (:func:`bundle_adjust`) that solves every
  camera's pose (rotation and centre), intrinsics and lens, every wand
  position and every board pose together. The stage's commanded positions
  enter as priors with the stage's repeatability as their standard deviation:
  they fix the dome frame (origin, orientation, scale) that image measurements
  alone cannot; the board's known squares tie each pose's views together.
* **Lights**: a mirror ball of known centre and radius on the sample holder
  is imaged under each LED in turn. Each calibrated camera sees the LED's
  highlight; the pixel ray (through the lens), reflected off the ball there,
  passes through the LED. :func:`locate_leds` intersects those rays (least
  squares, with a weak prior at the nominal position along the poorly
  constrained depth).

The result is a :class:`~pipeline.core.geometry.GeometricCalibration`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from ..core.capture_folder import CALIBRATION, MANIFEST, CaptureFolder, led_channel
from ..core.errors import InputError
from ..core.geometry import (
    GeometricCalibration,
    PinholeCamera,
    distort,
    distortion_jacobian,
    left_jacobian,
    rotation_exp,
    skew,
)
from .dome import STAGE_REPEATABILITY_M, stage_repeatability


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


# ------------------------------------------------------------------ bundle adjustment
@dataclass
class BoardViews:
    """A ChArUco board's corners as the cameras saw it, for :func:`bundle_adjust`.

    Attributes
    ----------
    corners
        ``(K, 3)`` the board's corners in board coordinates (:attr:`BoardSpec.corners`).
    observations
        ``(C, B, K, 2)`` pixel coordinates of corner k of pose b in camera c, NaN
        where not found.
    poses
        B :class:`~pipeline.capture.board.BoardPose` to start from (in the dome frame).
    """

    corners: np.ndarray
    observations: np.ndarray
    poses: list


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
        RMS reprojection error over all observations (pixels, per coordinate).
    camera_rms_px
        ``(C,)`` RMS per camera.
    observations
        ``(C,)`` observations used per camera (wand positions and board corners).
    outliers
        Observations rejected as outliers (more than 5 robust standard deviations
        of their kind off after a robust first solve).
    wand_rms_px, board_rms_px
        RMS of each kind of observation (NaN without any).
    board_poses
        The B adjusted board poses (``None`` where no camera kept a corner of it).
    pixel_sigma
        ``{"wand": s, "board": s}``: each kind's standard deviation (pixels) as the
        final solve weighed it, from its robust spread.
    """

    cameras: list[PinholeCamera]
    points: np.ndarray
    rms_px: float
    camera_rms_px: np.ndarray
    observations: np.ndarray
    outliers: int
    wand_rms_px: float = float("nan")
    board_rms_px: float = float("nan")
    board_poses: list = field(default_factory=list)
    pixel_sigma: dict = field(default_factory=dict)


#: A camera's parameters: rotation increment (3), centre (3), focal, cx, cy, then its
#: lens's k1, k2, p1, p2 (k3, not determined at these fields of view, stays as given).
CAMERA_PARAMETERS = 13
_LENS = slice(9, 13)
_MIN_SIGMA_PX = 1e-3


class _Problem:
    """The observations of one bundle adjustment and their residuals' Jacobian.

    Unknowns: every camera's :data:`CAMERA_PARAMETERS` (of which ``free`` are solved),
    every wand point (3) and every board pose (rotation increment 3, translation 3).
    Residuals: wand and board observations in pixels over their sigma, then the
    stage prior on every wand point.
    """

    def __init__(self, initial, wand_obs, stage, board, keep_wand, keep_board, free,
                 sigma_wand, sigma_board, stage_sigma):
        self.n_cams, self.n_pts = len(initial), stage.shape[0]
        self.keep_wand, self.keep_board = keep_wand, keep_board
        self.R0 = np.stack([cam.rotation for cam in initial])
        self.k3 = np.array([cam.distortion[4] for cam in initial])
        self.free = free
        self.stage, self.stage_sigma = stage, stage_sigma
        self.w_cam, self.w_pt = np.nonzero(keep_wand)
        self.w_target = wand_obs[self.w_cam, self.w_pt]
        if board is not None:
            self.b_cam, self.b_pose, self.b_corner = np.nonzero(keep_board)
            self.b_target = board.observations[self.b_cam, self.b_pose, self.b_corner]
            self.b_local = board.corners[self.b_corner]
            self.Rb0 = np.stack([p.rotation for p in board.poses])
            self.n_poses = len(board.poses)
        else:
            self.b_cam = self.b_pose = self.b_corner = np.zeros(0, np.intp)
            self.b_target, self.b_local = np.zeros((0, 2)), np.zeros((0, 3))
            self.Rb0, self.n_poses = np.zeros((0, 3, 3)), 0
        self.sigma = np.concatenate([np.full(self.w_cam.size, sigma_wand),
                                     np.full(self.b_cam.size, sigma_board)])
        n_free = int(free.sum())
        self.n_cam_par = self.n_cams * n_free
        self.pt0 = self.n_cam_par
        self.pose0 = self.pt0 + 3 * self.n_pts
        self.size = self.pose0 + 6 * self.n_poses
        self._sparsity(n_free)

    # The full camera block from the solved parameters (fixed ones from the start).
    def pack(self, cams_full, points, poses6):
        return np.concatenate([cams_full[:, self.free].ravel(), points.ravel(),
                               poses6.ravel()])

    def unpack(self, x, cams_start):
        cams = cams_start.copy()
        cams[:, self.free] = x[:self.n_cam_par].reshape(self.n_cams, -1)
        points = x[self.pt0:self.pose0].reshape(-1, 3)
        poses6 = x[self.pose0:].reshape(-1, 6)
        return cams, points, poses6

    def _world(self, points, poses6):
        """Dome-frame points of every observation: wand points, then board corners."""
        Rb = rotation_exp(poses6[:, :3]) @ self.Rb0
        corner = np.einsum("nij,nj->ni", Rb[self.b_pose], self.b_local)
        return np.concatenate([points[self.w_pt], corner + poses6[self.b_pose, 3:]]), \
            corner, Rb

    def project(self, cams, points, poses6, jacobian=False):
        cam_idx = np.concatenate([self.w_cam, self.b_cam])
        X, corner, _ = self._world(points, poses6)
        R = rotation_exp(cams[:, :3]) @ self.R0
        Rc = R[cam_idx]
        Xc = np.einsum("nij,nj->ni", Rc, X - cams[cam_idx, 3:6])
        z = Xc[:, 2]
        xy = Xc[:, :2] / z[:, None]
        p = cams[cam_idx]
        lens = np.column_stack([p[:, _LENS], self.k3[cam_idx]]).T  # a lens per observation
        xd = distort(xy, lens)
        f = p[:, 6]
        uv = f[:, None] * xd + p[:, 7:9]
        if not jacobian:
            return uv
        # d(u, v) / d(camera-frame point): f J_lens [[1/z, 0, -x/z], [0, 1/z, -y/z]].
        d_xy = np.zeros((cam_idx.size, 2, 3))
        d_xy[:, 0, 0] = d_xy[:, 1, 1] = 1 / z
        d_xy[:, :, 2] = -xy / z[:, None]
        dP = f[:, None, None] * distortion_jacobian(xy, lens) @ d_xy
        d_point = dP @ Rc
        block = np.empty((cam_idx.size, 2, CAMERA_PARAMETERS))
        block[:, :, 0:3] = -dP @ skew(Xc) @ left_jacobian(p[:, :3])
        block[:, :, 3:6] = -d_point
        block[:, :, 6] = xd
        block[:, :, 7:9] = np.eye(2)
        # d(u, v) / d(k1, k2, p1, p2): f times the lens polynomial's terms.
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        block[:, 0, 9] = f * x * r2
        block[:, 1, 9] = f * y * r2
        block[:, 0, 10] = f * x * r2 * r2
        block[:, 1, 10] = f * y * r2 * r2
        block[:, 0, 11] = f * 2 * x * y
        block[:, 1, 11] = f * (r2 + 2 * y * y)
        block[:, 0, 12] = f * (r2 + 2 * x * x)
        block[:, 1, 12] = f * 2 * x * y
        nw = self.w_cam.size
        d_pose = np.empty((self.b_cam.size, 2, 6))
        d_pose[:, :, :3] = -d_point[nw:] @ skew(corner) @ left_jacobian(
            poses6[self.b_pose, :3])
        d_pose[:, :, 3:] = d_point[nw:]
        return uv, block[:, :, self.free], d_point[:nw], d_pose

    def _sparsity(self, n_free):
        n_w, n_b = self.w_cam.size, self.b_cam.size
        rows_w = np.repeat(np.arange(2 * n_w).reshape(n_w, 2, 1), n_free + 3, axis=2)
        cols_w = np.concatenate([self.w_cam[:, None] * n_free + np.arange(n_free),
                                 self.pt0 + self.w_pt[:, None] * 3 + np.arange(3)], axis=1)
        rows_b = 2 * n_w + np.repeat(np.arange(2 * n_b).reshape(n_b, 2, 1), n_free + 6, axis=2)
        cols_b = np.concatenate([self.b_cam[:, None] * n_free + np.arange(n_free),
                                 self.pose0 + self.b_pose[:, None] * 6 + np.arange(6)], axis=1)
        n_obs_rows = 2 * (n_w + n_b)
        self.rows = np.concatenate([rows_w.ravel(), rows_b.ravel(),
                                    n_obs_rows + np.arange(3 * self.n_pts)])
        self.cols = np.concatenate([np.broadcast_to(cols_w[:, None], (n_w, 2, n_free + 3))
                                    .ravel(),
                                    np.broadcast_to(cols_b[:, None], (n_b, 2, n_free + 6))
                                    .ravel(), self.pt0 + np.arange(3 * self.n_pts)])
        self.shape = (n_obs_rows + 3 * self.n_pts, self.size)

    def residuals(self, x, cams_start):
        cams, points, poses6 = self.unpack(x, cams_start)
        uv = self.project(cams, points, poses6)
        target = np.concatenate([self.w_target, self.b_target])
        return np.concatenate([((uv - target) / self.sigma[:, None]).ravel(),
                               ((points - self.stage) / self.stage_sigma).ravel()])

    def jacobian(self, x, cams_start):
        cams, points, poses6 = self.unpack(x, cams_start)
        _, d_cam, d_wand, d_pose = self.project(cams, points, poses6, jacobian=True)
        nw = self.w_cam.size
        s = self.sigma[:, None, None]
        wand = np.concatenate([d_cam[:nw], d_wand], axis=2) / s[:nw]
        board = np.concatenate([d_cam[nw:], d_pose], axis=2) / s[nw:]
        values = np.concatenate([wand.ravel(), board.ravel(),
                                 np.full(3 * self.n_pts, 1.0 / self.stage_sigma)])
        return sp.csr_matrix((values, (self.rows, self.cols)), shape=self.shape)


def levenberg_marquardt(residuals, jacobian, x0: np.ndarray, *, loss: str = "linear",
                        f_scale: float = 3.0, max_iterations: int = 200,
                        ftol: float = 1e-12) -> np.ndarray:
    """Minimize a sum of squared (or robustly weighed) residuals by Levenberg-Marquardt.

    Each step solves the damped normal equations ``(JᵀWJ + λ diag(JᵀWJ)) δ = -JᵀWr``
    densely: a dome's bundle adjustment has about a thousand unknowns (16 cameras, 216
    wand points, 25 board poses), whose normal matrix a Cholesky factorization solves
    in milliseconds, exactly. (scipy's ``least_squares`` with its iterative ``lsmr``
    inner solver stopped at its evaluation limit, short of the minimum, on these
    problems: the stage's tight prior and the board's free poses make them stiff.)

    Parameters
    ----------
    residuals, jacobian
        ``x -> (M,)`` residuals (already over their standard deviations) and
        ``x -> (M, N)`` their Jacobian (a scipy sparse matrix or an array).
    x0
        ``(N,)`` start.
    loss
        ``"linear"`` (least squares) or ``"soft_l1"``: ``ρ(s) = 2 c² (√(1 + s/c²) - 1)``
        of each squared residual ``s``, with ``c = f_scale``, minimized by reweighting
        (each residual weighed by ``ρ'``, which the cost's gradient is).
    max_iterations, ftol
        At most this many accepted steps; stop when a step lowers the cost by less
        than ``ftol`` of it.

    Returns
    -------
    ``(N,)`` the minimizer.
    """
    if loss not in ("linear", "soft_l1"):
        raise ValueError(f"levenberg_marquardt: unknown loss {loss!r}")

    def cost(r):
        if loss == "linear":
            return 0.5 * float(r @ r)
        return float(np.sum(f_scale**2 * (np.sqrt(1 + (r / f_scale) ** 2) - 1)))

    x = np.asarray(x0, np.float64).copy()
    r = residuals(x)
    current = cost(r)
    damping = 1e-3
    for _ in range(max_iterations):
        J = jacobian(x)
        if loss == "linear":
            WJ = J
        else:
            weight = 1 / np.sqrt(1 + (r / f_scale) ** 2)
            WJ = sp.diags(weight) @ J if sp.issparse(J) else weight[:, None] * J
        A = J.T @ WJ
        A = A.toarray() if sp.issparse(A) else np.asarray(A)
        g = np.asarray(WJ.T @ r).ravel()
        scale = np.maximum(np.diag(A), 1e-12 * max(np.diag(A).max(), 1e-300))
        while True:
            if damping > 1e16:
                return x  # no step lowers the cost: x is the minimum to machine precision
            try:
                step = -scipy.linalg.cho_solve(
                    scipy.linalg.cho_factor(A + damping * np.diag(scale)), g)
            except np.linalg.LinAlgError:
                damping *= 10
                continue
            r_new = residuals(x + step)
            trial = cost(r_new)
            if np.isfinite(trial) and trial <= current:
                break
            damping *= 10
        x, r = x + step, r_new
        decrease, current = current - trial, trial
        damping = max(damping / 10, 1e-12)
        if decrease <= ftol * current:
            break
    return x


def bundle_adjust(initial: list[PinholeCamera], observations: np.ndarray,
                  stage_positions: np.ndarray, *, board: BoardViews | None = None,
                  distortion: bool = True, pixel_sigma: float = 0.1,
                  stage_sigma_m: float = STAGE_REPEATABILITY_M) -> BundleResult:
    """Jointly refine camera poses, intrinsics, lenses, wand positions and board poses.

    Parameters
    ----------
    initial
        C cameras to start from (the nominal dome, or each camera's own calibration);
        their image sizes are kept.
    observations
        ``(C, P, 2)`` detected wand spot centres in pixels, NaN where camera c did
        not see wand position p.
    stage_positions
        ``(P, 3)`` commanded wand positions in the dome frame (metres): their prior
        fixes the dome frame (origin, orientation, scale).
    board
        The ChArUco board's corners, seen from several poses (each pose's 6 degrees
        of freedom are solved with the cameras; the board's known geometry ties the
        cameras' views of it together).
    distortion
        Solve each lens's k1, k2, p1 and p2 (else they stay as given: a pinhole
        model when they start at 0).
    pixel_sigma
        Standard deviation of an observation (pixels) for the first, robust solve;
        the final one weighs each kind (wand spots, board corners) by its own robust
        spread.
    stage_sigma_m
        Repeatability of the stage (metres, one standard deviation): the prior on
        each wand position.

    Returns
    -------
    BundleResult

    Raises
    ------
    InputError
        When a camera has fewer than 8 observations (its parameters are not
        determined).
    """
    wand = np.asarray(observations, np.float64)
    stage = np.asarray(stage_positions, np.float64)
    n_cams, n_pts = len(initial), stage.shape[0]
    if wand.shape != (n_cams, n_pts, 2):
        raise InputError(f"bundle adjustment: observations are {wand.shape}, expected "
                         f"({n_cams}, {n_pts}, 2)")
    seen_w = np.isfinite(wand).all(axis=-1)
    if board is not None:
        shape = (n_cams, len(board.poses), len(board.corners), 2)
        if board.observations.shape != shape:
            raise InputError(f"bundle adjustment: board observations are "
                             f"{board.observations.shape}, expected {shape}")
        seen_b = np.isfinite(board.observations).all(axis=-1)
    else:
        seen_b = np.zeros((n_cams, 0, 0), bool)
    _enough(seen_w, seen_b, "")
    free = np.ones(CAMERA_PARAMETERS, bool)
    free[_LENS] = distortion
    cams0 = np.array([[0, 0, 0, *cam.center, cam.focal_px, *cam.principal,
                       *cam.distortion[:4]] for cam in initial], np.float64)
    poses0 = np.zeros((0 if board is None else len(board.poses), 6))
    if board is not None:
        poses0[:, 3:] = [p.translation for p in board.poses]

    def solve(x0, keep_w, keep_b, sigma_w, sigma_b, loss):
        problem = _Problem(initial, wand, stage, board, keep_w, keep_b, free, sigma_w,
                           sigma_b, stage_sigma_m)
        x = levenberg_marquardt(lambda x: problem.residuals(x, cams0),
                                lambda x: problem.jacobian(x, cams0), x0, loss=loss)
        return problem, x

    # A robust (soft L1) solve first, so that a gross mis-detection cannot drag its
    # camera away; then plain solves without what lies over 5 robust deviations of
    # its kind off, each kind weighed by its spread (the wand's spots are found to a
    # few thousandths of a pixel, a small board's corners to a tenth), re-admitting
    # observations the plain solution fits (at most six rounds).
    x = np.concatenate([cams0[:, free].ravel(), stage.ravel(), poses0.ravel()])
    everything = _Problem(initial, wand, stage, board, seen_w, seen_b, free, pixel_sigma,
                          pixel_sigma, stage_sigma_m)
    problem, x = solve(x, seen_w, seen_b, pixel_sigma, pixel_sigma, "soft_l1")
    keep = None
    sigma = {"wand": pixel_sigma, "board": pixel_sigma}
    for _ in range(6):
        err_w, err_b = _errors(problem, x, cams0, everything)
        new_keep, new_sigma = [], {}
        for kind, seen, err in (("wand", seen_w, err_w), ("board", seen_b, err_b)):
            spread = np.median(err[seen]) / 1.1774 if seen.any() else pixel_sigma
            new_sigma[kind] = max(float(spread), _MIN_SIGMA_PX)
            new_keep.append(seen & (err <= 5 * new_sigma[kind]))
        # Done when the solution's own spreads are those it was weighed with (to 5%)
        # and it keeps what it kept: the weights then agree with the residuals.
        if keep is not None and all((a == b).all() for a, b in zip(new_keep, keep,
                                                                   strict=True)) \
                and all(abs(new_sigma[k] / sigma[k] - 1) < 0.05 for k in sigma):
            break
        keep, sigma = new_keep, new_sigma
        _enough(*keep, " after outlier rejection")
        problem, x = solve(x, *keep, sigma["wand"], sigma["board"], "linear")
    cams, points, poses6 = problem.unpack(x, cams0)
    uv = problem.project(cams, points, poses6)
    target = np.concatenate([problem.w_target, problem.b_target])
    sq = np.sum((uv - target) ** 2, axis=-1)
    cam_idx = np.concatenate([problem.w_cam, problem.b_cam])
    counts = np.bincount(cam_idx, minlength=n_cams)
    per_cam = np.sqrt(np.bincount(cam_idx, sq, minlength=n_cams) / np.maximum(counts, 1) / 2)
    nw = problem.w_cam.size
    R = rotation_exp(cams[:, :3]) @ problem.R0
    calibrated = [PinholeCamera(cam.width, cam.height, float(p[6]), (float(p[7]), float(p[8])),
                                R[c], p[3:6].copy(),
                                (*(float(k) for k in p[_LENS]), float(cam.distortion[4])))
                  for c, (cam, p) in enumerate(zip(initial, cams, strict=True))]
    poses = []
    if board is not None:
        from .board import BoardPose

        Rb = rotation_exp(poses6[:, :3]) @ problem.Rb0
        used = np.zeros(len(board.poses), bool)
        used[problem.b_pose] = True
        poses = [BoardPose(Rb[b], poses6[b, 3:].copy()) if used[b] else None
                 for b in range(len(board.poses))]
    outliers = int(seen_w.sum() + seen_b.sum() - keep[0].sum() - keep[1].sum())

    def rms(part):
        return float(np.sqrt(part.mean() / 2)) if part.size else float("nan")

    return BundleResult(calibrated, points, rms(sq), per_cam, counts, outliers,
                        rms(sq[:nw]), rms(sq[nw:]), poses, sigma)


def _enough(seen_w: np.ndarray, seen_b: np.ndarray, when: str) -> None:
    """Refuse a camera with too few observations to determine its parameters."""
    n_w = seen_w.sum(axis=1)
    n_b = seen_b.reshape(len(seen_w), -1).sum(axis=1) if seen_b.size else np.zeros_like(n_w)
    for c in np.flatnonzero(n_w + n_b < 8):
        raise InputError(f"bundle adjustment: camera {c} keeps {n_w[c]} wand positions and "
                         f"{n_b[c]} board corners{when}; at least 8 observations are needed")


def _errors(problem: _Problem, x, cams0, seen: _Problem):
    """Reprojection error (pixels) of every observation ``seen`` holds (a problem of the
    same unknowns over all that was seen), at ``problem``'s solution ``x``; ``(C, P)``
    and ``(C, B, K)``, NaN where nothing was seen."""
    cams, points, poses6 = problem.unpack(x, cams0)
    uv = seen.project(cams, points, poses6)
    err = np.linalg.norm(uv - np.concatenate([seen.w_target, seen.b_target]), axis=-1)
    nw = seen.w_cam.size
    err_w = np.full(seen.keep_wand.shape, np.nan)
    err_w[seen.w_cam, seen.w_pt] = err[:nw]
    err_b = np.full(seen.keep_board.shape, np.nan)
    err_b[seen.b_cam, seen.b_pose, seen.b_corner] = err[nw:]
    return err_w, err_b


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
def _board_views(folder: CaptureFolder, nominal: list[PinholeCamera], cams: list[int],
                 distortion: bool):
    """The board's corners in every camera and pose, each camera's own calibration from
    them (OpenCV's ``calibrateCamera``: its intrinsics and lens, at its nominal pose)
    and the board's poses in the dome frame as the nominal cameras place them.

    Returns ``(cameras, views, report)``; ``views`` is ``None`` when no pose was seen
    (a missing unit, an unlit board), and a camera with fewer than 3 views of 6
    corners or more keeps its nominal intrinsics and a pinhole lens.
    """
    import cv2

    from .board import BoardPose, BoardSpec, detect_corners

    plan = folder.plan
    spec = BoardSpec.from_dict(plan["board"], f"{folder.path / MANIFEST}: plan.board")
    n_poses = len(plan["board_poses"])
    names = [f"pose{p:03d}" for p in range(n_poses)]
    obs = np.full((len(cams), n_poses, len(spec.corners), 2), np.nan)
    for ci, c in enumerate(cams):
        images = folder.images("calibration/board", c)
        for b, name in enumerate(names):
            if name in images:
                found = detect_corners(images[name], spec)
                if found is not None:
                    obs[ci, b, found[0]] = found[1]
    seen = np.isfinite(obs).all(-1)
    cameras, per_camera = [], []
    # Board-to-camera poses of each view, for the board's starting poses.
    view_poses: dict[int, list[tuple[int, np.ndarray, np.ndarray, int]]] = {}
    flags = cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_FIX_K3
    if not distortion:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2
    for ci, cam in enumerate(nominal):
        views = [b for b in range(n_poses) if seen[ci, b].sum() >= 6]
        if len(views) < 3:
            cameras.append(cam)
            per_camera.append({"views": len(views), "rms_px": None})
            continue
        object_points = [spec.corners[seen[ci, b]].astype(np.float32) for b in views]
        # OpenCV's pixel centres are at integers, ours at integer + 0.5.
        image_points = [(obs[ci, b, seen[ci, b]] - 0.5).astype(np.float32) for b in views]
        K = np.array([[cam.focal_px, 0, cam.principal[0] - 0.5],
                      [0, cam.focal_px, cam.principal[1] - 0.5], [0, 0, 1]])
        rms, K, lens, rvecs, tvecs = cv2.calibrateCamera(
            object_points, image_points, (cam.width, cam.height), K, np.zeros(5),
            flags=flags)
        lens = np.ravel(lens)
        cameras.append(PinholeCamera(cam.width, cam.height, float(K[0, 0]),
                                     (float(K[0, 2]) + 0.5, float(K[1, 2]) + 0.5),
                                     cam.rotation, cam.center,
                                     tuple(float(k) for k in lens[:5])))
        per_camera.append({"views": len(views), "corners": int(seen[ci, views].sum()),
                           "rms_px": round(float(rms), 5)})
        for b, rvec, tvec in zip(views, rvecs, tvecs, strict=True):
            view_poses.setdefault(b, []).append(
                (int(seen[ci, b].sum()), cv2.Rodrigues(rvec)[0], np.ravel(tvec), ci))
    used = sorted(view_poses)
    report = {"poses": n_poses, "poses_seen": len(used), "squares": list(spec.squares),
              "calibrate_camera": per_camera}
    if not used:
        return cameras, None, report
    poses = []
    for b in used:
        # The board where the camera that saw most of it puts it, at its nominal pose.
        _, R_bc, t_bc, ci = max(view_poses[b], key=lambda v: v[0])
        cam = nominal[ci]
        poses.append(BoardPose(cam.rotation.T @ R_bc, cam.center + cam.rotation.T @ t_bc))
    return cameras, BoardViews(spec.corners, obs[:, used], poses), report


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


def calibrate_capture(path: str | os.PathLike, *, snr: float = 20.0,
                      distortion: bool = True) -> GeometricCalibration:
    """Geometric calibration from the calibration units of a capture folder.

    Finds the ChArUco board's corners in every camera at every pose and
    calibrates each camera's intrinsics and lens from them (OpenCV's
    ``calibrateCamera``); detects the wand spot in every camera at every stage
    position; bundle adjusts the cameras, the wand and the board's poses
    together, the wand's stage fixing the dome frame; then locates the LEDs
    from the mirror-ball highlights seen by the calibrated cameras. Without a
    wand unit the cameras stay nominal; without a board, their lenses start as
    pinholes; without a mirror-ball unit the LEDs stay nominal (the report says
    so).

    Parameters
    ----------
    snr
        A spot's peak must exceed this many background noise deviations.
    distortion
        Model the lenses' distortion (else every camera is a pinhole: what a
        calibration that ignores the lenses gives).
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
    repeatability = stage_repeatability(plan.get("stage_repeatability_m",
                                                 STAGE_REPEATABILITY_M),
                                        f"{folder.path / MANIFEST}: plan.stage_repeatability_m")
    report: dict = {}
    cameras = nominal
    board = None
    if plan.get("board_poses"):
        cameras, board, report["board"] = _board_views(folder, nominal, cams, distortion)
    else:
        report["board"] = "none (no board capture)"
    if plan.get("wand"):
        stage = np.asarray(plan["wand"], np.float64)
        names = [f"pos{p:03d}" for p in range(len(stage))]
        obs = np.stack([_detect_all(folder.images("calibration/wand", c), names, snr=snr)
                        for c in cams])
        result = bundle_adjust(cameras, obs, stage, board=board, distortion=distortion,
                               stage_sigma_m=repeatability)
        cameras = result.cameras
        report["cameras"] = {
            "rms_reprojection_px": result.rms_px,
            "wand_rms_px": result.wand_rms_px, "board_rms_px": result.board_rms_px,
            "pixel_sigma": {k: round(v, 5) for k, v in result.pixel_sigma.items()},
            "camera_rms_px": result.camera_rms_px.round(5).tolist(),
            "observations": result.observations.tolist(), "outliers": result.outliers,
            "wand_positions": len(stage), "distortion": distortion}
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
