"""The simulated physical world of a dome: what the capture code cannot see.

:class:`SimulatedDome` is the dome as built (camera poses and intrinsics,
LED positions, all off the design by its build tolerances), the fixtures on
its sample holder (calibration wand on a stage, mirror ball, white standard,
the evolving sample) and the wiring that makes its
:class:`~pipeline.capture.camera.SimulatedCamera` objects expose when the
:class:`~pipeline.capture.sim_controller.SimulatedDomeController` fires them.
It also plays the :class:`~pipeline.capture.session.Operator`. The capture
code drives it through the same interfaces as real hardware.

Noise is keyed on what is captured (fixture, its state, the lit LEDs, the
exposure and how often that exact image was taken), not on when or in which
process, so a simulated session interrupted and resumed produces the same
bytes as one that ran through.
"""

from __future__ import annotations

import os
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from functools import lru_cache

import numba
import numpy as np
from scipy.ndimage import map_coordinates

from ..core.geometry import GeometricCalibration, PinholeCamera, rotation_exp, undistort
from ..core.staf import StafModel
from .board import BoardPose, BoardSpec
from .calibration import MirrorBall
from .camera import FlatSample, Scene, SimulatedCamera, render_spots
from .clock import SessionClock
from .dome import STAGE_REPEATABILITY_M, DomeGeometry, default_dome
from .hdr import ResponseCurve, SensorResponse
from .session import MirrorBallSpec, Operator
from .sim_controller import FaultPlan, SimulatedDomeController, TriggerEvent

_FIXTURES = {"wand": 1, "mirror_ball": 2, "white_standard": 3, "sample": 4, "board": 5}


@dataclass(frozen=True)
class BuildTolerances:
    """Standard deviations of the built dome from its design.

    Attributes
    ----------
    camera_center_m, camera_rotation_deg
        Camera placement and aim.
    focal_fraction, principal_px
        Intrinsics: relative focal length error, principal point offset.
    led_position_m
        LED placement.
    stage_repeatability_m
        Of the wand's positioning stage.
    board_placement_m, board_placement_deg
        How far from the asked pose the operator puts the calibration board.
    """

    camera_center_m: float = 0.003
    camera_rotation_deg: float = 0.5
    focal_fraction: float = 0.02
    principal_px: float = 2.0
    led_position_m: float = 0.003
    stage_repeatability_m: float = STAGE_REPEATABILITY_M
    board_placement_m: float = 0.002
    board_placement_deg: float = 1.0


@dataclass(frozen=True)
class Optics:
    """The simulated cameras' lenses and response, beyond a pinhole and a linear sensor.

    Every camera's lens and sensor differ a little from the design's (draws of
    standard deviation ``*_spread``, seeded by the dome's seed); what each one
    got is the simulator's truth (:meth:`SimulatedDome.optics_truth`).

    Attributes
    ----------
    distortion, distortion_spread
        OpenCV's ``(k1, k2, p1, p2, k3)`` of the design lens
        (:attr:`~pipeline.core.geometry.PinholeCamera.distortion`), and their spread
        from lens to lens. The default: moderate barrel distortion, as a 16 mm lens
        on a 2/3" machine-vision sensor has (0.9% at the corners of a 20-degree view).
    vignetting, vignetting_spread
        ``(a1, a2, a3)`` of the relative illumination ``1 + a1 r^2 + a2 r^4 + a3 r^6``
        (``r`` in focal lengths; the default: 12% darker at a 20-degree view's corners).
    response_knee, response_knee_spread
        Strength of the cameras' compressive response
        (:meth:`~pipeline.capture.hdr.ResponseCurve.knee`; 0 is a linear sensor).
    """

    distortion: tuple[float, float, float, float, float] = (-0.18, 0.12, 0.0, 0.0, 0.0)
    distortion_spread: tuple[float, float, float, float, float] = (0.02, 0.03, 4e-4, 4e-4,
                                                                   0.0)
    vignetting: tuple[float, float, float] = (-2.5, 1.5, 0.0)
    vignetting_spread: tuple[float, float, float] = (0.2, 0.2, 0.0)
    response_knee: float = 0.6
    response_knee_spread: float = 0.05

    @classmethod
    def ideal(cls) -> Optics:
        """Pinhole cameras with linear sensors (the dome before lenses were modelled)."""
        return cls((0.0,) * 5, (0.0,) * 5, (0.0,) * 3, (0.0,) * 3, 0.0, 0.0)

    @property
    def is_ideal(self) -> bool:
        return self == Optics.ideal()

    def draw(self, rng: np.random.Generator) -> tuple[tuple, tuple, float]:
        """One camera's ``(distortion, vignetting, knee)``."""
        distortion = tuple(float(v) for v in rng.normal(self.distortion, self.distortion_spread))
        vignetting = tuple(float(v) for v in rng.normal(self.vignetting, self.vignetting_spread))
        knee = max(0.0, float(rng.normal(self.response_knee, self.response_knee_spread)))
        return distortion, vignetting, knee


