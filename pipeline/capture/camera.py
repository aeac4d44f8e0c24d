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
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..core.brdf import rho_normalized
from ..core.errors import DeviceError
from .hdr import SensorResponse


class Camera(ABC):
    """One camera as the capture loop drives it (the shape of a hardware-trigger SDK)."""

    name: str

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
        """The ready frame, ``(H, W)`` uint16 raw digital numbers, top row first."""

    @abstractmethod
    def close(self) -> None:
        """Release the camera."""

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc):
        self.close()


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
    """

    width: int
    height: int
    focal_px: float
    principal: tuple[float, float]
    rotation: np.ndarray
    center: np.ndarray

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

    def project(self, points: np.ndarray) -> np.ndarray:
        """``(N, 3)`` dome points -> ``(N, 2)`` pixel coordinates (u right, v down)."""
        cam = (np.asarray(points, np.float64) - self.center) @ self.rotation.T
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = cam[:, :2] / cam[:, 2:3]
        return uv * self.focal_px + np.asarray(self.principal)

    def pixel_rays(self) -> np.ndarray:
        """``(H, W, 3)`` unit ray directions (dome frame) through the pixel centres."""
        v, u = np.mgrid[0:self.height, 0:self.width] + 0.5
        cam = np.stack([(u - self.principal[0]) / self.focal_px,
                        (v - self.principal[1]) / self.focal_px, np.ones_like(u)], axis=-1)
        rays = cam @ self.rotation
        return rays / np.linalg.norm(rays, axis=-1, keepdims=True)


@dataclass(frozen=True)
class FlatSample:
    """A flat sample on the plane z = 0, centred at the origin.

    ``params(x, y)`` returns ``(..., 5)`` TSV-BRDF parameters (Kd RGB, Ks,
    sigma) at sample-plane points (metres); points outside the square of
    side ``size_m`` are not part of the sample (they render black).
    """

    size_m: float
    params: Callable[[np.ndarray, np.ndarray], np.ndarray]


class SimulatedCamera(Camera):
    """A camera that renders a :class:`FlatSample` under point-source LEDs.

    Parameters
    ----------
    name
        Camera name (messages name it).
    index
        Its index on the controller's trigger lines.
    pinhole
        Intrinsics and pose.
    sample
        What it looks at.
    led_positions
        ``(L, 3)`` LED positions (metres); an LED of ``led_intensity`` gives
        irradiance ``led_intensity * cos / d^2`` (white-standard units: a
        white Lambertian sample 1 m from an LED straight above reads 1).
    sensor
        12-bit sensor response; ``read_noise`` in digital numbers.
    seed
        Seed of the noise; frames are reproducible per (seed, trigger id).
    channel
        Which diffuse colour channel (0 R, 1 G, 2 B) the monochrome sensor
        sees behind its filter.
    """

    def __init__(self, name: str, index: int, pinhole: PinholeCamera, sample: FlatSample,
                 led_positions: np.ndarray, *, sensor: SensorResponse | None = None,
                 led_intensity: float = 1.0, read_noise: float = 2.0, seed: int = 0,
                 radiance_gain: float = 2.0e5, channel: int = 0):
        self.name = name
        self.index = index
        self.pinhole = pinhole
        self.sample = sample
        self.leds = np.asarray(led_positions, np.float64)
        self.sensor = sensor or SensorResponse(gain=radiance_gain)
        self.led_intensity = led_intensity
        self.read_noise = read_noise
        self.seed = seed
        if channel not in (0, 1, 2):
            raise ValueError(f"channel must be 0, 1 or 2, got {channel}")
        self.channel = channel
        self.exposure_s = 0.002
        self._ready = threading.Event()
        self._frame: np.ndarray | None = None
        self._trigger_id = -1
        self._open = False

    def open(self) -> None:
        self._open = True

    def close(self) -> None:
        self._open = False

    def set_exposure(self, seconds: float) -> None:
        if not seconds > 0:
            raise DeviceError(f"camera {self.name}: exposure must be positive, got {seconds}")
        self.exposure_s = float(seconds)

    def radiance(self, lights) -> np.ndarray:
        """``(H, W)`` noise-free radiance (white-standard units / pi) under ``lights``."""
        rays = self.pinhole.pixel_rays()
        c = self.pinhole.center
        with np.errstate(divide="ignore", invalid="ignore"):
            dist = -c[2] / rays[..., 2]
        hit = c + dist[..., None] * rays
        half = self.sample.size_m / 2
        on = (dist > 0) & (np.abs(hit[..., 0]) <= half) & (np.abs(hit[..., 1]) <= half)
        params = self.sample.params(hit[..., 0], hit[..., 1])
        wo = -rays
        out = np.zeros(rays.shape[:2])
        for led in sorted(lights):
            to_led = self.leds[led] - hit
            d2 = np.sum(to_led**2, axis=-1)
            wi = to_led / np.sqrt(d2)[..., None]
            irradiance = self.led_intensity * np.clip(wi[..., 2], 0, None) / d2
            rho = rho_normalized(params[..., self.channel], params[..., 3], params[..., 4],
                                 wi, wo)
            out += rho / np.pi * irradiance
        return np.where(on, out, 0.0)

    def expose(self, trigger_id: int, lights, exposure_s: float | None = None) -> None:
        """Called at a hardware trigger: integrate and digitize one frame."""
        if not self._open:
            return
        t = self.exposure_s if exposure_s is None else exposure_s
        rng = np.random.default_rng([self.seed, self.index, trigger_id])
        signal = self.sensor.gain * self.radiance(lights) * t
        counts = rng.poisson(np.clip(signal, 0, None)).astype(np.float64)
        counts += rng.normal(0.0, self.read_noise, counts.shape) + self.sensor.black_level
        self._frame = np.clip(np.round(counts), 0, 4095).astype(np.uint16)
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
