"""The cameras' response, and merging the two exposures of a light/camera pair into
linear radiance (section 4.1).

The dome takes every light/camera image twice (default 2 ms and 82 ms). A
12-bit raw value is ``I = clip(round(f(g L t + b + noise)), 0, 4095)`` for
radiance ``L``, exposure ``t``, gain ``g``, black level ``b`` and the camera's
response ``f`` (the identity for a linear sensor; a real camera's is measured
from a bracket of exposures, :func:`fit_response`, and held as a
:class:`ResponseCurve`). Per pixel the merge

- drops every exposure at or above the saturation level (its value says only
  "at least this bright") and every exposure without a valid value;
- linearizes the rest through the camera's measured response, ``f^-1(I)``;
- estimates ``L_k = (f^-1(I_k) - b) / (g t_k)`` from each remaining exposure and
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
    """A 12-bit sensor as its camera's SDK describes it, and its measured response.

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
    linearization
        The camera's response, when it is not linear (:func:`fit_response`): raw
        values are looked up in it before they are merged.
    """

    gain: float = 1.0
    black_level: float = 64.0
    saturation: float = 4000.0
    read_noise: float = 2.0
    linearization: ResponseCurve | None = None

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

    @classmethod
    def polynomial(cls, coefficients, black_level: float, saturation: float) -> ResponseCurve:
        """The inverse response ``black + span * sum_k c_k x^k`` (``k = 1..D``,
        ``x = (code - black) / span``, ``span = saturation - black``) that
        :func:`fit_response` finds, over every code: below black it goes on with its
        slope there; past the saturation level, where no bracket measures it, with
        its slope at saturation (the merge never reads those codes as values).

        Raises
        ------
        ValueError
            When that is not increasing over the codes (no response can be).
        """
        c = np.asarray(coefficients, np.float64)
        span = float(saturation) - float(black_level)
        x = (np.arange(ADC_CODES) - black_level) / span
        powers = np.arange(1, c.size + 1)
        inside = np.clip(x, 0.0, 1.0)
        value = (inside[:, None] ** powers) @ c
        slope0, slope1 = c[0], float(powers @ c)  # d(value)/dx at 0 and 1
        value = np.where(x < 0, x * slope0, np.where(x > 1, value + (x - 1) * slope1, value))
        return cls(black_level + span * value)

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
        The sensor's response (default :class:`SensorResponse`): its raw values
        are linearized through ``sensor.linearization`` first, when it has one.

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
    linear = np.empty(0) if sensor.linearization is None else sensor.linearization.linear
    _merge(stack, exposures, float(sensor.black_level), float(sensor.gain),
           float(sensor.saturation), linear, radiance, valid, saturated)
    return HdrImage(radiance.reshape(shape), valid.reshape(shape), saturated.reshape(shape))


@numba.njit(nogil=True, cache=True)  # compiled at set-up (staf compile-kernels)
def _merge(stack, exposures, black, gain, saturation, linear, radiance, valid, saturated):
    """:func:`merge_exposures` per pixel: ``stack`` ``(K, N)`` raw values, outputs ``(N,)``;
    ``linear``: :attr:`ResponseCurve.linear` to look raw values up in (linearly between
    codes), or empty for a linear sensor.

    Float64 throughout, each sum in exposure order, so a pixel's radiance is what the
    same arithmetic on whole arrays gives; one pass instead of a dozen ``(K, N)``
    temporaries (a 1300x1030 RGB pair took 0.35 s so)."""
    shortest = np.argmin(exposures)
    top = saturation
    if linear.size:
        top = _lookup(linear, saturation)
    lower_bound = (top - black) / (gain * exposures[shortest])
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
                if linear.size:
                    value = _lookup(linear, value)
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


@numba.njit(nogil=True, cache=True)
def _lookup(linear, value):
    """``linear`` at a raw value (between codes: linearly; clamped to the codes)."""
    x = min(max(value, 0.0), linear.size - 1.0)
    k = min(int(x), linear.size - 2)
    return linear[k] + (x - k) * (linear[k + 1] - linear[k])


def fit_response(frames, exposures_s, sensor: SensorResponse, *, degree: int = 4,
                 what: str = "camera") -> tuple[ResponseCurve, dict]:
    """A camera's response from raw frames of a still scene at a bracket of exposures.

    Mitsunaga and Nayar's model: the inverse response is a polynomial, ``linear(z) =
    black + span * sum_k c_k x^k`` (``k = 1..degree``, ``x = (z - black) / span``,
    ``span = saturation - black``: no light reads black), scaled so that it keeps
    the saturation level (a bracket measures the response up to a factor, which the
    white standard divides out). A pixel of exposure ``E_i`` read ``z_ij`` at ``t_j``
    gives ``linear(z_ij) - black = E_i t_j``; with each ``E_i`` projected out, the
    coefficients are the total least-squares solution (the smallest generalized
    eigenvector of the residual over the signal, so no coefficient's scale decides
    it), each value weighed by its shot and read noise, in three rounds.

    OpenCV's ``CalibrateDebevec`` and ``CalibrateRobertson`` take 8-bit images only:
    on the 12-bit brackets of the dome's white standard (square-root encoded to 8
    bits) they were 7.6% and 20% off the simulator's truth, where this was 0.35%
    (16 cameras at 128x96, ``benchmarks/bench_calibration.py``); on single brackets
    it is 0.1-0.7% for knees of strength 0 to 1.2. Degree 4 is what the data
    determine: 6 and 8 were 0.4% and 2.6% off on the same frames.

    Parameters
    ----------
    frames
        ``(K, ...)`` raw codes of the same pixels (any shape, colour channels as
        pixels) at the K exposures.
    exposures_s
        ``(K,)`` exposure times (seconds).
    sensor
        Its black level, saturation level and read noise.
    what
        Names the camera in errors.

    Returns
    -------
    (ResponseCurve, report) : the curve and ``{"degree", "coefficients", "pixels",
    "rms_noise"}`` (the fit's residual RMS in noise standard deviations).

    Raises
    ------
    InputError
        Naming ``what``, when the bracket cannot determine the response: too few
        exposures, too few pixels seen unsaturated above the dark noise at two of
        them or more, or no increasing response fits.
    """
    import scipy.linalg

    from ..core.errors import InputError

    t = np.asarray(exposures_s, np.float64)
    z = np.asarray(frames, np.float64).reshape(t.size, -1)
    if t.size < degree + 1 or not (t > 0).all():
        raise InputError(f"{what}: a response needs {degree + 1} positive exposures or more, "
                         f"got {t.size}")
    black, top = float(sensor.black_level), float(sensor.saturation)
    span = top - black
    usable = np.isfinite(z) & (z < top) & (z > black + 3 * sensor.read_noise)
    keep = usable.sum(axis=0) >= 2
    if keep.sum() < 100:
        raise InputError(f"{what}: the response bracket has {int(keep.sum())} pixels seen "
                         "at two exposures or more; at least 100 are needed")
    z, usable = z[:, keep].T, usable[:, keep].T  # (N, K)
    x = np.where(usable, (z - black) / span, 0.0)
    powers = x[..., None] ** np.arange(1, degree + 1)  # (N, K, D)
    signal = x * span  # a linear sensor's, the first round's weights
    for _ in range(3):
        w = np.where(usable, 1.0 / (np.maximum(signal, 0.0) + sensor.read_noise**2), 0.0)
        wt = w * t
        weighted = powers * w[..., None]
        G = np.einsum("nkc,nkd->cd", weighted, powers)
        v = np.einsum("nk,nkc->nc", wt, powers)
        M = G - np.einsum("nc,nd->cd", v / (wt * t).sum(axis=1)[:, None], v)
        _, vectors = scipy.linalg.eigh(M, G)
        c = vectors[:, 0] / vectors[:, 0].sum()  # keeps the saturation level
        signal = span * (powers @ c)
    exposure = (wt * signal).sum(axis=1) / (wt * t).sum(axis=1)
    residual = np.where(usable, (signal - exposure[:, None] * t) * np.sqrt(w), 0.0)
    try:
        curve = ResponseCurve.polynomial(c, black, top)
    except ValueError:
        raise InputError(f"{what}: no increasing response fits the bracket (is the scene "
                         "still, and lit the same at every exposure?)") from None
    return curve, {"degree": degree, "coefficients": [float(v) for v in c],
                   "pixels": int(keep.sum()),
                   "rms_noise": float(np.sqrt((residual**2).sum() / usable.sum()))}
