import numpy as np
import pytest

from pipeline.capture.calibration import (
    MirrorBall,
    bundle_adjust,
    calibrate_capture,
    detect_spot,
    levenberg_marquardt,
    locate_leds,
)
from pipeline.capture.camera import render_spots
from pipeline.capture.dome import default_dome
from pipeline.capture.run import run_capture
from pipeline.capture.session import wand_positions
from pipeline.core.errors import InputError
from pipeline.core.geometry import GeometricCalibration, PinholeCamera, left_jacobian, rotation_exp


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def angle_deg(a, b):
    return np.degrees(np.arccos(np.clip(np.sum(unit(a) * unit(b), axis=-1), -1, 1)))


def test_rotation_exp_is_a_rotation_and_its_left_jacobian_is_exact():
    rng = np.random.default_rng(0)
    for omega in [np.zeros(3), rng.normal(0, 0.01, 3), rng.normal(0, 1.0, 3)]:
        R = rotation_exp(omega)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        # Exp(omega + d) = Exp(J_l d) Exp(omega) to first order in d.
        d = rng.normal(0, 1e-6, 3)
        lhs = rotation_exp(omega + d)
        rhs = rotation_exp(left_jacobian(omega) @ d) @ R
        assert np.abs(lhs - rhs).max() < 1e-11


@pytest.mark.parametrize("sigma", [0.8, 1.0, 1.5])
def test_spot_centre_is_subpixel_accurate(sigma):
    pin = PinholeCamera.look_at((0, 0, 1.0), width=40, height=30)
    rng = np.random.default_rng(1)
    errors = []
    for _ in range(50):
        uv = rng.uniform([8, 8], [32, 22])
        image = render_spots(pin, uv[None], 1000.0, sigma)
        image += rng.normal(0, 0.5, image.shape)  # peak/noise ~ 200-400
        found = detect_spot(image, min_peak=20.0)
        errors.append(np.subtract(found, uv))
    # Centroid noise of a 9x9 window: sigma_noise * sqrt(sum of offset^2) / flux.
    offsets = np.arange(-4, 5)
    sigma_c = 0.5 * np.sqrt(9 * np.sum(offsets**2)) / 1000.0
    errors = np.asarray(errors)
    assert np.sqrt(np.mean(errors**2)) < 1.5 * sigma_c
    assert np.abs(errors).max() < 4.5 * sigma_c


def test_spot_detection_refuses_dark_border_and_unusable_windows():
    pin = PinholeCamera.look_at((0, 0, 1.0), width=40, height=30)
    rng = np.random.default_rng(2)
    dark = rng.normal(0, 1.0, (30, 40))
    assert detect_spot(dark, min_peak=20.0) is None
    edge = render_spots(pin, np.array([[1.5, 15.0]]), 1000.0, 1.0)
    assert detect_spot(edge, min_peak=20.0) is None
    spot = render_spots(pin, np.array([[20.0, 15.0]]), 1000.0, 1.0)
    saturated = spot.copy()
    saturated[15, 19] = np.nan  # a pixel without usable exposure inside the window
    assert detect_spot(saturated, min_peak=20.0, valid=np.isfinite(saturated)) is None
    # The window is off-centre by half a pixel here: the cut tail biases it by < 1e-4 px.
    assert detect_spot(spot, min_peak=20.0) == pytest.approx((20.0, 15.0), abs=1e-4)


def _perturbed(cameras, rng):
    out = []
    for cam in cameras:
        out.append(PinholeCamera(
            cam.width, cam.height, cam.focal_px * (1 + rng.normal(0, 0.02)),
            tuple(np.asarray(cam.principal) + rng.normal(0, 2.0, 2)),
            rotation_exp(rng.normal(0, np.radians(0.5), 3)) @ cam.rotation,
            cam.center + rng.normal(0, 0.003, 3)))
    return out


def test_bundle_adjustment_recovers_cameras_from_exact_observations():
    rng = np.random.default_rng(3)
    nominal = default_dome().nominal_cameras(128, 96)
    truth = _perturbed(nominal, rng)
    stage = wand_positions(steps=5)
    obs = np.stack([cam.project(stage) for cam in truth])
    inside = (obs > 4).all(-1) & (obs[..., 0] < 124) & (obs[..., 1] < 92)
    obs[~inside] = np.nan
    obs[0, np.flatnonzero(inside[0])[0]] += 25.0  # a gross mis-detection: an outlier
    result = bundle_adjust(nominal, obs, stage, pixel_sigma=0.01, stage_sigma_m=1e-6)
    assert result.outliers == 1
    assert result.rms_px < 1e-3
    for cam, true in zip(result.cameras, truth, strict=True):
        assert np.linalg.norm(cam.center - true.center) < 1e-5
        assert cam.focal_px == pytest.approx(true.focal_px, rel=1e-5)
        np.testing.assert_allclose(cam.rotation, true.rotation, atol=1e-6)


