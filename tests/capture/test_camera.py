import numpy as np
import pytest

from pipeline.capture.camera import Camera, FlatSample, SimulatedCamera
from pipeline.capture.controller import SerialController
from pipeline.capture.hdr import SensorResponse, merge_exposures
from pipeline.capture.sim_controller import SimulatedDomeController
from pipeline.core.errors import DeviceError
from pipeline.core.geometry import PinholeCamera

LEDS = np.array([[0.3, 0.0, 1.0], [-0.5, 0.2, 0.6], [0.0, 0.0, -1.0]])


def white(x, y):
    """A white Lambertian sample: Kd = 1, no specular lobe."""
    p = np.zeros((*np.shape(x), 5))
    p[..., :3] = 1.0
    p[..., 4] = 0.1
    return p


def camera(sample=None, **kw):
    pin = PinholeCamera.look_at((0.0, 0.0, 0.8), width=40, height=30, fov_deg=20.0)
    return SimulatedCamera("cam0", 0, pin, sample or FlatSample(0.1, white), LEDS, **kw)


def test_projection_and_rays_agree():
    pin = PinholeCamera.look_at((0.4, -0.3, 0.5), width=64, height=48, fov_deg=30)
    uv = pin.project(np.zeros((1, 3)))
    np.testing.assert_allclose(uv[0], pin.principal, atol=1e-9)
    rays = pin.pixel_rays()
    pts = pin.center + 0.7 * rays[::7, ::5].reshape(-1, 3)
    v, u = np.mgrid[0:48:7, 0:64:5] + 0.5
    np.testing.assert_allclose(pin.project(pts), np.stack([u.ravel(), v.ravel()], 1), atol=1e-9)


def test_white_lambertian_radiance_is_cos_over_d2_over_pi():
    cam = camera()
    L = cam.radiance({0})
    rays = cam.pinhole.pixel_rays()
    hit = cam.pinhole.center + (-cam.pinhole.center[2] / rays[..., 2])[..., None] * rays
    to_led = LEDS[0] - hit
    d2 = (to_led**2).sum(-1)
    expected = (to_led[..., 2] / np.sqrt(d2)) / d2 / np.pi
    inside = (np.abs(hit[..., :2]) <= 0.05).all(-1)
    assert inside.mean() > 0.1
    assert L.shape == (30, 40, 3)
    np.testing.assert_allclose(L[inside], np.repeat(expected[inside, None], 3, 1), rtol=1e-12)
    assert (L[~inside] == 0).all()
    assert (cam.radiance({2}) == 0).all()  # an LED below the sample lights nothing
    np.testing.assert_allclose(cam.radiance({0, 1}), L + cam.radiance({1}), rtol=1e-12)


def test_sensor_noise_black_level_and_saturation():
    cam = camera(read_noise=2.0, sensor=SensorResponse(gain=2e5))
    cam.open()
    signal = cam.sensor.gain * cam.radiance({0}) * 0.002
    frames = []
    for trigger in range(200):
        cam.expose(trigger, {0}, 0.002)
        frames.append(cam.read_frame().astype(np.float64))
    frames = np.array(frames)
    inside = signal > 0
    mean, var = frames.mean(0), frames.var(0)
    # Poisson shot noise plus read noise around gain L t + black level.
    # 5 standard errors of a 200-frame mean of Poisson(signal) + N(0, 2^2).
    tol = 5 * np.sqrt((signal[inside] + 4) / len(frames))
    assert (np.abs(mean[inside] - signal[inside] - 64) < tol).all()
    np.testing.assert_allclose(var[inside].mean(), (signal[inside] + 4).mean(), rtol=0.05)
    cam.expose(999, {0}, 10.0)
    assert (cam.read_frame()[inside] == 4095).all()


