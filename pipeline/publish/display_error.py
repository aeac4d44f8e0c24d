"""What an encoding's error in the parameters does to the image (issue 39).

A texel's parameters are carried to what a viewer sees: the paper's BRDF
(:func:`pipeline.core.brdf.rho_normalized`) under one distant light of unit
irradiance, for each (light, view) pair of :data:`DIRECTIONS`, gives the
radiance ``L = rho_n cos_i`` (1 = a white standard lit head-on), linear
Rec.709; the OCIO config's default display and view (what
:func:`pipeline.core.color.display_image` shows) turn it into display code
values, in steps of an 8-bit display (255 = white). One step is about one
just-noticeable difference: 8 bits a channel is where banding in smooth
gradients stops being visible on an SDR display, so the budgets
(:data:`pipeline.publish.encoding.DISPLAY_BUDGET`) are stated in those steps.

The error of a texel at a time is the largest over the directions and the
three display channels; an asset's is summarised over texels and times by
its 99.9th percentile (:data:`PERCENTILE`: lossy codecs err most at a few
edges, which one texel in a thousand may show) and its maximum.

:class:`Sensitivity` is the first-order form used to choose encodings: per
texel, time and parameter, the largest display change per unit change of
that parameter over the directions and channels, so that the error of
changes ``delta`` is at most ``sum_k G_k |delta_k|`` to first order (each
texture is tried against it without rendering again);
:func:`display_error` renders both sets of parameters, for the whole
asset's final check.
"""

from __future__ import annotations

import numpy as np

from ..core.params import N_PARAMETERS, PARAMETER_MINIMUM

#: (light, view) directions as (theta_i, phi_i, theta_o, phi_o) in degrees from the
#: normal: a head-on light, the specular peak at 45 and at 75 degrees, a head-on
#: view, a view across the plane of incidence, and a grazing light.
DIRECTIONS = ((0, 0, 45, 0), (45, 0, 45, 180), (75, 0, 75, 180), (60, 0, 0, 0),
              (30, 0, 60, 90), (80, 0, 30, 0))
#: The percentile of the texels' and times' errors that summarises an asset.
PERCENTILE = 99.9
#: Display steps: code values of an 8-bit display.
STEPS = 255.0
#: Texels x times rendered at once (the (chunk, directions, 3) temporaries stay small).
CHUNK = 1 << 16


def directions() -> tuple[np.ndarray, np.ndarray]:
    """``(D, 3)`` unit light and view directions of :data:`DIRECTIONS` (z the normal)."""
    angles = np.radians(np.asarray(DIRECTIONS, np.float64))

    def unit(theta, phi):
        return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                         np.cos(theta)], -1)

    return unit(angles[:, 0], angles[:, 1]), unit(angles[:, 2], angles[:, 3])


class _Display:
    """The default display and view of the OCIO config, as code values (float)."""

    def __init__(self):
        import PyOpenColorIO as ocio

        from ..core.color import RENDER_SPACE, display_view, ocio_config

        config = ocio_config()
        display, view = display_view(config)
        self.name = f"{display} / {view}"
        self._cpu = config.getProcessor(ocio.DisplayViewTransform(
            src=RENDER_SPACE, display=display, view=view)).getDefaultCPUProcessor()

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        """``(..., 3)`` scene-linear to code values in [0, 255] (not rounded)."""
        out = np.ascontiguousarray(rgb, np.float32).copy()
        self._cpu.applyRGB(out)
        return np.clip(out, 0.0, 1.0) * np.float32(STEPS)


