"""Photometric calibration against a white diffuse standard (paper section 4.1).

A white Lambertian standard (spectralon) is captured under every light/camera
pair. Its radiance is ``E / pi`` for the irradiance ``E`` of that light at
that texel, so dividing a sample's radiance by the standard's, captured with
the same light, camera and geometry, gives the BRDF in white-standard units
(``rho_n``, DESIGN.md section 2): a white Lambertian sample reads 1, and the
LED intensities, their falloff and the cameras' gains cancel.

The standard's images are averaged over several shots, which makes the
reference far less noisy than a single capture of the sample.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.errors import InputError


@dataclass
class WhiteStandard:
    """Reference radiance of the white standard per (light, camera) pair.

    Attributes
    ----------
    min_fraction
        Reference texels darker than this fraction of the pair's brightest
        texel (grazing or unlit) do not normalize: the ratio would be noise.
    min_radiance
        Nor do reference texels below this absolute radiance: a pair that lights
        nothing (a grazing LED) has only noise, whose brightest texel is noise
        too. Use a few times the sensor's dark noise
        (:meth:`~pipeline.capture.hdr.SensorResponse.dark_noise`).
    """

    min_fraction: float = 0.02
    min_radiance: float = 0.0
    _reference: dict[tuple[int, int], np.ndarray] = field(default_factory=dict, repr=False)

    def add(self, led: int, camera: int, shots) -> None:
        """Record the standard under ``led`` seen by ``camera``.

        Parameters
        ----------
        shots
            Sequence of ``(H, W)`` or ``(H, W, 3)`` merged radiance images of
            the standard (one or more shots of the same pair; they are averaged).
        """
        stack = np.stack([np.asarray(s, np.float64) for s in shots])
        if stack.ndim not in (3, 4):
            raise InputError(f"white standard: shots of LED {led}, camera {camera} must be "
                             f"(H, W) or (H, W, 3) images, got {stack.shape[1:]}")
        self._reference[(led, camera)] = np.nanmean(stack, axis=0)

    def pairs(self) -> list[tuple[int, int]]:
        return sorted(self._reference)

    def normalize(self, led: int, camera: int, radiance: np.ndarray):
        """``rho_n`` of a sample's radiance image under ``led`` from ``camera``.

        Returns
        -------
        (rho_n, valid) : float32 image of the radiance's shape (NaN where not
        valid) and a bool mask of that shape. The darkness threshold is per
        colour channel.

        Raises
        ------
        InputError
            When the pair was never calibrated, or the image sizes differ.
        """
        ref = self._reference.get((led, camera))
        if ref is None:
            raise InputError(f"white standard: no calibration for LED {led}, camera {camera}")
        radiance = np.asarray(radiance, np.float64)
        if radiance.shape != ref.shape:
            raise InputError(f"white standard: LED {led}, camera {camera}: image is "
                             f"{radiance.shape}, calibration {ref.shape}")
        axes = tuple(range(ref.ndim if ref.ndim == 2 else 2))
        with np.errstate(invalid="ignore"):
            bright = np.nan_to_num(np.nanmax(np.where(np.isfinite(ref), ref, np.nan), axis=axes))
        valid = (np.isfinite(ref) & (ref > self.min_fraction * bright) &
                 (ref > self.min_radiance) & np.isfinite(radiance))
        with np.errstate(divide="ignore", invalid="ignore"):
            rho = np.where(valid, radiance / ref, np.nan)
        return rho.astype(np.float32), valid