def test_bundle_adjustment_recovers_lenses_and_board_poses_from_exact_observations():
    """Cameras with distorted lenses, the wand and a ChArUco board at 11 poses: the joint
    solve finds every lens, camera and pose from the nominal dome and rough poses."""
    from pipeline.capture.board import BoardSpec, board_poses
    from pipeline.capture.calibration import BoardViews
    from pipeline.capture.sim_dome import Optics

    rng = np.random.default_rng(5)
    nominal = default_dome().nominal_cameras(128, 96)
    optics = Optics()
    truth = [PinholeCamera(c.width, c.height, c.focal_px, c.principal, c.rotation, c.center,
                           optics.draw(rng)[0]) for c in _perturbed(nominal, rng)]
    stage = wand_positions(steps=5)
    spec = BoardSpec()
    poses = board_poses(spec, [18.0, 90.0, 162.0, 234.0, 306.0])[:11]

    def inside(uv):
        return (uv > 2).all(-1) & (uv[..., 0] < 126) & (uv[..., 1] < 94)

    wand = np.stack([cam.project(stage) for cam in truth])
    wand[~inside(wand)] = np.nan
    corners = np.stack([np.stack([cam.project(p.points(spec.corners)) for p in poses])
                        for cam in truth])
    facing = np.array([[(cam.center - p.translation) @ -p.rotation[:, 2] > 0 for p in poses]
                       for cam in truth])
    corners[~inside(corners) | ~facing[..., None]] = np.nan
    # Where the operator was asked to put the board: 3 mm and 2 degrees off.
    rough = [type(p)(rotation_exp(rng.normal(0, np.radians(2), 3)) @ p.rotation,
                     p.translation + rng.normal(0, 0.003, 3)) for p in poses]
    result = bundle_adjust(nominal, wand, stage, board=BoardViews(spec.corners, corners, rough),
                           pixel_sigma=0.01, stage_sigma_m=1e-6)
    assert result.outliers == 0 and result.rms_px < 1e-4
    for cam, true in zip(result.cameras, truth, strict=True):
        assert np.linalg.norm(cam.center - true.center) < 1e-6
        np.testing.assert_allclose(cam.distortion, true.distortion, atol=1e-4)
        g = np.stack(np.meshgrid(np.arange(0, 129, 16.0), np.arange(0, 97, 16.0)), -1)
        points = true.center + true.rays(g.reshape(-1, 2))
        np.testing.assert_allclose(cam.project(points), g.reshape(-1, 2), atol=1e-5)
    for pose, true in zip(result.board_poses, poses, strict=True):
        np.testing.assert_allclose(pose.translation, true.translation, atol=1e-7)
        np.testing.assert_allclose(pose.rotation, true.rotation, atol=1e-7)
    # A pinhole solve of the same views cannot fit them.
    pinhole = bundle_adjust(nominal, wand, stage, board=BoardViews(spec.corners, corners,
                                                                   rough),
                            distortion=False, pixel_sigma=0.01, stage_sigma_m=1e-6)
    assert pinhole.rms_px > 0.01 and all(c.distortion == (0.0,) * 5 for c in pinhole.cameras)


def test_levenberg_marquardt_reaches_the_minimum_of_stiff_problems():
    """Rosenbrock's valley, and a linear problem whose columns' scales span 8 decades (as
    a bundle adjustment's do: a 20 µm stage prior beside pixel residuals): the first to
    its exact minimizer, the second to within the stopping rule (a step lowering the
    cost by less than 1e-12 of it) of its minimum cost."""
    x = levenberg_marquardt(lambda v: np.array([10 * (v[1] - v[0] ** 2), 1 - v[0]]),
                            lambda v: np.array([[-20 * v[0], 10.0], [-1.0, 0.0]]),
                            np.array([-1.2, 1.0]))
    np.testing.assert_allclose(x, [1.0, 1.0], atol=1e-9)
    rng = np.random.default_rng(0)
    A = rng.normal(size=(300, 40)) * np.logspace(-4, 4, 40)
    b = rng.normal(size=300)
    exact = np.linalg.lstsq(A, b, rcond=None)[0]
    x = levenberg_marquardt(lambda v: A @ v - b, lambda v: A, np.zeros(40))
    minimum = 0.5 * np.sum((A @ exact - b) ** 2)
    # The cost exceeds the minimum by exactly half the squared distance of the fits.
    assert 0.5 * np.sum((A @ (x - exact)) ** 2) < 1e-12 * minimum
    with pytest.raises(ValueError, match="unknown loss 'huber'"):
        levenberg_marquardt(lambda v: v, lambda v: np.eye(1), np.zeros(1), loss="huber")