def _radiance(params: np.ndarray, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """``(n, 5)`` clamped parameters to ``(n, D, 3)`` radiance ``rho_n cos_i``."""
    from ..core.brdf import rho_normalized

    p = params[:, None, :].astype(np.float64)
    rho = rho_normalized(p[..., :3], p[..., 3], p[..., 4], wi, wo)
    return (rho * wi[:, 2][None, :, None]).astype(np.float32)


def _chunks(n: int):
    for start in range(0, n, CHUNK):
        yield slice(start, min(n, start + CHUNK))


def _flat(params: np.ndarray) -> np.ndarray:
    params = np.asarray(params, np.float32)
    if params.shape[-1] != N_PARAMETERS:
        raise ValueError(f"parameters need a last axis of {N_PARAMETERS}, got {params.shape}")
    return np.maximum(params.reshape(-1, N_PARAMETERS),
                      np.asarray(PARAMETER_MINIMUM, np.float32))


def display_error(exact: np.ndarray, stored: np.ndarray) -> np.ndarray:
    """The display error of ``stored`` parameters against ``exact``, per texel and time.

    Parameters
    ----------
    exact, stored
        ``(..., 5)`` parameters (clamped to
        :data:`~pipeline.core.params.PARAMETER_MINIMUM` here, as a renderer does).

    Returns
    -------
    ``(...)`` float32: the largest difference over :data:`DIRECTIONS` and the display's
    channels, in 8-bit display steps.
    """
    shape = np.shape(exact)[:-1]
    a, b = _flat(exact), _flat(stored)
    if a.shape != b.shape:
        raise ValueError(f"exact {np.shape(exact)} and stored {np.shape(stored)} differ")
    wi, wo = directions()
    display = _Display()
    out = np.empty(a.shape[0], np.float32)
    for sl in _chunks(a.shape[0]):
        diff = display(_radiance(b[sl], wi, wo)) - display(_radiance(a[sl], wi, wo))
        out[sl] = np.abs(diff).max(axis=(1, 2))
    return out.reshape(shape)


def summary(errors: np.ndarray) -> dict:
    """``{"p99.9": ..., "max": ...}`` of display errors (steps), over every value given."""
    errors = np.asarray(errors, np.float64).reshape(-1)
    if not np.isfinite(errors).all():
        return {f"p{PERCENTILE:g}": float("inf"), "max": float("inf")}
    return {f"p{PERCENTILE:g}": float(np.percentile(errors, PERCENTILE)),
            "max": float(errors.max(initial=0.0))}


class Sensitivity:
    """How far each parameter moves the display, per texel and time.

    Parameters
    ----------
    params
        ``(n, T, 5)`` the exact model's parameters at ``T`` times for ``n`` texels.

    Attributes
    ----------
    gain
        ``(n, T, 5)`` float32: per unit change of each parameter, the largest display
        change (steps) over the directions and channels, to first order: the radiance's
        derivative (exact, from the BRDF) through the display's (a forward difference
        of the view transform per linear channel).
    display
        The OCIO display and view used.

    :meth:`rendered_error` renders other parameters against the exact ones, whose
    display values are kept.
    """

    def __init__(self, params: np.ndarray):
        from ..core.brdf import half_angle, rho_normalized

        params = np.asarray(params)
        n, T = params.shape[:2]
        flat = _flat(params)
        wi, wo = directions()
        cos_i = wi[:, 2].astype(np.float32)
        theta_h = half_angle(wi, wo)
        self._display = display = _Display()
        self.display = display.name
        self._directions = wi, wo
        gain = np.empty((flat.shape[0], N_PARAMETERS), np.float32)
        self._codes = np.empty((flat.shape[0], len(DIRECTIONS), 3), np.float32)
        for sl in _chunks(flat.shape[0]):
            p = flat[sl]
            radiance = _radiance(p, wi, wo)                                     # (m, D, 3)
            base = self._codes[sl] = display(radiance)
            # d code / d L_c for each linear channel c: (m, D, out, c).
            step = np.maximum(np.float32(1e-3) * radiance, np.float32(1e-5))
            slope = np.empty((*radiance.shape, 3), np.float32)
            for c in range(3):
                moved = radiance.copy()
                moved[..., c] += step[..., c]
                slope[..., c] = (display(moved) - base) / step[..., c:c + 1]
            # dL_c/dp: Kd_c moves channel c by cos_i; Ks and sigma move all three alike.
            lobe = (rho_normalized(0.0, 1.0, p[:, None, 4].astype(np.float64), wi, wo)
                    * wi[:, 2]).astype(np.float32)                               # (m, D)
            for k in range(3):
                gain[sl, k] = np.abs(slope[..., k] * cos_i[None, :, None]).max(axis=(1, 2))
            through_all = slope.sum(-1)                                          # (m, D, out)
            d_sigma = lobe * p[:, 3:4] * np.float32(2) * (theta_h.astype(np.float32) ** 2) \
                / np.maximum(p[:, 4:5], np.float32(1e-4)) ** 3
            gain[sl, 3] = np.abs(through_all * lobe[..., None]).max(axis=(1, 2))
            gain[sl, 4] = np.abs(through_all * d_sigma[..., None]).max(axis=(1, 2))
        self.gain = gain.reshape(n, T, N_PARAMETERS)

    def error(self, delta: np.ndarray, ks) -> np.ndarray:
        """``(n, T)`` first-order display error (steps) of changes ``delta`` (``(n, T,
        len(ks))``) of the parameters ``ks``: ``sum_k gain_k |delta_k|`` (inf where a
        change is not finite)."""
        delta = np.abs(np.asarray(delta, np.float32))
        with np.errstate(invalid="ignore", over="ignore"):
            out = np.einsum("ntk,ntk->nt", self.gain[..., list(ks)], delta)
        return np.where(np.isfinite(out), out, np.inf)

    def rendered_error(self, stored: np.ndarray) -> np.ndarray:
        """``(n, T)`` :func:`display_error` of ``stored`` (``(n, T, 5)``) parameters
        against the exact ones."""
        b = _flat(stored)
        if b.shape[0] != self._codes.shape[0]:
            raise ValueError(f"stored {np.shape(stored)} is not the exact parameters' shape")
        out = np.empty(b.shape[0], np.float32)
        for sl in _chunks(b.shape[0]):
            diff = self._display(_radiance(b[sl], *self._directions)) - self._codes[sl]
            out[sl] = np.abs(diff).max(axis=(1, 2))
        return out.reshape(self.gain.shape[:2])


__all__ = ["DIRECTIONS", "PERCENTILE", "Sensitivity", "directions", "display_error",
           "summary"]
