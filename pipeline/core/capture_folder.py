"""Reading a capture folder (the boundary between capture and the fits).

Layout (``docs/formats.md``)::

    capture.json                 manifest: plan, dome, cameras, controller, units
    calibration.json             written by ``staf calibrate`` (geometry)
    calibration/wand/            camNN.exr: channel posPPP, wand spot radiance
    calibration/mirror_ball/     camNN.exr: channel ledLLL, highlight radiance
    calibration/white/           camNN.exr: ledLLL.R/.G/.B, white standard radiance
    frames/FFFF/                 camNN.exr: ledLLL.R/.G/.B, sample radiance
    */unit.json                  each unit's entry: times, images, faults, controller log

Every image is linear HDR radiance (half float) in the camera's raw units;
NaN marks pixels without a usable exposure (saturated in all of them).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numba
import numpy as np

from .errors import InputError
from .exr import read_exr
from .folders import read_header, read_json_object
from .geometry import PinholeCamera, TexelResampler

FORMAT = "staf-capture"
VERSION = 1
MANIFEST = "capture.json"
UNIT_ENTRY = "unit.json"
CALIBRATION = "calibration.json"
CHANNELS = ("R", "G", "B")


def frame_unit(index: int) -> str:
    return f"frames/{index:04d}"


def camera_file(camera: int) -> str:
    return f"cam{camera:02d}.exr"


def led_channel(led: int) -> str:
    return f"led{led:03d}"


class CaptureFolder:
    """A capture folder opened for reading.

    Attributes
    ----------
    path, manifest
        The folder and its parsed ``capture.json``.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.is_dir():
            raise InputError(f"{self.path}: no such capture folder")
        self.manifest = read_header(self.path / MANIFEST, FORMAT, VERSION, "capture")
        for key in ("plan", "cameras", "units"):
            if key not in self.manifest:
                raise InputError(f"{self.path / MANIFEST}: missing key {key!r}")

    @property
    def plan(self) -> dict:
        return self.manifest["plan"]

    @property
    def camera_indices(self) -> list[int]:
        return [int(c["index"]) for c in self.manifest["cameras"]]

    def nominal_cameras(self) -> list[PinholeCamera]:
        """The design's cameras, in the order of :attr:`camera_indices`."""
        return [PinholeCamera.from_dict(c.get("nominal", {}),
                                        f"{self.path / MANIFEST}: camera {c.get('index')}")
                for c in self.manifest["cameras"]]

    def unit(self, name: str) -> dict:
        """The entry of a complete unit; :class:`InputError` when it is missing."""
        entry = self.path / name / UNIT_ENTRY
        if not entry.is_file():
            raise InputError(f"{self.path}: unit {name} is missing or incomplete")
        return read_json_object(entry)

    def frames(self) -> list[str]:
        """Names of the complete frame units, in time order."""
        return [u["unit"] for u in self.manifest["units"] if u["unit"].startswith("frames/")]

    def images(self, unit: str, camera: int) -> dict[str, np.ndarray]:
        """Every channel of one camera's image of ``unit`` (empty if it has none)."""
        file = self.path / unit / camera_file(camera)
        if not file.is_file():
            self.unit(unit)  # a missing unit is an error; a missing camera is not
            return {}
        return read_exr(file)


def radiance_variance(radiance: np.ndarray, sensor: dict, exposures_s) -> np.ndarray:
    """Variance of merged HDR radiance, from the sensor's noise model.

    The capture merges its exposures with weights ``t_k`` over the unsaturated
    ones (``pipeline.capture.hdr``); each estimate ``L_k = (I_k - b) / (g t_k)``
    has variance ``(L g t_k + read_noise^2) / (g t_k)^2`` (shot plus read
    noise), so a merge of the exposures up to ``t_j`` has ``v_j = sum t_k^2
    var_k / (sum t_k)^2``. Which exposures stay below saturation is decided by
    each one's own noisy value: near the saturation of the longer exposure it is
    used in some shots and not in others, and the variance of what the capture
    delivers is the expectation ``sum_j (P_j - P_j+1) v_j``, ``P_j`` the
    probability that exposure j (ascending) is below saturation (its noise
    Gaussian). Taking the noiseless ``L`` to decide would put a step there where
    the data have a ramp, and underestimate the noise of the many shots whose
    long exposure happened to saturate.

    Parameters
    ----------
    radiance
        Merged radiance, any shape; NaN stays NaN.
    sensor
        ``{"gain", "black_level", "saturation", "read_noise"}`` as in the manifest.
    exposures_s
        The exposures merged, any order.
    """
    L = np.asarray(radiance, np.float32)
    out = np.empty(L.shape, np.float32)
    _merge_variance(L.reshape(-1), np.sort(np.asarray(exposures_s, np.float64)),
                    float(sensor.get("gain", 1.0)),
                    float(sensor.get("saturation", np.inf)) - float(sensor.get("black_level", 0.0)),
                    float(sensor.get("read_noise", 0.0)) ** 2, out.reshape(-1))
    return out


