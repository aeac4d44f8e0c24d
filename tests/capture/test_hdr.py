import numpy as np
import pytest

from pipeline.capture.hdr import SensorResponse, merge_exposures

SENSOR = SensorResponse(gain=1.0, black_level=64.0, saturation=4000.0)
T = (0.002, 0.082)


def expose(radiance, t, rng=None, read_noise=0.0):
    """12-bit raw values of a linear sensor (shot noise when rng is given)."""
    signal = SENSOR.gain * radiance * t
    if rng is not None:
        signal = rng.poisson(signal).astype(np.float64) + rng.normal(0, read_noise, signal.shape)
    return np.clip(np.round(signal + SENSOR.black_level), 0, 4095)


def test_linear_within_1_percent_over_the_covered_range():
    # From where the long exposure has ~100 DN of signal to where the short
    # one saturates: the dynamic range the two exposures cover together.
    levels = np.geomspace(100 / T[1], 0.9 * (SENSOR.saturation - 64) / T[0], 30)
    radiance = np.repeat(levels, 2000)  # 2000 noisy shots per level
    rng = np.random.default_rng(0)
    raw = [expose(radiance, t, rng, read_noise=2.0) for t in T]
    hdr = merge_exposures(raw, T, SENSOR)
    assert hdr.valid.all() and not hdr.saturated.any()
    # Linearity is a property of the mean response: shot noise (10% per shot at
    # 100 DN) averages to < 0.3% over 2000 shots.
    ratio = hdr.radiance.reshape(30, 2000).mean(axis=1) / levels
    np.testing.assert_allclose(ratio, 1.0, atol=0.01)


def test_noise_free_merge_is_exact_and_uses_the_long_exposure():
    radiance = np.array([10.0, 1000.0, 40000.0, 1.5e6])
    raw = [expose(radiance, t) for t in T]
    hdr = merge_exposures(raw, T, SENSOR)
    # Rounding to whole DN: relative error at most 0.5 / (L t) of the exposure used.
    np.testing.assert_allclose(hdr.radiance, radiance, rtol=0.5 / (radiance * T[0]).min() + 1e-6)
    assert not hdr.saturated.any()


def test_saturated_exposures_are_excluded_not_averaged():
    radiance = np.array([100000.0])  # 8200 DN in the long exposure: saturated
    raw = [expose(radiance, t) for t in T]
    assert raw[1][0] >= SENSOR.saturation
    hdr = merge_exposures(raw, T, SENSOR)
    assert hdr.radiance[0] == pytest.approx((raw[0][0] - 64) / T[0])


def test_all_saturated_gives_a_flagged_lower_bound_and_missing_gives_nan():
    raw = [np.array([4095.0, np.nan]), np.array([4095.0, np.nan])]
    hdr = merge_exposures(raw, T, SENSOR)
    assert hdr.saturated.tolist() == [True, False]
    assert hdr.valid.tolist() == [True, False]
    assert hdr.radiance[0] == pytest.approx((4000 - 64) / T[0], rel=1e-6)
    assert np.isnan(hdr.radiance[1])


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="exposure"):
        merge_exposures([np.zeros(2)], (0.0,), SENSOR)
    with pytest.raises(ValueError, match="2 images but 1"):
        merge_exposures([np.zeros(2), np.zeros(2)], (0.1,), SENSOR)
    with pytest.raises(ValueError, match="no images"):
        merge_exposures([], (), SENSOR)
    with pytest.raises(ValueError, match="different shapes"):
        merge_exposures([np.zeros(2), np.zeros(3)], T, SENSOR)
