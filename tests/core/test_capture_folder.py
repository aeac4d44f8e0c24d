"""Reading a capture: the HDR images resampled onto the texel grid with their noise."""

import numpy as np

from pipeline.core.capture_folder import radiance_variance, resample_radiance
from pipeline.core.geometry import PinholeCamera, TexelGrid, TexelResampler

SENSOR = {"gain": 2.0, "black_level": 64.0, "saturation": 4000.0, "read_noise": 3.0}
EXPOSURES = [0.002, 0.082]


def _camera_images(rng, lights=3):
    camera = PinholeCamera.look_at((0.05, -0.03, 0.4), width=40, height=30, fov_deg=30.0)
    grid = TexelGrid(24, 0.12)  # wider than the view: some texels fall outside
    planes = rng.uniform(0.0, 30.0, (lights * 3, 30, 40)).astype(np.float32)
    planes[planes > 29.0] = np.nan  # saturated in every exposure
    return TexelResampler(camera, grid), planes


def test_resampled_radiance_and_variance_are_the_resampler_with_the_noise_model():
    """The fused pass gives what the resampler gives with the sensor's variance as its
    pixel noise model: bilinear values, the weights squared times each pixel's own
    variance, NaN where a weighted pixel is NaN, NaN and inf outside the view."""
    rng = np.random.default_rng(3)
    resampler, planes = _camera_images(rng)
    assert not resampler.inside.all() and resampler.inside.any()
    values, variance = resample_radiance(resampler, planes, SENSOR, EXPOSURES)
    ref_values, ref_variance = resampler(
        planes, lambda pixels: radiance_variance(pixels, SENSOR, EXPOSURES))
    np.testing.assert_array_equal(np.isnan(values), np.isnan(ref_values))
    np.testing.assert_allclose(values, ref_values, rtol=1e-6)
    assert np.isnan(values).any() and np.isfinite(values).any()
    np.testing.assert_array_equal(np.isfinite(variance), np.isfinite(ref_variance))
    np.testing.assert_allclose(variance, ref_variance, rtol=1e-6)
    assert (variance[:, ~resampler.inside] == np.inf).all()


def test_a_light_mask_blanks_its_three_channels_before_resampling():
    rng = np.random.default_rng(4)
    resampler, planes = _camera_images(rng)
    planes = np.nan_to_num(planes, nan=1.0)
    mask = rng.uniform(size=(3, 30, 40)) > 0.1  # one per light
    values, variance = resample_radiance(resampler, planes, SENSOR, EXPOSURES, mask)
    blanked = np.where(np.repeat(mask, 3, axis=0), planes, np.nan)
    ref_values, ref_variance = resampler(
        blanked, lambda pixels: radiance_variance(pixels, SENSOR, EXPOSURES))
    np.testing.assert_array_equal(np.isnan(values), np.isnan(ref_values))
    np.testing.assert_allclose(values, ref_values, rtol=1e-6)
    np.testing.assert_allclose(variance, ref_variance, rtol=1e-6)
    # Light 1's mask does not blank light 0's texels.
    assert np.isfinite(values[0]).sum() != np.isfinite(values[3]).sum()