class _Dark(Scene):
    def radiance(self, camera, lights):
        return np.zeros((camera.pinhole.height, camera.pinhole.width, 3))


class WandSpot(Scene):
    """The wand's LED: a point source imaged as a Gaussian spot (dome LEDs ignored)."""

    def __init__(self, position, intensity: float, psf_sigma_px: float):
        self.position = np.asarray(position, np.float64)
        self.intensity = intensity
        self.psf_sigma_px = psf_sigma_px

    def radiance(self, camera, lights):
        pin = camera.pinhole
        depth = (self.position - pin.center) @ pin.rotation[2]
        if depth <= 0:
            return np.zeros((pin.height, pin.width, 3))
        uv = pin.project(self.position[None])
        # Brightness falls with the square of the distance, relative to 0.5 m.
        spot = render_spots(pin, uv, self.intensity * (0.5 / depth) ** 2, self.psf_sigma_px)
        return np.repeat(spot[..., None], 3, -1)


class MirrorBallScene(Scene):
    """A mirror ball: each lit LED appears as a small highlight."""

    def __init__(self, ball: MirrorBall, intensity: float, psf_sigma_px: float):
        self.ball = ball
        self.intensity = intensity
        self.psf_sigma_px = psf_sigma_px

    def radiance(self, camera, lights):
        pin = camera.pinhole
        out = np.zeros((pin.height, pin.width))
        lit = sorted(lights)
        if lit:
            leds = camera.leds[lit]
            points = self.ball.highlight_points(pin.center, leds)
            normal = (points - np.asarray(self.ball.center)) / self.ball.radius_m
            facing = np.sum(normal * (pin.center - points), axis=-1) > 0
            uv = pin.project(points[facing])
            out = render_spots(pin, uv, self.intensity, self.psf_sigma_px) if facing.any() \
                else out
        return np.repeat(out[..., None], 3, -1)


class BoardScene(Scene):
    """A printed ChArUco board at a pose, lit by the dome's lit LEDs (Lambertian: black
    squares reflect 4%, white 90%), on a dark holder.

    Each pixel averages ``supersample**2`` points over its area (the image's
    anti-aliasing, which the corner finder's accuracy depends on); the lighting is
    taken at the pixel's centre. A camera's undistorted pixel corners are found once
    (:func:`_pixel_corners`); a point within a pixel is the bilinear mix of its
    corners', and the board is a plane, so a point of it is a homography of those.
    """

    BLACK, WHITE = 0.04, 0.90

    def __init__(self, board: BoardSpec, pose: BoardPose, *, supersample: int = 3,
                 pixels_per_square: int = 240):
        self.board, self.pose = board, pose
        self.supersample = int(supersample)
        self._pps = int(pixels_per_square)
        self._albedo = _board_albedo(board, self._pps)

    def radiance(self, camera, lights):
        pin = camera.pinhole
        out = np.zeros((pin.height, pin.width, 3))
        face = -self.pose.rotation[:, 2]  # the printed side's normal
        if (pin.center - self.pose.translation) @ face <= 0:
            return out  # the camera sees the board's back
        # Board (x, y, 1) -> camera (X, Y, Z): its inverse takes a normalized image
        # point to the board point it sees, up to scale (positive in front).
        to_camera = pin.rotation @ np.column_stack([
            self.pose.rotation[:, 0], self.pose.rotation[:, 1],
            self.pose.translation - pin.center])
        albedo = np.empty((pin.height, pin.width))
        centre = np.empty((pin.height, pin.width, 2))
        _render_board(_pixel_corners(pin), np.linalg.inv(to_camera), self._albedo,
                      float(self._pps / self.board.square_m), self.supersample, albedo,
                      centre)
        hit = self.pose.points(np.concatenate([centre, np.zeros_like(centre[..., :1])], -1)
                               .reshape(-1, 3)).reshape(*centre.shape[:2], 3)
        irradiance = np.zeros(albedo.shape)
        for led in sorted(lights):
            to_led = camera.leds[led] - hit
            d2 = np.sum(to_led**2, axis=-1)
            irradiance += camera.led_intensity * np.clip(to_led @ face / np.sqrt(d2), 0.0,
                                                         None) / d2
        out[:] = (albedo * irradiance / np.pi)[..., None]
        return out


