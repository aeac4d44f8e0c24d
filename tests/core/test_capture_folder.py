"""Reading a capture: the HDR images resampled onto the texel grid with their noise."""

import numpy as np
import pytest

from pipeline.core.capture_folder import (
    channel_maxima,
    led_channel,
    light_columns,
    radiance_variance,
    resample_radiance,
)
from pipeline.core.errors import InputError
from pipeline.core.exr import read_exr, read_exr_interleaved, write_exr
from pipeline.core.geometry import PinholeCamera, TexelGrid, TexelResampler

SENSOR = {"gain": 2.0, "black_level": 64.0, "saturation": 4000.0, "read_noise": 3.0}
EXPOSURES = [0.002, 0.082]
LEDS = [4, 0, 7]  # not the file's order


def _camera_images(rng):
    """A resampler and ``(L * 3, H, W)`` planes (light-major, RGB), and the same image as
    stored: ``(H, W, C)`` half pixels, channels in the file's (sorted) order."""
    camera = PinholeCamera.look_at((0.05, -0.03, 0.4), width=40, height=30, fov_deg=30.0)
    grid = TexelGrid(24, 0.12)  # wider than the view: some texels fall outside
    planes = rng.uniform(0.0, 30.0, (len(LEDS) * 3, 30, 40)).astype(np.float16)
    planes[planes > 29.0] = np.nan  # saturated in every exposure
    names = [f"{led_channel(led)}.{ch}" for led in LEDS for ch in "RGB"]
    order = np.argsort(names)
    pixels = np.ascontiguousarray(np.moveaxis(planes[order], 0, -1))
    return TexelResampler(camera, grid), planes.astype(np.float32), pixels, \
        tuple(np.array(names)[order])


def _as_resampled(values):
    """The resampler's ``(L * 3, T)`` as ``(T, L, 3)``."""
    return np.moveaxis(values.reshape(len(LEDS), 3, -1), -1, 0)


def test_resampled_radiance_and_variance_are_the_resampler_with_the_noise_model():
    """The fused pass gives what the resampler gives with the sensor's variance as its
    pixel noise model: bilinear values, the weights squared times each pixel's own
    variance, NaN where a weighted pixel is NaN, NaN and inf outside the view; from
    half pixels as stored and from float32 alike."""
    rng = np.random.default_rng(3)
    resampler, planes, pixels, names = _camera_images(rng)
    assert not resampler.inside.all() and resampler.inside.any()
    ref_values, ref_variance = (_as_resampled(a) for a in resampler(
        planes, lambda pixels: radiance_variance(pixels, SENSOR, EXPOSURES)))
    columns = light_columns(names, LEDS)
    for image in (pixels, pixels.astype(np.float32)):
        values, variance = resample_radiance(resampler, image, columns, SENSOR, EXPOSURES)
        np.testing.assert_array_equal(np.isnan(values), np.isnan(ref_values))
        np.testing.assert_allclose(values, ref_values, rtol=1e-6)
        assert np.isnan(values).any() and np.isfinite(values).any()
        np.testing.assert_array_equal(np.isfinite(variance), np.isfinite(ref_variance))
        np.testing.assert_allclose(variance, ref_variance, rtol=1e-6)
        assert (variance[~resampler.inside] == np.inf).all()
    # Only the rows the texels use, as a reader decodes them: the same, bit for bit.
    resampler = TexelResampler(resampler.camera, TexelGrid(16, 0.05))  # a band of the view
    first, stop = resampler.rows
    assert 0 < first < stop < 30
    band = resample_radiance(resampler, pixels[first:stop], columns, SENSOR, EXPOSURES)
    whole = resample_radiance(resampler, pixels, columns, SENSOR, EXPOSURES)
    for a, b in zip(band, whole, strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(InputError, match="rows"):
        resample_radiance(resampler, pixels[first:stop - 1], columns, SENSOR, EXPOSURES)


def test_a_light_threshold_blanks_its_three_channels_before_resampling():
    rng = np.random.default_rng(4)
    resampler, planes, pixels, names = _camera_images(rng)
    threshold = rng.uniform(0.5, 3.0, (len(LEDS), 3)).astype(np.float32)
    values, variance = resample_radiance(resampler, pixels, light_columns(names, LEDS),
                                         SENSOR, EXPOSURES, threshold)
    per_light = planes.reshape(len(LEDS), 3, 30, 40)
    lit = (per_light > threshold[..., None, None]).all(axis=1)  # NaN is not lit
    blanked = np.where(lit[:, None], per_light, np.nan).reshape(planes.shape)
    ref_values, ref_variance = (_as_resampled(a) for a in resampler(
        blanked, lambda pixels: radiance_variance(pixels, SENSOR, EXPOSURES)))
    np.testing.assert_array_equal(np.isnan(values), np.isnan(ref_values))
    np.testing.assert_allclose(values, ref_values, rtol=1e-6)
    np.testing.assert_allclose(variance, ref_variance, rtol=1e-6)
    # Each light is blanked by its own thresholds, its three colours together.
    finite = np.isfinite(values)
    assert (finite.all(-1) == finite.any(-1)).all()
    assert len({int(finite[:, li, 0].sum()) for li in range(len(LEDS))}) == len(LEDS)


def test_a_light_missing_from_the_image_resamples_to_nan():
    rng = np.random.default_rng(5)
    resampler, _, pixels, names = _camera_images(rng)
    columns = light_columns(names, [*LEDS, 9])
    assert (columns[-1] == -1).all() and (columns[:-1] >= 0).all()
    values, variance = resample_radiance(resampler, pixels, columns, SENSOR, EXPOSURES)
    assert np.isnan(values[:, -1]).all() and not np.isfinite(variance[:, -1]).any()
    with pytest.raises(ValueError, match="columns"):
        resample_radiance(resampler, pixels, columns + pixels.shape[2], SENSOR, EXPOSURES)


def test_an_image_is_read_interleaved_and_half_as_stored(tmp_path):
    rng = np.random.default_rng(6)
    channels = {f"led{k:03d}.{ch}": rng.uniform(0, 5, (7, 9)).astype(np.float16)
                for k in range(3) for ch in "RGB"}
    channels["led001.G"][2, 3] = np.nan
    write_exr(tmp_path / "half.exr", channels)
    pixels, names = read_exr_interleaved(tmp_path / "half.exr")
    assert pixels.dtype == np.float16 and pixels.shape == (7, 9, 9)
    for k, name in enumerate(names):
        np.testing.assert_array_equal(pixels[..., k], channels[name])
    band, _ = read_exr_interleaved(tmp_path / "half.exr", (2, 5))
    np.testing.assert_array_equal(band, pixels[2:5])
    with pytest.raises(InputError, match="rows 5:8"):
        read_exr_interleaved(tmp_path / "half.exr", (5, 8))
    maxima = channel_maxima(pixels)
    np.testing.assert_array_equal(maxima, [np.nanmax(channels[n]) for n in names])
    # A file with a float32 channel (radiance beyond half's range) is read as float32.
    channels["led002.B"] = np.full((7, 9), 1e6, np.float32)
    write_exr(tmp_path / "mixed.exr", channels)
    pixels, names = read_exr_interleaved(tmp_path / "mixed.exr")
    assert pixels.dtype == np.float32
    stored = read_exr(tmp_path / "mixed.exr")
    for k, name in enumerate(names):
        np.testing.assert_array_equal(pixels[..., k], stored[name])
    assert channel_maxima(np.full((2, 2, 1), np.nan, np.float16))[0] == -np.inf