def resample_radiance(resampler: TexelResampler, planes: np.ndarray, sensor: dict,
                      exposures_s, mask: np.ndarray | None = None):
    """A camera's HDR images resampled onto the texel grid, with their variance.

    What :class:`~pipeline.core.geometry.TexelResampler` gives with
    :func:`radiance_variance` as the pixel noise model, in one pass over the
    texels without the ``(..., 4, T)`` gathered copies.

    Parameters
    ----------
    resampler
        The camera's resampler.
    planes
        ``(N, H, W)`` float32 radiance images of that camera (NaN: no usable
        exposure).
    sensor, exposures_s
        As :func:`radiance_variance`.
    mask
        Optional ``(M, H, W)`` bool, ``N`` a multiple of ``M``: pixels outside it count
        as NaN, mask ``j // (N // M)`` for image ``j`` (one mask for the colour
        channels of a light).

    Returns
    -------
    ``(values, variance)``, ``(N, T)`` float32: NaN and inf where the texel is
    outside the view or a pixel it interpolates (with a non-zero weight) is NaN.
    """
    planes = np.ascontiguousarray(planes, np.float32)
    n, h, w = planes.shape
    if (h, w) != (resampler.camera.height, resampler.camera.width):
        raise InputError(f"resampling: image is {w}x{h}, the camera "
                         f"{resampler.camera.width}x{resampler.camera.height}")
    if mask is not None and (mask.shape[1:] != (h, w) or n % max(len(mask), 1)):
        raise ValueError(f"resampling: mask {mask.shape} does not fit images {planes.shape}")
    values = np.empty((n, resampler.inside.size), np.float32)
    variance = np.empty_like(values)
    _resample_merged(planes.reshape(n, h * w),
                     np.zeros((0, 0), bool) if mask is None
                     else np.ascontiguousarray(mask, bool).reshape(len(mask), h * w),
                     resampler.index, resampler.weight.astype(np.float32), resampler.inside,
                     np.sort(np.asarray(exposures_s, np.float64)),
                     float(sensor.get("gain", 1.0)),
                     float(sensor.get("saturation", np.inf))
                     - float(sensor.get("black_level", 0.0)),
                     float(sensor.get("read_noise", 0.0)) ** 2, values, variance)
    return values, variance


@numba.njit(parallel=True, cache=True)
def _resample_merged(planes, mask, index, weight, inside, exposures, gain, headroom, read2,
                     values, variance):
    """:func:`resample_radiance`'s loop: per image and texel, the bilinear sum of its four
    pixels and of their variances (weights squared)."""
    masked = mask.shape[0] > 0
    per_mask = planes.shape[0] // mask.shape[0] if masked else 1
    for j in numba.prange(planes.shape[0]):
        image = planes[j]
        m = j // per_mask
        for t in range(inside.size):
            if not inside[t]:
                values[j, t] = np.nan
                variance[j, t] = np.inf
                continue
            v = np.float32(0.0)
            var = np.float32(0.0)
            for k in range(4):
                wk = weight[k, t]
                if wk > 0:
                    pixel = image[index[k, t]]
                    if masked and not mask[m, index[k, t]]:
                        pixel = np.float32(np.nan)
                    v += pixel * wk
                    var += np.float32(_pixel_variance(pixel, exposures, gain, headroom,
                                                      read2)) * (wk * wk)
            values[j, t] = v
            variance[j, t] = var


@numba.njit(inline="always")
def _pixel_variance(radiance, exposures, gain, headroom, read2):
    """:func:`radiance_variance` of one value; exposures ascending."""
    if not radiance == radiance:  # NaN
        return np.nan
    radiance = max(radiance, 0.0)
    num = 0.0
    den = 0.0
    expected = 0.0
    below_prev = 1.0
    usable = 1.0
    for k in range(exposures.size):
        t = exposures[k]
        var_counts = radiance * gain * t + read2
        margin = headroom - radiance * gain * t
        if margin * margin >= 64.0 * var_counts:  # beyond 8 deviations
            below = 1.0 if margin > 0 else 0.0
        else:
            below = 0.5 * math.erfc(-margin / math.sqrt(2.0 * var_counts))
        below = min(below, below_prev)  # a longer exposure saturates first
        if k == 0:
            usable = below
        else:
            expected += (below_prev - below) * num / (den * den)
        num += var_counts / (gain * gain)
        den += t
        below_prev = below
    expected += below_prev * num / (den * den)
    # Given that the shot was usable at all (saturated in every exposure it is not).
    return expected / usable if usable > 1e-9 else np.inf


@numba.njit(cache=True)  # compiled at set-up (staf compile-kernels), not per process
def _merge_variance(L, exposures, gain, headroom, read2, out):
    """:func:`radiance_variance` of every value of ``L`` (flat), into ``out``; exposures
    ascending. One pass per value: this runs on every pixel of every image."""
    for i in range(L.size):
        out[i] = _pixel_variance(L[i], exposures, gain, headroom, read2)