_CORNERS: dict[int, tuple[PinholeCamera, np.ndarray]] = {}


def _pixel_corners(pin: PinholeCamera) -> np.ndarray:
    """``(H + 1, W + 1, 2)`` undistorted normalized image coordinates of the pixels'
    corners (kept per camera: the board's poses all use them)."""
    cached = _CORNERS.get(id(pin))
    if cached is not None and cached[0] is pin:
        return cached[1]
    v, u = np.mgrid[0:pin.height + 1, 0:pin.width + 1].astype(np.float64)
    xy = (np.stack([u, v], -1) - np.asarray(pin.principal)) / pin.focal_px
    if pin.distorted:
        xy = undistort(xy, pin.distortion)
    if len(_CORNERS) >= 64:
        _CORNERS.clear()
    _CORNERS[id(pin)] = (pin, xy)
    return xy


@numba.njit(parallel=True, cache=True)  # compiled at set-up (staf compile-kernels)
def _render_board(corners, to_board, albedo, texels_per_m, supersample, out, centre):
    """:class:`BoardScene`'s reflectance per pixel (``out``, ``(H, W)``) and the board
    coordinates its centre sees (``centre``, ``(H, W, 2)``, metres); ``albedo`` is the
    board's pattern at ``texels_per_m``, 0 off the board and behind the camera."""
    h, w = out.shape
    rows, cols = albedo.shape
    step = 1.0 / supersample
    for r in numba.prange(h):
        for c in range(w):
            x00, y00 = corners[r, c, 0], corners[r, c, 1]
            x01, y01 = corners[r, c + 1, 0], corners[r, c + 1, 1]
            x10, y10 = corners[r + 1, c, 0], corners[r + 1, c, 1]
            x11, y11 = corners[r + 1, c + 1, 0], corners[r + 1, c + 1, 1]
            total = 0.0
            for i in range(supersample):
                fv = (i + 0.5) * step
                for j in range(supersample):
                    fu = (j + 0.5) * step
                    bx, by, bw = _board_point(x00, y00, x01, y01, x10, y10, x11, y11, fu, fv,
                                              to_board)
                    if not bw > 0:
                        continue
                    # Pattern texel coordinates (texel centres at integer + 0.5).
                    tx = bx / bw * texels_per_m - 0.5
                    ty = by / bw * texels_per_m - 0.5
                    if tx < -0.5 or ty < -0.5 or tx > cols - 0.5 or ty > rows - 0.5:
                        continue
                    tx = min(max(tx, 0.0), cols - 1.0)
                    ty = min(max(ty, 0.0), rows - 1.0)
                    i0 = min(int(ty), rows - 2)
                    j0 = min(int(tx), cols - 2)
                    fy, fx = ty - i0, tx - j0
                    total += ((albedo[i0, j0] * (1 - fx) + albedo[i0, j0 + 1] * fx) * (1 - fy)
                              + (albedo[i0 + 1, j0] * (1 - fx) + albedo[i0 + 1, j0 + 1] * fx)
                              * fy)
            out[r, c] = total / (supersample * supersample)
            # The pixel's centre, for the lighting.
            bx, by, bw = _board_point(x00, y00, x01, y01, x10, y10, x11, y11, 0.5, 0.5,
                                      to_board)
            centre[r, c, 0] = bx / bw
            centre[r, c, 1] = by / bw


