"""The temporal characteristic curve phi of the STAF model (paper Eq. 2-3).

phi is stored as ``N`` samples evenly spaced over its domain ``J = [j0, j1]``
and evaluated by linear interpolation, with the effective time clamped to J
(Eq. 3, section 6 "Extrapolation"). This is exactly what a render-time lookup
of the baked ``N x 1`` curve texture with linear filtering at texel centres
computes, so the model, ``staf eval`` and shaders agree by construction.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError


@dataclass(frozen=True)
class PhiCurve:
    """A sampled temporal characteristic curve.

    Attributes
    ----------
    domain
        ``(j0, j1)``, the valid effective-time domain J with ``j1 > j0``.
    samples
        ``(N,)`` float64 values of phi at ``linspace(j0, j1, N)``, N >= 2.
    poly
        Optional polynomial coefficients (highest power first, as
        ``numpy.polyval``) that the samples were taken from, kept for
        provenance (the Columbia database stores phi this way).
    """

    domain: tuple[float, float]
    samples: np.ndarray
    poly: tuple[float, ...] | None = field(default=None)

    def __post_init__(self) -> None:
        j0, j1 = (float(v) for v in self.domain)
        samples = np.asarray(self.samples, dtype=np.float64).reshape(-1)
        if not (np.isfinite(j0) and np.isfinite(j1) and j1 > j0):
            raise InputError(f"phi curve: invalid domain J = [{j0}, {j1}]")
        if samples.size < 2:
            raise InputError(f"phi curve: need at least 2 samples, got {samples.size}")
        if not np.all(np.isfinite(samples)):
            raise InputError("phi curve: non-finite sample values")
        samples.setflags(write=False)
        object.__setattr__(self, "domain", (j0, j1))
        object.__setattr__(self, "samples", samples)
        if self.poly is not None:
            object.__setattr__(self, "poly", tuple(float(c) for c in self.poly))

    @property
    def n_samples(self) -> int:
        return int(self.samples.size)

    @property
    def step(self) -> float:
        """Spacing of the samples in effective time."""
        return (self.domain[1] - self.domain[0]) / (self.n_samples - 1)

    def grid(self) -> np.ndarray:
        """``(N,)`` effective times of the samples."""
        return np.linspace(self.domain[0], self.domain[1], self.n_samples)

    def _locate(self, effective_time):
        j0, _ = self.domain
        x = (np.asarray(effective_time, dtype=np.float64) - j0) / self.step
        x = np.clip(x, 0.0, self.n_samples - 1)
        finite = np.isfinite(x)
        x = np.where(finite, x, 0.0)
        k = np.minimum(x.astype(np.intp), self.n_samples - 2)
        return finite, k, x - k

    def __call__(self, effective_time) -> np.ndarray:
        """phi(clamp_J(t')), any array shape; NaN input gives NaN."""
        finite, k, frac = self._locate(effective_time)
        s = self.samples
        return np.where(finite, s[k] + frac * (s[k + 1] - s[k]), np.nan)

    def at_float32(self, effective_time: np.ndarray) -> np.ndarray:
        """:meth:`__call__` in float32 arithmetic, for finite float32 effective times
        (any shape): the same clamped linear interpolant, a quarter of the memory
        traffic, for callers that evaluate millions of texels and times."""
        samples = np.asarray(self.samples, np.float32)
        x = (effective_time - np.float32(self.domain[0])) * np.float32(1.0 / self.step)
        np.clip(x, 0.0, samples.size - 1, out=x)
        k = np.minimum(x.astype(np.int32), samples.size - 2)
        x -= k
        low = samples[k]
        return low + x * (samples[k + 1] - low)

    def derivative(self, effective_time) -> np.ndarray:
        """d phi / d t' of the interpolant; 0 where t' is clamped (outside J)."""
        t = np.asarray(effective_time, dtype=np.float64)
        _, k, _ = self._locate(t)
        slope = np.diff(self.samples) / self.step
        inside = (t > self.domain[0]) & (t < self.domain[1])
        return np.where(inside, slope[k], 0.0)

    def breakpoints(self, tolerance: float, max_knots: int) -> tuple[np.ndarray, np.ndarray,
                                                                      float]:
        """A piecewise-linear curve with the fewest breakpoints (at most ``max_knots``) that
        stays within ``tolerance`` of this one everywhere.

        For ``K`` breakpoints, they are placed on samples where the curve bends,
        equidistributing ``sqrt |phi''|`` (the density of the best piecewise-linear
        approximation of a smooth function; a step gathers them round it), and their
        values are the least squares fit to the samples; the smallest ``K`` that meets
        ``tolerance`` is found by bisection. Both curves are linear between samples, so
        the error found at the samples is exact.

        Returns
        -------
        ``(s, values, error)``: the breakpoints as fractions of J in [0, 1] (ascending,
        0 and 1 among them), the curve's values there and the largest difference from
        this curve (the best reached with ``max_knots`` when ``tolerance`` is not).
        """
        if max_knots < 2:
            raise ValueError(f"max_knots must be at least 2, got {max_knots}")
        samples = self.samples
        x = np.linspace(0.0, 1.0, samples.size)
        bend = np.zeros(samples.size)
        if samples.size > 2:
            second = np.abs(np.diff(samples, 2))
            bend[1:-1] = np.sqrt(second / max(second.max(), 1e-300))
        # A floor keeps breakpoints on flat stretches too, so that no segment is vast.
        density = bend + 0.02 * max(bend.mean(), 1e-12) + 1e-12
        cumulative = np.concatenate([[0.0], np.cumsum((density[1:] + density[:-1]) / 2)])
        cumulative /= cumulative[-1]

        def fit(k):
            # On samples: between two the curve is linear, so no breakpoint is needed
            # there (and each hat function below then meets a sample).
            at = np.unique(np.round(np.interp(np.linspace(0, 1, k), cumulative, x)
                                    * (samples.size - 1)).astype(int))
            knots = x[at]
            # Hat functions at the knots, evaluated at the samples: least squares values.
            hats = np.stack([np.interp(x, knots, np.eye(knots.size)[i])
                             for i in range(knots.size)], -1)
            values = np.linalg.lstsq(hats, samples, rcond=None)[0]
            return knots, values, float(np.abs(hats @ values - samples).max())

        low, high = 2, min(max_knots, samples.size)
        best = fit(high)
        if best[2] > tolerance:
            return best
        while low < high:
            mid = (low + high) // 2
            candidate = fit(mid)
            if candidate[2] <= tolerance:
                best, high = candidate, mid
            else:
                low = mid + 1
        return best

    def reparametrized(
        self, value_scale: float, value_shift: float, arg_scale: float, arg_shift: float
    ) -> PhiCurve:
        """The curve ``s -> value_scale * phi(arg_scale * s + arg_shift) + value_shift``.

        Exact for the sampled representation: samples keep their relative
        positions; only the domain and values change. Used by the STAF gauge
        normalization (Eq. 7-8).
        """
        if not arg_scale > 0:
            raise ValueError(f"arg_scale must be positive, got {arg_scale}")
        j0, j1 = self.domain
        domain = ((j0 - arg_shift) / arg_scale, (j1 - arg_shift) / arg_scale)
        return PhiCurve(domain, value_scale * self.samples + value_shift)

    def resampled(self, domain: tuple[float, float], n_samples: int | None = None) -> PhiCurve:
        """Samples of this curve (clamped outside its domain) over another domain."""
        n = n_samples or self.n_samples
        return PhiCurve(domain, self(np.linspace(domain[0], domain[1], n)))

    @classmethod
    def from_function(
        cls, func: Callable[[np.ndarray], np.ndarray], domain: tuple[float, float], n: int = 256
    ) -> PhiCurve:
        """Sample ``func`` at ``n`` points over ``domain``."""
        return cls(domain, func(np.linspace(domain[0], domain[1], n)))

    @classmethod
    def from_polynomial(cls, coeffs, domain: tuple[float, float], n: int = 256) -> PhiCurve:
        """Sample a polynomial (highest power first) over ``domain``."""
        coeffs = tuple(float(c) for c in coeffs)
        samples = np.polyval(coeffs, np.linspace(domain[0], domain[1], n))
        return cls(domain, samples, poly=coeffs)

    def to_json(self) -> dict:
        out = {"domain": list(self.domain), "samples": [float(v) for v in self.samples]}
        if self.poly is not None:
            out["poly"] = list(self.poly)
        return out

    @classmethod
    def from_json(cls, data: dict, source: str = "phi") -> PhiCurve:
        try:
            return cls(tuple(data["domain"]), np.asarray(data["samples"], dtype=np.float64),
                       data.get("poly"))
        except InputError as exc:  # well-formed but impossible: name the file and curve
            raise InputError(f"{source}: {str(exc).removeprefix('phi curve: ')}") from None
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{source}: malformed phi curve ({exc})") from None
