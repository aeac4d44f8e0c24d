"""Cameras of the dome: an interface for real SDKs, and a simulated camera.

:class:`Camera` is what the capture loop talks to: open, set exposure, wait
for the hardware trigger, read the frame. A real adapter (e.g. Basler pylon
in hardware-trigger mode) implements the same five calls. The
:class:`SimulatedCamera` renders the sample with the project's BRDF
(:mod:`pipeline.core.brdf`) under the LEDs lit at each trigger, through a
pinhole model at a known pose, and digitizes it with a 12-bit sensor model
(shot and read noise, black level, saturation).
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable

import numba
import numpy as np

from ..core.brdf import rho_normalized
from ..core.errors import DeviceError
from ..core.geometry import PinholeCamera
from .hdr import ResponseCurve, SensorResponse, merge_exposures

POISSON_LIMIT = 30.0
"""Electrons above which the simulated shot noise is drawn from its Gaussian limit."""


class Camera(ABC):
    """One camera as the capture loop drives it (the shape of a hardware-trigger SDK)."""

    name: str
    sensor: SensorResponse
    """Black level, saturation and gain of its raw values (for the HDR merge)."""

    @abstractmethod
    def open(self) -> None:
        """Connect and arm for hardware triggers."""

    @abstractmethod
    def set_exposure(self, seconds: float) -> None:
        """Exposure time of the next triggered frames."""

    @abstractmethod
    def wait_for_trigger(self, timeout_s: float) -> int:
        """Block until a triggered frame is ready; its trigger id.

        Raises
        ------
        DeviceError
            Naming the camera, when no trigger arrives within ``timeout_s``.
        """

    @abstractmethod
    def read_frame(self) -> np.ndarray:
        """The ready frame, ``(H, W, 3)`` RGB (or ``(H, W)`` monochrome) uint16 raw
        digital numbers, top row first."""

    @abstractmethod
    def close(self) -> None:
        """Release the camera."""

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc):
        self.close()


class Scene(ABC):
    """What a simulated camera looks at (the physical world, not capture code)."""

    @abstractmethod
    def radiance(self, camera: SimulatedCamera, lights) -> np.ndarray:
        """``(H, W, 3)`` noise-free RGB radiance seen by ``camera`` with ``lights`` on."""


class FlatSample(Scene):
    """A flat sample on the plane z = 0, centred at the origin.

    Parameters
    ----------
    size_m
        Side of the square sample (metres); points outside it render black.
    params
        ``params(x, y)`` returns ``(..., 5)`` TSV-BRDF parameters (Kd RGB,
        Ks, sigma) at sample-plane points (metres).

    The per-camera geometry (ray hits, parameters there) is computed once per
    camera and reused for every LED, so rendering an LED costs one BRDF
    evaluation per pixel.
    """

    def __init__(self, size_m: float, params: Callable[[np.ndarray, np.ndarray], np.ndarray]):
        if not size_m > 0:
            raise ValueError(f"sample size must be positive, got {size_m}")
        self.size_m = float(size_m)
        self.params = params
        self._geometry: dict[int, tuple] = {}

    def _view(self, pinhole: PinholeCamera):
        key = id(pinhole)
        cached = self._geometry.get(key)
        if cached is not None and cached[0] is pinhole:
            return cached[1:]
        rays = pinhole.pixel_rays()
        c = pinhole.center
        with np.errstate(divide="ignore", invalid="ignore"):
            dist = -c[2] / rays[..., 2]
        hit = c + dist[..., None] * rays
        half = self.size_m / 2
        on = (dist > 0) & (np.abs(hit[..., 0]) <= half) & (np.abs(hit[..., 1]) <= half)
        hit, wo = hit[on], -rays[on]
        params = self.params(hit[:, 0], hit[:, 1])
        self._geometry[key] = (pinhole, on, hit, wo, params)
        return on, hit, wo, params

    def radiance(self, camera: SimulatedCamera, lights) -> np.ndarray:
        on, hit, wo, params = self._view(camera.pinhole)
        total = np.zeros((hit.shape[0], 3))
        for led in sorted(lights):
            to_led = camera.leds[led] - hit
            d2 = np.sum(to_led**2, axis=-1)
            wi = to_led / np.sqrt(d2)[:, None]
            irradiance = camera.led_intensity * np.clip(wi[:, 2], 0, None) / d2
            rho = rho_normalized(params[:, :3], params[:, 3], params[:, 4], wi, wo)
            total += rho * (irradiance / np.pi)[:, None]
        out = np.zeros((*on.shape, 3))
        out[on] = total
        return out


def render_spots(pinhole: PinholeCamera, uv: np.ndarray, amplitude, sigma_px: float):
    """``(H, W)`` image of Gaussian spots, integrated over every pixel's area.

    Parameters
    ----------
    uv
        ``(N, 2)`` spot centres in pixels (pixel centres at integer + 0.5).
    amplitude
        ``(N,)`` or scalar integrated intensity of each spot.
    sigma_px
        Standard deviation of the point-spread function (pixels).
    """
    from scipy.special import erf

    uv = np.atleast_2d(np.asarray(uv, np.float64))
    amplitude = np.broadcast_to(np.asarray(amplitude, np.float64), uv.shape[:1])
    scale = 1.0 / (np.sqrt(2.0) * sigma_px)
    edges_u = np.arange(pinhole.width + 1, dtype=np.float64)
    edges_v = np.arange(pinhole.height + 1, dtype=np.float64)
    # Separable: the pixel integral of a 2-D Gaussian is a product of 1-D integrals.
    cu = 0.5 * np.diff(erf((edges_u[None] - uv[:, :1]) * scale), axis=1)  # (N, W)
    cv = 0.5 * np.diff(erf((edges_v[None] - uv[:, 1:]) * scale), axis=1)  # (N, H)
    return np.einsum("n,nh,nw->hw", amplitude, cv, cu)


class SimulatedCamera(Camera):
    """A camera that renders a :class:`Scene` (e.g. a :class:`FlatSample`) under point LEDs.

    Parameters
    ----------
    name
        Camera name (messages name it).
    index
        Its index on the controller's trigger lines.
    pinhole
        Intrinsics and pose.
    scene
        What it looks at (a :class:`Scene`; may be replaced between triggers).
    led_positions
        ``(L, 3)`` LED positions (metres); an LED of ``led_intensity`` gives
        irradiance ``led_intensity * cos / d^2`` (white-standard units: a
        white Lambertian sample 1 m from an LED straight above reads 1).
    sensor
        12-bit sensor response; ``read_noise`` in digital numbers (default the
        sensor's).
    seed
        Seed of the noise; frames are reproducible per (seed, trigger id).
    response
        The camera's response (default linear): its analog signal (electrons, read
        noise and black level, in the linear sensor's digital numbers) goes through
        it before the ADC rounds and clips.
    vignetting
        ``(a1, a2, a3)``: the lens passes ``1 + a1 r^2 + a2 r^4 + a3 r^6`` of the
        radiance at a pixel ``r`` from the principal point (in focal lengths, on the
        distorted image; default none).

    Frames are RGB: ``(H, W, 3)``, each channel with its own shot and read
    noise (an ideal demosaiced colour sensor).
    """

    def __init__(self, name: str, index: int, pinhole: PinholeCamera, scene: Scene,
                 led_positions: np.ndarray, *, sensor: SensorResponse | None = None,
                 led_intensity: float = 1.0, read_noise: float | None = None, seed: int = 0,
                 radiance_gain: float = 2.0e5, response: ResponseCurve | None = None,
                 vignetting: tuple[float, float, float] = (0.0, 0.0, 0.0)):
        self.name = name
        self.index = index
        self.pinhole = pinhole
        self.scene = scene
        self.leds = np.asarray(led_positions, np.float64)
        self.sensor = sensor or SensorResponse(gain=radiance_gain)
        self.led_intensity = led_intensity
        self.read_noise = self.sensor.read_noise if read_noise is None else read_noise
        self.seed = seed
        self.response = response or ResponseCurve.identity()
        # The ADC's lookup (empty: linear, no lookup per pixel).
        self._adc = np.empty(0) if self.response.is_identity else adc_table(self.response)
        self.vignetting = tuple(float(a) for a in vignetting)
        self._vignette = None if not any(self.vignetting) else _relative_illumination(
            pinhole, self.vignetting)
        self.exposure_s = 0.002
        self._ready = threading.Event()
        self._frame: np.ndarray | None = None
        self._radiance: tuple | None = None
        self._trigger_id = -1
        self._open = False

    def open(self) -> None:
        # Loads the sensor kernel (0.3 s, once per process) now rather than at the first
        # trigger, where a real camera answers in microseconds and the controller waits.
        _digitize(np.zeros(1), 1.0, 0.0, 0.0, np.random.default_rng(0), np.empty(1, np.uint16),
                  self._adc)
        self._open = True

    def close(self) -> None:
        self._open = False

    def set_exposure(self, seconds: float) -> None:
        if not seconds > 0:
            raise DeviceError(f"camera {self.name}: exposure must be positive, got {seconds}")
        self.exposure_s = float(seconds)

    def radiance(self, lights) -> np.ndarray:
        """``(H, W, 3)`` noise-free radiance (white-standard units / pi) under ``lights``
        that reaches the sensor (through the lens's vignetting).

        The latest image is kept: the exposures of one light/camera pair
        see the same radiance, so only the first renders it.
        """
        key = (id(self.scene), frozenset(lights))
        if self._radiance is None or self._radiance[0] is not self.scene or \
                self._radiance[1] != key:
            image = self.scene.radiance(self, lights)
            if self._vignette is not None:
                image = image * self._vignette[..., None]
            self._radiance = (self.scene, key, image)
        return self._radiance[2]

    def expose(self, trigger_id: int, lights, exposure_s: float | None = None, *,
               noise_key=None) -> None:
        """Called at a hardware trigger: integrate and digitize one frame.

        ``noise_key`` (a sequence of non-negative ints) seeds the frame's noise
        instead of the trigger id, so that a simulation can make a frame's
        noise depend on what is captured rather than on when.
        """
        if not self._open:
            return
        t = self.exposure_s if exposure_s is None else exposure_s
        key = [trigger_id] if noise_key is None else list(noise_key)
        rng = np.random.default_rng([self.seed, self.index, *key])
        radiance = np.ascontiguousarray(self.radiance(lights))
        frame = np.empty(radiance.shape, np.uint16)
        _digitize(radiance.reshape(-1), self.sensor.gain * t, float(self.read_noise),
                  float(self.sensor.black_level), rng, frame.reshape(-1), self._adc)
        self._frame = frame
        self._trigger_id = trigger_id
        self._ready.set()

    def wait_for_trigger(self, timeout_s: float) -> int:
        if not self._open:
            raise DeviceError(f"camera {self.name}: not open")
        if not self._ready.wait(timeout_s):
            raise DeviceError(f"camera {self.name}: no trigger within {timeout_s:g} s")
        return self._trigger_id

    def read_frame(self) -> np.ndarray:
        if self._frame is None or not self._ready.is_set():
            raise DeviceError(f"camera {self.name}: no triggered frame to read")
        self._ready.clear()
        frame, self._frame = self._frame, None
        return frame


def compile_kernels() -> float:
    """Compile the capture's numba kernels (the simulated sensor, the HDR merge of raw
    frames and of float images) into numba's cache, for ``staf compile-kernels``;
    the seconds it took."""
    start = time.perf_counter()
    frame = np.empty(4, np.uint16)
    for adc in (np.empty(0), adc_table(ResponseCurve.knee(0.5))):
        _digitize(np.zeros(4), 1.0, 2.0, 64.0, np.random.default_rng(0), frame, adc)
    for images in ([frame, frame], [frame.astype(np.float64)] * 2,
                   [frame.astype(np.float32)] * 2):
        merge_exposures(images, (0.002, 0.082))
    return time.perf_counter() - start


def _relative_illumination(pinhole: PinholeCamera, vignetting) -> np.ndarray:
    """``(H, W)`` share of the radiance the lens passes at each pixel centre."""
    v, u = np.mgrid[0:pinhole.height, 0:pinhole.width] + 0.5
    r2 = ((u - pinhole.principal[0])**2 + (v - pinhole.principal[1])**2) / pinhole.focal_px**2
    a1, a2, a3 = vignetting
    share = 1 + r2 * (a1 + r2 * (a2 + r2 * a3))
    if not (share > 0).all():
        raise ValueError(f"vignetting {vignetting} leaves no light at the corners of a "
                         f"{pinhole.width}x{pinhole.height} image")
    return share


def adc_table(response: ResponseCurve) -> np.ndarray:
    """The response as ``_digitize`` reads it: ``[x0, f(x0), f(x0 + 1), ...]``, its raw
    code (continuous) at every whole linear digital number ``x0 + k`` over the codes'
    range. One lookup per pixel instead of a search of the 4096 codes (2x the whole
    capture's time); a whole number is at most 1.4 codes, and over it the response's
    curvature moves a linear interpolation by less than 1e-4 of a code."""
    start = np.floor(response.linear[0])
    linear = np.arange(start, np.ceil(response.linear[-1]) + 1.0)
    return np.concatenate([[start], response.to_raw(linear)])


@numba.njit(nogil=True, cache=True)  # compiled at set-up (staf compile-kernels)
def _digitize(radiance, scale, read_noise, black_level, rng, out, adc):
    """One 12-bit frame: ``radiance`` ``(N,)`` times ``scale`` (gain x exposure) electrons,
    with shot and read noise, offset by the black level, through the camera's response
    (``adc``: :func:`adc_table`, empty for a linear one), rounded and clipped
    to the ADC's range.

    Shot noise is Poisson; above :data:`POISSON_LIMIT` electrons (and at 0) its Gaussian
    limit - same mean and variance, far cheaper - joins the read noise in one draw. One
    pass per pixel (a 1300x1030 RGB frame took 0.3 s in whole-array NumPy)."""
    read2 = read_noise * read_noise
    for i in range(radiance.size):
        signal = max(scale * radiance[i], 0.0)
        z = rng.standard_normal()
        if 0.0 < signal < POISSON_LIMIT:
            counts = rng.poisson(signal) + read_noise * z
        else:
            counts = signal + np.sqrt(signal + read2) * z
        counts += black_level
        if adc.size:
            x = min(max(counts - adc[0], 0.0), adc.size - 2.0)
            k = min(int(x), adc.size - 3)
            counts = adc[k + 1] + (x - k) * (adc[k + 2] - adc[k + 1])
        counts += 0.5  # round half up in the cast
        out[i] = np.uint16(min(max(counts, 0.0), 4095.0))