def test_levenberg_marquardt_soft_l1_is_scipys_robust_cost():
    """A line through points with gross outliers: the soft L1 minimizer is scipy's (the same
    cost, both solved to convergence), and far nearer the line than least squares."""
    from scipy.optimize import least_squares

    rng = np.random.default_rng(1)
    t = np.linspace(0, 1, 60)
    y = 2.0 + 3.0 * t + rng.normal(0, 0.1, t.size)
    y[::10] += 8.0

    def residuals(v):
        return (v[0] + v[1] * t - y) / 0.1

    def jacobian(v):
        return np.column_stack([np.ones_like(t), t]) / 0.1

    robust = levenberg_marquardt(residuals, jacobian, np.zeros(2), loss="soft_l1")
    reference = least_squares(residuals, np.zeros(2), jac=jacobian, loss="soft_l1",
                              f_scale=3.0, xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    np.testing.assert_allclose(robust, reference, atol=1e-7)
    plain = levenberg_marquardt(residuals, jacobian, np.zeros(2))
    assert np.abs(robust - [2, 3]).max() < 0.1 < np.abs(plain - [2, 3]).max()


def test_bundle_adjustment_needs_eight_observations_per_camera():
    nominal = default_dome().nominal_cameras(64, 48)[:2]
    obs = np.full((2, 5, 2), np.nan)
    with pytest.raises(InputError, match="camera 0 keeps 0 wand positions and 0 board "
                                         "corners; at least 8"):
        bundle_adjust(nominal, obs, np.zeros((5, 3)))


def test_mirror_ball_highlights_obey_the_reflection_law_and_rays_find_the_led():
    ball = MirrorBall((0.0, 0.0, 0.02), 0.02)
    dome = default_dome()
    cams = dome.nominal_cameras(256, 192)
    leds = dome.leds[dome.upper_hemisphere_leds(10.0)]
    for cam in cams[:4]:
        x = ball.highlight_points(cam.center, leds)
        n = unit(x - np.asarray(ball.center))
        to_eye, to_led = unit(cam.center - x), unit(leds - x)
        np.testing.assert_allclose(np.sum(n * to_eye, -1), np.sum(n * to_led, -1), atol=1e-9)
        np.testing.assert_allclose(np.sum(np.cross(to_eye, to_led) * n, -1), 0.0, atol=1e-9)
        origin, direction, ok = ball.reflected_rays(cam, cam.project(x))
        assert ok.all()
        off = leds - origin
        off -= np.sum(off * direction, -1, keepdims=True) * direction
        assert np.linalg.norm(off, axis=-1).max() < 1e-8
    # Exact highlights seen by all cameras locate every LED (prior at the wrong place).
    hl = np.stack([c.project(ball.highlight_points(c.center, leds)) for c in cams])
    found = locate_leds(cams, hl, ball, leds + 0.005, prior_sigma_m=0.05)
    assert found.located.all()
    assert angle_deg(found.positions, leds).max() < 0.01


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """A calibration capture of the simulated dome at the default 128x96 with real lenses
    and sensors, calibrated with and without modelling the lenses."""
    from pipeline.capture.sim_dome import Optics

    out = tmp_path_factory.mktemp("calibration") / "capture"
    run_capture(out, frames=1, interval_s=60.0, sim="drying", white_shots=1, texels=8, seed=4,
                optics=Optics())
    pinhole = calibrate_capture(out, distortion=False)
    return calibrate_capture(out), GeometricCalibration.read(out / "truth" / "calibration.json"), \
        pinhole, out


def distortion_field_px(camera: PinholeCamera, step: float = 2.0) -> np.ndarray:
    """``(N, 2)`` how far the lens moves each point of the frame (a grid over it, its edges
    included), in pixels: the pixel minus where a pinhole would image its ray."""
    from pipeline.core.geometry import undistort

    g = np.stack(np.meshgrid(np.arange(0, camera.width + step / 2, step),
                             np.arange(0, camera.height + step / 2, step)), -1).reshape(-1, 2)
    xy = undistort((g - np.asarray(camera.principal)) / camera.focal_px, camera.distortion)
    return g - (xy * camera.focal_px + np.asarray(camera.principal))


def test_calibration_against_simulator_truth(calibrated):
    """Must show (128x96, distorted lenses): reprojection RMS < 0.3 px, the lenses'
    distortion within 0.1 px over the frame, centres within 1 mm, light directions within
    0.2 degrees; and ignoring the lenses misses all but the first."""
    cal, truth, pinhole, _ = calibrated
    report = cal.report["cameras"]
    assert report["rms_reprojection_px"] < 0.3
    assert report["board_rms_px"] < 0.3 and report["wand_rms_px"] < 0.05
    assert min(report["observations"]) >= 50
    assert cal.report["board"]["poses_seen"] == cal.report["board"]["poses"]
    centre_error = [np.linalg.norm(a.center - b.center)
                    for a, b in zip(cal.cameras, truth.cameras, strict=True)]
    assert max(centre_error) < 1e-3
    for a, b in zip(cal.cameras, truth.cameras, strict=True):
        assert a.focal_px == pytest.approx(b.focal_px, rel=0.005)
        assert np.abs(np.subtract(a.principal, b.principal)).max() < 1.0
        moved = distortion_field_px(b)
        assert np.linalg.norm(moved, axis=-1).max() > 0.5  # the lens is there to find
        assert np.linalg.norm(distortion_field_px(a) - moved, axis=-1).max() < 0.1
    worse = [np.linalg.norm(a.center - b.center)
             for a, b in zip(pinhole.cameras, truth.cameras, strict=True)]
    assert max(worse) > 1e-3 and np.mean(worse) > 2 * np.mean(centre_error)
    leds = np.flatnonzero(pinhole.led_located)
    assert angle_deg(pinhole.leds[leds], truth.leds[leds]).max() > 0.4
    leds = np.flatnonzero(cal.led_located)
    assert leds.size == 80
    assert angle_deg(cal.leds[leds], truth.leds[leds]).max() < 0.2
    # The design alone would be off by more than that: calibration is doing the work.
    nominal = default_dome().leds[leds]
    assert angle_deg(nominal, truth.leds[leds]).max() > 0.4


def test_calibration_file_round_trips_and_rejects_damage(calibrated, tmp_path):
    cal, _, _, _ = calibrated
    path = cal.write(tmp_path / "calibration.json")
    back = GeometricCalibration.read(path)
    for a, b in zip(cal.cameras, back.cameras, strict=True):
        np.testing.assert_array_equal(a.rotation, b.rotation)
        assert a.focal_px == b.focal_px and a.distortion == b.distortion
    np.testing.assert_array_equal(back.leds, cal.leds)
    text = path.read_text().replace('"focal_px"', '"focal"', 1)
    (tmp_path / "bad.json").write_text(text)
    with pytest.raises(InputError, match=r"bad\.json: camera 0"):
        GeometricCalibration.read(tmp_path / "bad.json")


def test_calibrate_refuses_a_folder_that_is_not_a_capture(tmp_path):
    with pytest.raises(InputError, match="no such capture folder"):
        calibrate_capture(tmp_path / "missing")
    (tmp_path / "capture.json").write_text('{"format": "staf-tsvbrdf", "version": 1}')
    with pytest.raises(InputError, match="not a capture folder"):
        calibrate_capture(tmp_path)


def test_calibrate_refuses_a_bad_stage_repeatability_and_writes_nothing(calibrated, tmp_path):
    import json
    import os

    *_, capture = calibrated
    copy = tmp_path / "capture"
    copy.mkdir()
    for entry in capture.iterdir():
        if entry.name not in ("capture.json", "calibration.json"):
            os.symlink(entry, copy / entry.name)
    manifest = json.loads((capture / "capture.json").read_text())
    for bad in (0, -2e-5, "20 um", True):
        manifest["plan"]["stage_repeatability_m"] = bad
        (copy / "capture.json").write_text(json.dumps(manifest))
        with pytest.raises(InputError, match=r"capture\.json: plan\.stage_repeatability_m "
                                             r"must be a positive number of metres"):
            calibrate_capture(copy)
        assert not (copy / "calibration.json").exists()
