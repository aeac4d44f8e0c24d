"""Merging the two exposures of a light/camera pair into linear radiance (section 4.1).

The dome takes every light/camera image twice (default 2 ms and 82 ms). Each
12-bit raw value ``I = clip(round(g L t + b + noise), 0, 4095)`` is linear in
radiance ``L`` times exposure ``t`` up to saturation. Per pixel the merge

- drops every exposure at or above the saturation level (its value says only
  "at least this bright") and every exposure without a valid value;
- estimates ``L_k = (I_k - b) / (g t_k)`` from each remaining exposure and
  averages them with weights ``t_k``: for shot-noise-limited data the
  variance of ``L_k`` falls as ``1 / t_k``, so this is the minimum-variance
  combination, and it leans on the long exposure wherever it is usable;
- marks pixels saturated in every exposure (radiance unknown, a lower bound
  is returned) and pixels with no usable exposure (NaN) in a mask.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

DEFAULT_EXPOSURES_S = (0.002, 0.082)


@dataclass(frozen=True)
class SensorResponse:
    """Linear response of a 12-bit sensor.

    Attributes
    ----------
    gain
        Digital numbers per unit radiance per second.
    black_level
        Digital number of zero light.
    saturation
        Digital number at and above which a pixel is saturated (the ADC
        maximum, or the start of the sensor's non-linear knee).
    read_noise
        Standard deviation of a dark pixel, digital numbers.
    """

    gain: float = 1.0
    black_level: float = 64.0
    saturation: float = 4000.0
    read_noise: float = 2.0

    def dark_noise(self, exposure_s: float) -> float:
        """Standard deviation of a dark pixel's radiance at ``exposure_s`` (radiance units)."""
        return self.read_noise / (self.gain * exposure_s)

    def __post_init__(self) -> None:
        if not self.gain > 0:
            raise ValueError(f"sensor gain must be positive, got {self.gain}")
        if not 0 <= self.black_level < self.saturation:
            raise ValueError("sensor black level must lie below the saturation level")


@dataclass
class HdrImage:
    """Merged radiance and its masks, arrays of one shape.

    Attributes
    ----------
    radiance
        float32 linear radiance (units of ``1 / gain``); a lower bound where
        ``saturated``; NaN where ``valid`` is False.
    valid
        bool, at least one exposure was usable (or all were saturated).
    saturated
        bool, every exposure saturated: the radiance is only a lower bound.
    """

    radiance: np.ndarray
    valid: np.ndarray
    saturated: np.ndarray


def merge_exposures(images, exposures_s=DEFAULT_EXPOSURES_S,
                    sensor: SensorResponse | None = None) -> HdrImage:
    """Merge raw exposures of one light/camera pair into linear radiance.

    Parameters
    ----------
    images
        Sequence of K raw images (any equal shape), digital numbers; NaN
        marks a missing value.
    exposures_s
        K exposure times in seconds, all positive.
    sensor
        The sensor's linear response (default :class:`SensorResponse`).

    Returns
    -------
    HdrImage
    """
    sensor = sensor or SensorResponse()
    exposures = np.asarray(exposures_s, np.float64)
    images = [np.asarray(im) for im in images]
    if not images:
        raise ValueError("no images to merge")
    if len(images) != exposures.size:
        raise ValueError(f"{len(images)} images but {exposures.size} exposure times")
    if not (exposures > 0).all():
        raise ValueError(f"exposure times must be positive, got {exposures.tolist()}")
    shapes = {im.shape for im in images}
    if len(shapes) != 1:
        raise ValueError(f"images of different shapes: {sorted(shapes)}")
    # Raw frames stay in their own type (uint16: a quarter of float64's bytes).
    dtype = np.result_type(*images)
    if dtype.kind not in "uif":
        raise ValueError(f"images must be numbers, got {dtype}")
    shape = images[0].shape
    stack = np.stack([im.reshape(-1) for im in images]).astype(dtype, copy=False)
    radiance = np.empty(stack.shape[1], np.float32)
    valid = np.empty(stack.shape[1], bool)
    saturated = np.empty(stack.shape[1], bool)
    _merge(stack, exposures, float(sensor.black_level), float(sensor.gain),
           float(sensor.saturation), radiance, valid, saturated)
    return HdrImage(radiance.reshape(shape), valid.reshape(shape), saturated.reshape(shape))


@numba.njit(nogil=True, cache=True)  # compiled at set-up (staf compile-kernels)
def _merge(stack, exposures, black, gain, saturation, radiance, valid, saturated):
    """:func:`merge_exposures` per pixel: ``stack`` ``(K, N)`` raw values, outputs ``(N,)``.

    Float64 throughout, each sum in exposure order, so a pixel's radiance is what the
    same arithmetic on whole arrays gives; one pass instead of a dozen ``(K, N)``
    temporaries (a 1300x1030 RGB pair took 0.35 s so)."""
    shortest = np.argmin(exposures)
    lower_bound = (saturation - black) / (gain * exposures[shortest])
    for i in range(stack.shape[1]):
        total = 0.0
        merged = 0.0
        any_finite = False
        any_unsaturated = False
        for k in range(stack.shape[0]):
            value = np.float64(stack[k, i])
            if not np.isfinite(value):
                continue
            any_finite = True
            if value < saturation:
                any_unsaturated = True
                t = exposures[k]
                total += t
                merged += t * ((value - black) / (gain * t))
        all_saturated = any_finite and not any_unsaturated
        if total > 0:
            radiance[i] = np.float32(merged / total)
        elif all_saturated:
            radiance[i] = np.float32(lower_bound)
        else:
            radiance[i] = np.float32(np.nan)
        valid[i] = total > 0 or all_saturated
        saturated[i] = all_saturated
