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
    stack = np.stack([np.asarray(im, np.float64) for im in images])
    if stack.shape[0] != exposures.size:
        raise ValueError(f"{stack.shape[0]} images but {exposures.size} exposure times")
    if not (exposures > 0).all():
        raise ValueError(f"exposure times must be positive, got {exposures.tolist()}")
    t = exposures.reshape((-1,) + (1,) * (stack.ndim - 1))
    finite = np.isfinite(stack)
    unsaturated = finite & (stack < sensor.saturation)
    estimate = (np.where(finite, stack, 0.0) - sensor.black_level) / (sensor.gain * t)
    weight = np.where(unsaturated, t, 0.0)
    total = weight.sum(axis=0)
    merged = (weight * estimate).sum(axis=0) / np.where(total > 0, total, 1.0)
    all_saturated = finite.any(axis=0) & ~unsaturated.any(axis=0)
    # Saturated everywhere: the shortest exposure's value bounds the radiance from below.
    shortest = np.argmin(exposures)
    lower_bound = (sensor.saturation - sensor.black_level) / (sensor.gain * exposures[shortest])
    radiance = np.where(total > 0, merged, np.where(all_saturated, lower_bound, np.nan))
    valid = (total > 0) | all_saturated
    return HdrImage(radiance.astype(np.float32), valid, all_saturated)