def test_trigger_protocol_of_the_camera():
    cam = camera()
    assert isinstance(cam, Camera)
    with pytest.raises(DeviceError, match="cam0: not open"):
        cam.wait_for_trigger(0.01)
    with cam:
        with pytest.raises(DeviceError, match=r"cam0: no trigger within 0\.01 s"):
            cam.wait_for_trigger(0.01)
        with pytest.raises(DeviceError, match="no triggered frame"):
            cam.read_frame()
        with pytest.raises(DeviceError, match="exposure must be positive"):
            cam.set_exposure(0.0)
        cam.expose(5, {0})
        assert cam.wait_for_trigger(0.01) == 5
        assert cam.read_frame().dtype == np.uint16
        with pytest.raises(DeviceError):
            cam.read_frame()  # each trigger gives one frame


def test_dome_controller_triggers_the_simulated_cameras():
    """Driver -> serial bytes -> simulated controller -> simulated camera, and HDR."""
    # Gain chosen so that the long exposure stays below saturation here.
    cams = [camera(seed=1, radiance_gain=1e5), camera(seed=2, radiance_gain=1e5)]
    cams[1].index = 1

    def on_trigger(event):
        for cam in cams:
            if cam.index in event.cameras:
                exposure = event.exposures_us[event.cameras.index(cam.index)] * 1e-6
                cam.expose(event.trigger_id, event.lights_on, exposure)

    raw = {}
    with SimulatedDomeController(led_count=3, camera_count=2, on_trigger=on_trigger) as sim:
        with SerialController(sim.port, timeout=5.0) as ctl:
            for cam in cams:
                cam.open()
            ctl.light_on(0)
            for t_us in (2_000, 82_000):
                ctl.set_exposure([0, 1], t_us)
                info = ctl.trigger([0, 1])
                for cam in cams:
                    assert cam.wait_for_trigger(5.0) == info.trigger_id
                    raw[cam.index, t_us] = cam.read_frame()
    hdr = merge_exposures([raw[0, 2_000], raw[0, 82_000]], (0.002, 0.082), cams[0].sensor)
    L = cams[0].radiance({0})
    inside = L > 0
    # ~2200 DN in the long exposure: 2% shot noise per pixel, far less on average.
    np.testing.assert_allclose(hdr.radiance[inside], L[inside], rtol=0.1)
    assert hdr.radiance[inside].mean() == pytest.approx(L[inside].mean(), rel=0.01)


def test_sensor_noise_either_side_of_the_poisson_limit():
    """Below POISSON_LIMIT electrons shot noise is drawn as Poisson, above it as its
    Gaussian limit: the mean and the variance are continuous across it, dark pixels
    carry read noise alone, and the rounding adds 1/12 DN^2."""
    from pipeline.capture.camera import POISSON_LIMIT, _digitize

    n, read_noise = 400_000, 2.0
    rng = np.random.default_rng(11)
    for electrons in (0.0, 0.5, 3.0, POISSON_LIMIT - 1, POISSON_LIMIT + 1, 1000.0):
        out = np.empty(n, np.uint16)
        _digitize(np.full(n, electrons / 7.0), 7.0, read_noise, 64.0, rng, out, np.empty(0))
        counts = out.astype(np.float64) - 64.0
        var = electrons + read_noise**2 + 1 / 12
        # 5 standard errors of the mean and of the variance (Gaussian: var * sqrt(2 / n)).
        assert abs(counts.mean() - electrons) < 5 * np.sqrt(var / n), electrons
        assert abs(counts.var() - var) < 5 * var * np.sqrt(2 / n), electrons


