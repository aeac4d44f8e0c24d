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


ADC_CODES = 4096
"""Codes of the dome cameras' 12-bit ADC."""


@dataclass(frozen=True, eq=False)
class ResponseCurve:
    """A camera's response: the linear signal each raw code stands for.

    A linear sensor's raw value is ``black + g L t`` (plus noise); a real
    camera's is ``f(black + g L t)`` for a monotonic ``f``: its analog chain's
    knee, a gamma its firmware applies. This holds ``f``'s inverse at every
    code, in the linear sensor's digital numbers (so the identity is a linear
    sensor), which the HDR merge looks each raw value up in.

    Attributes
    ----------
    linear
        ``(4096,)`` float64, strictly increasing: ``linear[code]``.
    """

    linear: np.ndarray

    def __post_init__(self) -> None:
        linear = np.asarray(self.linear, np.float64)
        if linear.shape != (ADC_CODES,) or not np.isfinite(linear).all() or \
                not (np.diff(linear) > 0).all():
            raise ValueError(f"a response curve must be {ADC_CODES} finite, strictly "
                             "increasing linear values, one per raw code")
        object.__setattr__(self, "linear", linear)

    @classmethod
    def identity(cls) -> ResponseCurve:
        """A linear sensor's."""
        return cls(np.arange(ADC_CODES, dtype=np.float64))

    @classmethod
    def knee(cls, strength: float, black_level: float = 64.0) -> ResponseCurve:
        """A compressive response, ``f(x) = b + S (1 - exp(-a (x - b) / S)) / (1 - exp(-a))``
        above the black level ``b`` (``S`` the codes above it, ``a`` the ``strength``;
        ``f`` keeps ``b`` and full scale); below ``b``, ``f`` goes on with its slope there.
        Its slope is ``a / (1 - exp(-a))`` at black and ``e^-a`` times that at full scale
        (``a = 0.6``: 1.33 and 0.73). ``strength`` 0 is the identity."""
        if not np.isfinite(strength) or strength < 0:
            raise ValueError(f"a knee's strength must be finite and non-negative, got "
                             f"{strength}")
        if strength == 0:
            return cls.identity()
        span = ADC_CODES - 1 - black_level
        y = (np.arange(ADC_CODES) - black_level) / span  # f's output, relative
        scale = 1 - np.exp(-strength)
        with np.errstate(invalid="ignore"):
            x = -np.log1p(-y * scale) / strength
        slope0 = strength / scale
        x = np.where(y >= 0, x, y / slope0)
        return cls(black_level + span * x)

    @property
    def is_identity(self) -> bool:
        return bool((self.linear == np.arange(ADC_CODES)).all())

    def to_linear(self, raw: np.ndarray) -> np.ndarray:
        """Raw codes (integers 0..4095, or NaN) -> float64 linear digital numbers."""
        raw = np.asarray(raw, np.float64)
        out = np.interp(raw, np.arange(ADC_CODES), self.linear)
        return np.where(np.isfinite(raw), out, np.nan)

    def to_raw(self, linear: np.ndarray) -> np.ndarray:
        """``f``: linear digital numbers -> continuous raw codes (before the ADC rounds
        and clips them; beyond the table ``f`` is extended with its end slopes)."""
        linear = np.asarray(linear, np.float64)
        codes = np.interp(linear, self.linear, np.arange(ADC_CODES, dtype=np.float64))
        lo, hi = self.linear[:2], self.linear[-2:]
        codes = np.where(linear < lo[0], (linear - lo[0]) / (lo[1] - lo[0]), codes)
        return np.where(linear > hi[1], ADC_CODES - 1 + (linear - hi[1]) / (hi[1] - hi[0]),
                        codes)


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