@numba.njit(inline="always")
def _board_point(x00, y00, x01, y01, x10, y10, x11, y11, fu, fv, to_board):
    """The board point (homogeneous ``(bx, by, bw)``) seen at ``(fu, fv)`` within a pixel
    whose corners' undistorted coordinates are given (mixed bilinearly)."""
    x = (x00 * (1 - fu) + x01 * fu) * (1 - fv) + (x10 * (1 - fu) + x11 * fu) * fv
    y = (y00 * (1 - fu) + y01 * fu) * (1 - fv) + (y10 * (1 - fu) + y11 * fu) * fv
    return (to_board[0, 0] * x + to_board[0, 1] * y + to_board[0, 2],
            to_board[1, 0] * x + to_board[1, 1] * y + to_board[1, 2],
            to_board[2, 0] * x + to_board[2, 1] * y + to_board[2, 2])


def compile_kernels() -> float:
    """Compile the simulator's numba kernels (the board's rendering) into numba's cache,
    for ``staf compile-kernels``; the seconds it took."""
    start = time.perf_counter()
    _render_board(np.zeros((2, 2, 2)), np.eye(3), np.ones((2, 2)), 1.0, 1, np.empty((1, 1)),
                  np.empty((1, 1, 2)))
    return time.perf_counter() - start


@lru_cache(maxsize=4)
def _board_albedo(board: BoardSpec, pixels_per_square: int) -> np.ndarray:
    return BoardScene.BLACK + (BoardScene.WHITE - BoardScene.BLACK) * board.image(
        pixels_per_square).astype(np.float64)


def _white(x, y):
    p = np.zeros((*np.shape(x), 5))
    p[..., :3] = 1.0
    p[..., 4] = 0.1
    return p


