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


# --------------------------------------------------------------------- response
def bracket(strength, rng, pixels=4000, exposures=None):
    """Raw codes of ``pixels`` still pixels (a spread of radiance, like a lit white
    standard's view) through a knee response at a bracket of exposures."""
    from pipeline.capture.camera import _digitize, adc_table
    from pipeline.capture.hdr import ResponseCurve

    curve = ResponseCurve.knee(strength, 64.0)
    t = np.asarray(exposures if exposures is not None else
                   0.32 * 2.0 ** (-np.arange(37)[::-1] / 3))
    radiance = rng.uniform(0.7, 1.3, pixels)
    adc = np.empty(0) if curve.is_identity else adc_table(curve)
    frames = []
    for k, tk in enumerate(t):
        out = np.empty(pixels, np.uint16)
        _digitize(radiance, 3.8e4 * tk, 2.0, 64.0, np.random.default_rng([7, k]), out, adc)
        frames.append(out)
    return np.stack(frames), t, curve


def response_error(fitted, truth, black=64.0, saturation=4000.0):
    """Largest relative error over the used range, the unmeasurable scale divided out."""
    codes = np.arange(4096)
    used = (codes >= black + 0.02 * (saturation - black)) & (codes <= saturation)
    ratio = (fitted.linear[used] - black) / (truth.linear[used] - black)
    return np.abs(ratio / ratio[-1] - 1).max()


@pytest.mark.parametrize("strength", [0.0, 0.6, 1.2])
def test_the_response_is_recovered_from_a_bracket_within_1_percent(strength):
    from pipeline.capture.hdr import fit_response

    frames, t, truth = bracket(strength, np.random.default_rng(1))
    curve, report = fit_response(frames, t, SENSOR)
    assert response_error(curve, truth) < 0.01
    assert report["degree"] == 4 and report["pixels"] == 4000
    # The residual is the noise the weights assume (quantization adds a little).
    assert 0.8 < report["rms_noise"] < 1.2
    assert curve.linear[4000] == pytest.approx(4000.0)  # it keeps the saturation level


def test_a_polynomial_response_of_one_term_is_the_identity_and_must_increase():
    from pipeline.capture.hdr import ResponseCurve

    np.testing.assert_allclose(ResponseCurve.polynomial([1.0, 0, 0, 0], 64.0, 4000.0).linear,
                               np.arange(4096.0), atol=1e-9)
    with pytest.raises(ValueError, match="increasing"):
        ResponseCurve.polynomial([3.5, -7.0, 4.5, 0.0], 64.0, 4000.0)  # dips mid-range


def test_a_response_the_bracket_cannot_determine_is_refused():
    from pipeline.capture.hdr import fit_response
    from pipeline.core.errors import InputError

    frames, t, _ = bracket(0.6, np.random.default_rng(2))
    with pytest.raises(InputError, match="cam7: a response needs 5 positive exposures"):
        fit_response(frames[:4], t[:4], SENSOR, what="cam7")
    with pytest.raises(InputError, match="cam7: the response bracket has 0 pixels"):
        fit_response(np.full_like(frames, 4095), t, SENSOR, what="cam7")
    shuffled = np.random.default_rng(3).permutation(frames, axis=0)  # not one scene
    with pytest.raises(InputError, match="cam7: no increasing response"):
        fit_response(shuffled, t, SENSOR, what="cam7")


def test_the_merge_linearizes_through_the_measured_response():
    """A knee camera's exposures merge to the linear camera's radiance through its curve,
    and to a compressed one without it."""
    from dataclasses import replace

    from pipeline.capture.hdr import fit_response

    rng = np.random.default_rng(4)
    frames, _, truth = bracket(0.6, rng, exposures=T)
    linear, _, _ = bracket(0.0, np.random.default_rng(4), exposures=T)
    fitted, _ = fit_response(*bracket(0.6, np.random.default_rng(5))[:2], SENSOR)
    sensor = SensorResponse(gain=3.8e4, black_level=64.0, saturation=4000.0)
    plain = merge_exposures(list(linear), T, sensor).radiance
    for curve in (truth, fitted):
        merged = merge_exposures(list(frames), T, replace(sensor, linearization=curve)).radiance
        # Up to the scale a bracket cannot measure, and the noise of 4000 pixels.
        scale = np.median(merged / plain)
        assert abs(np.mean(merged / (scale * plain)) - 1) < 2e-3
    unlinearized = merge_exposures(list(frames), T, sensor).radiance
    assert np.median(unlinearized / plain) > 1.05