# ------------------------------------------------------------------ lens and response
def test_a_knee_response_keeps_black_and_full_scale_and_compresses_between():
    from pipeline.capture.hdr import ResponseCurve

    a = 0.6
    curve = ResponseCurve.knee(a, 64.0)
    lin = curve.linear
    assert lin[64] == pytest.approx(64.0, abs=1e-12) and lin[4095] == pytest.approx(4095.0)
    # f's slope (codes per linear number) is a / (1 - e^-a) at black, e^-a that at the top.
    slope0 = a / (1 - np.exp(-a))
    assert 1 / (lin[65] - lin[64]) == pytest.approx(slope0, rel=1e-3)
    assert 1 / (lin[4095] - lin[4094]) == pytest.approx(slope0 * np.exp(-a), rel=1e-3)
    assert (np.diff(lin) > 0).all() and (lin[65:4095] < np.arange(65, 4095)).all()
    # Below black f goes on with its slope there.
    np.testing.assert_allclose(np.diff(lin[:65]), 1 / slope0, rtol=1e-12)
    codes = np.arange(4096.0)
    np.testing.assert_allclose(curve.to_raw(curve.to_linear(codes)), codes, atol=1e-9)
    np.testing.assert_allclose(curve.to_raw(curve.to_linear(codes[100:-1] + 0.37)),
                               codes[100:-1] + 0.37, atol=1e-9)
    assert np.isnan(curve.to_linear(np.array([np.nan]))).all()
    assert ResponseCurve.knee(0.0).is_identity and not curve.is_identity
    for bad in (np.arange(4095.0), np.r_[np.arange(4095.0), 4094.0], np.full(4096, np.nan)):
        with pytest.raises(ValueError, match="response curve"):
            ResponseCurve(bad)
    with pytest.raises(ValueError, match="strength"):
        ResponseCurve.knee(-0.1)


def test_the_sensor_digitizes_through_its_response():
    """The mean raw code of a noisy signal is f averaged over the signal's noise."""
    from pipeline.capture.camera import _digitize, adc_table
    from pipeline.capture.hdr import ResponseCurve

    curve = ResponseCurve.knee(0.6, 64.0)
    n, read_noise = 400_000, 2.0
    rng = np.random.default_rng(5)
    for electrons in (10.0, 200.0, 1500.0, 3800.0):
        out = np.empty(n, np.uint16)
        _digitize(np.full(n, electrons / 7.0), 7.0, read_noise, 64.0, rng, out, adc_table(curve))
        var = electrons + read_noise**2
        x = 64.0 + electrons + np.sqrt(var) * np.linspace(-8, 8, 4001)
        density = np.exp(-0.5 * np.linspace(-8, 8, 4001) ** 2)
        expected = np.sum(np.clip(curve.to_raw(x), 0, 4095) * density) / density.sum()
        spread = np.sqrt(var) * (curve.to_raw(64.0 + electrons + 1) - curve.to_raw(64.0 +
                                                                                electrons))
        assert abs(out.mean() - expected) < 5 * np.sqrt(spread**2 + 1 / 12) / np.sqrt(n) + 1e-3
    linear = np.empty(n, np.uint16)
    _digitize(np.full(n, 200 / 7.0), 7.0, read_noise, 64.0, rng, linear, np.empty(0))
    assert out.mean() - linear.mean() > 100  # the knee is not the identity


def test_vignetting_darkens_the_image_away_from_the_principal_point():
    pin = PinholeCamera.look_at((0.0, 0.0, 0.8), width=40, height=30, fov_deg=20.0)
    plain = SimulatedCamera("c", 0, pin, FlatSample(0.3, white), LEDS)
    vignetting = (-2.5, 1.5, 0.3)
    dim = SimulatedCamera("c", 0, pin, FlatSample(0.3, white), LEDS, vignetting=vignetting)
    v, u = np.mgrid[0:30, 0:40] + 0.5
    r2 = ((u - pin.principal[0]) ** 2 + (v - pin.principal[1]) ** 2) / pin.focal_px**2
    share = 1 - 2.5 * r2 + 1.5 * r2**2 + 0.3 * r2**3
    np.testing.assert_allclose(dim.radiance({0}), plain.radiance({0}) * share[..., None],
                               rtol=1e-12)
    assert share.min() < 0.95
    with pytest.raises(ValueError, match="no light at the corners"):
        SimulatedCamera("c", 0, pin, FlatSample(0.3, white), LEDS, vignetting=(-50.0, 0, 0))