class SimulatedDome(Operator):
    """A built dome with its fixtures, its simulated cameras and controller wiring.

    Parameters
    ----------
    sample
        Ground-truth STAF model of the sample (its texel grid covers the
        sample square), evaluated at the session clock's normalized time.
    clock
        The session clock; with ``start`` and ``duration_s`` it gives the
        sample's normalized time ``(now - start) / duration_s`` (clamped to [0, 1]).
    dome
        The design (default :func:`~pipeline.capture.dome.default_dome`).
    width, height, fov_deg
        Camera image size and horizontal field of view.
    sample_size_m
        Side of the square sample.
    tolerances
        How far the built dome is off the design.
    seed
        Seeds the build errors and all sensor noise.
    gain
        Sensor gain: digital numbers per unit radiance and second.
    time_scale
        How much faster than real time the controller's exposures run
        (1 for real time).
    optics
        The cameras' lenses and response (default :class:`Optics`' plausible ones;
        :meth:`Optics.ideal` for pinholes with linear sensors).
    """

    def __init__(self, sample: StafModel, clock: SessionClock, *, start: float,
                 duration_s: float, dome: DomeGeometry | None = None, width: int = 128,
                 height: int = 96, fov_deg: float = 20.0, sample_size_m: float = 0.1,
                 tolerances: BuildTolerances | None = None, seed: int = 0,
                 gain: float = 3.0e4, psf_sigma_px: float = 1.0,
                 mirror_ball: MirrorBallSpec | None = None, time_scale: float = 1000.0,
                 optics: Optics | None = None):
        self.design = dome or default_dome()
        self.sample_model = sample
        self.clock = clock
        self.start = float(start)
        self.duration_s = float(duration_s)
        self.sample_size_m = float(sample_size_m)
        self.tolerances = tol = tolerances or BuildTolerances()
        self.seed = int(seed)
        self.time_scale = float(time_scale)
        spec = mirror_ball or MirrorBallSpec()
        self.mirror_ball = MirrorBall(spec.center, spec.radius_m)
        self.nominal_cameras = self.design.nominal_cameras(width, height, fov_deg)

        self.optics = Optics() if optics is None else optics
        rng = np.random.default_rng([self.seed, 1])
        # The lenses and sensors draw from their own stream: a dome's build is the
        # same whatever its optics.
        optics_rng = np.random.default_rng([self.seed, 3])
        built, drawn = [], []
        for cam in self.nominal_cameras:
            spin = rotation_exp(rng.normal(0.0, np.radians(tol.camera_rotation_deg), 3))
            distortion, vignetting, knee = self.optics.draw(optics_rng)
            built.append(PinholeCamera(
                cam.width, cam.height, cam.focal_px * (1 + rng.normal(0.0, tol.focal_fraction)),
                tuple(np.asarray(cam.principal) + rng.normal(0.0, tol.principal_px, 2)),
                spin @ cam.rotation, cam.center + rng.normal(0.0, tol.camera_center_m, 3),
                distortion))
            drawn.append((vignetting, knee))
        leds = self.design.leds + rng.normal(0.0, tol.led_position_m, self.design.leds.shape)
        self.truth = GeometricCalibration(built, leds, np.ones(len(leds), bool),
                                          {"source": "simulated dome as built"})
        self.sensor = SensorResponse(gain=gain)
        self.cameras = [SimulatedCamera(f"cam{c:02d}", c, pin, _Dark(), leds,
                                        sensor=self.sensor, seed=self.seed,
                                        response=ResponseCurve.knee(knee,
                                                                    self.sensor.black_level),
                                        vignetting=vignetting)
                        for c, (pin, (vignetting, knee)) in enumerate(zip(built, drawn,
                                                                          strict=True))]
        self._knees = [knee for _, knee in drawn]
        # Spot brightness: a peak of about 3/4 of full scale in the long exposure.
        peak = 0.75 * (self.sensor.saturation - self.sensor.black_level) / (gain * 0.082)
        self._spot_intensity = 2 * np.pi * psf_sigma_px**2 * peak
        self._psf = psf_sigma_px
        self._white = FlatSample(sample_size_m, _white)
        self._fixture = "sample"
        self._state: tuple[int, ...] = ()
        self._scene: Scene = _Dark()
        self._sample_cache: tuple[int, FlatSample] | None = None
        self._shots: Counter = Counter()
        self._pool = ThreadPoolExecutor(max_workers=min(len(self.cameras), os.cpu_count() or 1),
                                        thread_name_prefix="sim-camera")

    def optics_truth(self) -> dict:
        """JSON-ready: each camera's lens and response as simulated (the distortion is
        also in :attr:`truth`'s cameras), for checking a calibration against."""
        return {"format": "staf-sim-optics", "version": 1,
                "design": {k: (list(v) if isinstance(v, tuple) else v)
                           for k, v in asdict(self.optics).items()},
                "cameras": [{"name": cam.name,
                             "distortion": cam.pinhole.to_dict()["distortion"],
                             "vignetting": list(cam.vignetting),
                             "response": {"model": "knee", "strength": knee,
                                          "black_level": cam.sensor.black_level}}
                            for cam, knee in zip(self.cameras, self._knees, strict=True)]}

    # ----------------------------------------------------------------- operator
    def mount(self, fixture: str) -> None:
        if fixture not in _FIXTURES:
            raise ValueError(f"unknown fixture {fixture!r}")
        self._fixture = fixture
        if fixture == "white_standard":
            self._scene, self._state = self._white, ()
        elif fixture == "mirror_ball":
            self._scene = MirrorBallScene(self.mirror_ball, self._spot_intensity, self._psf)
            self._state = ()
        elif fixture in ("wand", "board"):
            self._scene, self._state = _Dark(), ()

    def move_wand(self, position_m) -> None:
        actual = self.wand_position(position_m)
        self._scene = WandSpot(actual, self._spot_intensity, self._psf)
        self._state = tuple(_micrometres(position_m))

    def move_board(self, board: BoardSpec, pose: BoardPose) -> None:
        actual = self.board_pose(pose)
        self._scene = BoardScene(board, actual)
        self._state = tuple(_micrometres(pose.translation))

    def board_pose(self, asked: BoardPose) -> BoardPose:
        """Where the operator really puts the board when asked for ``asked`` (repeatable:
        drawn from the asked pose)."""
        key = [*_micrometres(asked.translation), *_micrometres(asked.rotation.ravel())]
        rng = np.random.default_rng([self.seed, 5, *key])
        tol = self.tolerances
        turn = rotation_exp(rng.normal(0.0, np.radians(tol.board_placement_deg), 3))
        return BoardPose(turn @ asked.rotation,
                         asked.translation + rng.normal(0.0, tol.board_placement_m, 3))

    def wand_position(self, commanded) -> np.ndarray:
        """Where the stage really puts the wand when sent to ``commanded`` (repeatable)."""
        error = np.random.default_rng([self.seed, 2, *_micrometres(commanded)]).normal(
            0.0, self.tolerances.stage_repeatability_m, 3)
        return np.asarray(commanded, np.float64) + error

    def close(self, wait: bool = True) -> None:
        """Stop the camera threads (``wait=False``: without waiting for the exposures
        they are simulating)."""
        self._pool.shutdown(wait=wait, cancel_futures=not wait)

    def __enter__(self) -> SimulatedDome:
        return self

    def __exit__(self, *exc) -> None:
        self.close(wait=exc[0] is None)

    # -------------------------------------------------------------------- sample
    def sample_time(self) -> float:
        """Normalized time of the sample now."""
        if self.duration_s <= 0:
            return 0.0
        return float(np.clip((self.clock.now() - self.start) / self.duration_s, 0.0, 1.0))

    def _sample_scene(self) -> tuple[tuple[int, ...], FlatSample]:
        t = self.sample_time()
        key = round(t * 1e9)
        if self._sample_cache is None or self._sample_cache[0] != key:
            params = self.sample_model.evaluate(t).astype(np.float64)
            self._sample_cache = (key, FlatSample(self.sample_size_m, _texture(params,
                                                                             self.sample_size_m)))
        return (key,), self._sample_cache[1]

    # ------------------------------------------------------------------- wiring
    def on_trigger(self, event: TriggerEvent) -> None:
        """Expose the triggered cameras (called in the controller's thread)."""
        if self._fixture == "sample":
            self._state, self._scene = self._sample_scene()
        lights = tuple(sorted(event.lights_on))
        jobs = []
        for cam_index, us in zip(event.cameras, event.exposures_us, strict=True):
            cam = self.cameras[cam_index]
            cam.scene = self._scene
            what = (_FIXTURES[self._fixture], len(self._state), *self._state, len(lights),
                    *lights, us)
            self._shots[cam_index, what] += 1
            jobs.append((cam, us, [*what, self._shots[cam_index, what]]))
        # numpy releases the GIL in the rendering and the noise: cameras in parallel.
        list(self._pool.map(lambda job: job[0].expose(event.trigger_id, event.lights_on,
                                                      job[1] * 1e-6, noise_key=job[2]), jobs))

    def controller(self, faults: FaultPlan | None = None) -> SimulatedDomeController:
        """A simulated controller wired to these cameras (close it when done)."""
        scale = self.time_scale
        return SimulatedDomeController(
            led_count=len(self.design.leds), camera_count=len(self.cameras), faults=faults,
            clock=lambda: time.monotonic() * scale, on_trigger=self.on_trigger)


def _micrometres(position) -> list[int]:
    """Non-negative integer keys of a position (micrometres, offset by 10 m)."""
    return [round(float(v) * 1e6) + 10**7 for v in position]


def _texture(params: np.ndarray, size_m: float):
    """``params(x, y)`` bilinear in an ``(H, W, 5)`` texel grid covering the sample."""
    h, w = params.shape[:2]

    def lookup(x, y):
        cols = (np.asarray(x) + size_m / 2) / size_m * w - 0.5
        rows = (size_m / 2 - np.asarray(y)) / size_m * h - 0.5
        return np.stack([map_coordinates(params[..., k], [rows, cols], order=1, mode="nearest")
                         for k in range(params.shape[-1])], axis=-1)

    return lookup
