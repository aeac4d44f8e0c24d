import numpy as np
import pytest

from pipeline.capture.camera import FlatSample, SimulatedCamera
from pipeline.core.geometry import PinholeCamera, TexelGrid, resample_view


def asymmetric(x, y):
    """Kd varies along x and y differently, so flips and transposes show."""
    p = np.zeros((*np.shape(x), 5))
    p[..., 0] = 0.5 + 4.0 * x + 1.0 * y
    p[..., 4] = 0.1
    return p


def test_texel_grid_rows_start_at_the_top():
    g = TexelGrid(4, 0.08)
    pts = g.points()
    assert pts.shape == (4, 4, 3)
    assert pts[0, 0, 1] > pts[-1, 0, 1] and pts[0, 0, 0] < pts[0, -1, 0]
    np.testing.assert_allclose(pts[0, 0, :2], [-0.03, 0.03])
    d = g.directions_to([0.0, 0.0, 1.0])
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0)


def test_resampled_oblique_view_recovers_the_texture():
    """Render an oblique view of a known albedo ramp and resample it back to texels."""
    led = np.array([[0.0, 0.0, 1.0]])
    pin = PinholeCamera.look_at((0.25, -0.2, 0.4), width=160, height=120, fov_deg=18.0)
    cam = SimulatedCamera("c", 0, pin, FlatSample(0.06, asymmetric), led)
    radiance = cam.radiance({0})
    grid = TexelGrid(12, 0.05)
    rgb, ok = resample_view(radiance, pin, grid)
    assert ok.all() and rgb.shape == (12, 12, 3)
    values = rgb[..., 0]
    np.testing.assert_array_equal(resample_view(radiance[..., 0], pin, grid)[0], values)
    # Expected: albedo / pi * cos / d^2 at the texel centres.
    pts = grid.points()
    to_led = led[0] - pts
    d2 = (to_led**2).sum(-1)
    expected = asymmetric(pts[..., 0], pts[..., 1])[..., 0] / np.pi * (to_led[..., 2] /
                                                                        np.sqrt(d2)) / d2
    # Bilinear interpolation of a smooth image: error of order (pixel size)^2.
    np.testing.assert_allclose(values, expected, rtol=0.01)


def test_texels_outside_the_view_or_next_to_bad_pixels_are_masked():
    pin = PinholeCamera.look_at((0.0, 0.0, 0.5), width=20, height=20, fov_deg=5.0)
    image = np.ones((20, 20))
    grid = TexelGrid(8, 0.2)  # larger than the view
    values, ok = resample_view(image, pin, grid)
    assert ok.any() and not ok.all()
    assert np.isnan(values[~ok]).all()
    # Spoil the pixel under one usable texel: that texel (only) must drop out.
    r, c = np.argwhere(ok)[0]
    u, v = pin.project(grid.points()[r, c][None])[0]
    usable = np.ones((20, 20), bool)
    usable[int(v), int(u)] = False
    _, ok2 = resample_view(image, pin, grid, valid=usable)
    assert not ok2[r, c] and ok2.sum() >= ok.sum() - 4


# A strongly distorted lens (barrel, with decentring), and the dome camera's pose.
LENS = (-0.32, 0.21, 1.1e-3, -7e-4, -0.05)


def _lens_camera(distortion=LENS, width=640, height=480):
    pin = PinholeCamera.look_at((0.2, -0.3, 0.4), width=width, height=height, fov_deg=40.0)
    return PinholeCamera(pin.width, pin.height, pin.focal_px, (331.7, 236.2), pin.rotation,
                         pin.center, distortion)


def _opencv_intrinsics(cam):
    """OpenCV's camera matrix: its pixel centres are at integers, ours at integer + 0.5."""
    return np.array([[cam.focal_px, 0, cam.principal[0] - 0.5],
                     [0, cam.focal_px, cam.principal[1] - 0.5], [0, 0, 1]])


def test_projection_through_the_lens_is_opencvs():
    import cv2

    cam = _lens_camera()
    rng = np.random.default_rng(3)
    # Points over the whole view, and beyond its corners (the polynomial still holds).
    uv0 = rng.uniform([-40, -40], [680, 520], (500, 2))
    points = cam.center + cam.rays(uv0) * rng.uniform(0.2, 1.5, (500, 1))
    rvec = cv2.Rodrigues(cam.rotation)[0]
    tvec = -cam.rotation @ cam.center
    expected = cv2.projectPoints(points, rvec, tvec, _opencv_intrinsics(cam),
                                 np.array(LENS))[0][:, 0] + 0.5
    np.testing.assert_allclose(cam.project(points), expected, rtol=0, atol=1e-9)
    np.testing.assert_allclose(cam.project(points), uv0, rtol=0, atol=1e-9)


def test_rays_undo_the_lens_as_opencv_does():
    import cv2

    cam = _lens_camera()
    v, u = np.mgrid[0:480:7, 0:640:9] + 0.5
    uv = np.stack([u, v], -1).reshape(-1, 2)
    ours = cam.rays(uv)
    xy = cv2.undistortPointsIter(uv[:, None] - 0.5, _opencv_intrinsics(cam), np.array(LENS),
                                 None, None, (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS,
                                              100, 1e-14))[:, 0]
    theirs = np.concatenate([xy, np.ones((len(xy), 1))], -1) @ cam.rotation
    theirs /= np.linalg.norm(theirs, axis=-1, keepdims=True)
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-10)
    # The pixel rays are these rays at the pixel centres; a pinhole's need no iteration.
    np.testing.assert_allclose(cam.pixel_rays()[::7, ::9].reshape(-1, 3), ours, atol=1e-15)
    pinhole = _lens_camera((0.0,) * 5)
    assert not pinhole.distorted and cam.distorted
    np.testing.assert_allclose(pinhole.project(pinhole.center + pinhole.rays(uv)), uv,
                               atol=1e-9)


def test_rays_past_the_fold_of_the_lens_are_nan():
    """Barrel distortion folds back beyond some radius: pixels past its image have no ray."""
    from pipeline.core.geometry import distort, undistort

    k1 = -0.5  # x (1 + k1 x^2) peaks at x = 1 / sqrt(-3 k1), where it images 0.5443
    x = np.array([[0.0, 0.0], [0.5, 0.0], [0.54, 0.0], [0.55, 0.0], [np.nan, 0.1]])
    xy = undistort(x, (k1, 0, 0, 0, 0))
    assert np.isfinite(xy[:3]).all() and np.isnan(xy[3:]).all()
    np.testing.assert_allclose(distort(xy[:3], (k1, 0, 0, 0, 0)), x[:3], atol=1e-13)


def test_distortion_round_trips_through_the_calibration_file(tmp_path):
    from pipeline.core.errors import InputError
    from pipeline.core.geometry import GeometricCalibration

    cal = GeometricCalibration([_lens_camera(), _lens_camera((0.0,) * 5)], np.zeros((2, 3)),
                               np.ones(2, bool))
    cal.write(tmp_path / "calibration.json")
    back = GeometricCalibration.read(tmp_path / "calibration.json")
    assert back.cameras[0].distortion == LENS
    assert back.cameras[0].to_dict()["distortion"] == dict(zip(
        ("k1", "k2", "p1", "p2", "k3"), LENS, strict=True))
    # A file from before distortion was recorded reads as pinholes.
    d = _lens_camera().to_dict()
    del d["distortion"]
    assert PinholeCamera.from_dict(d).distortion == (0.0,) * 5
    for bad in ({"k4": 0.1}, {"k1": float("nan")}, {"k1": "x"}, [0.1]):
        with pytest.raises(InputError, match="camera 3"):
            PinholeCamera.from_dict({**d, "distortion": bad}, "camera 3")


def _waves(x, y):
    """Kd in waves of 2 cm: a lens's displacement shows as a change of value."""
    p = np.zeros((*np.shape(x), 5))
    p[..., 0] = 0.5 + 0.3 * np.sin(2 * np.pi * x / 0.02) * np.cos(2 * np.pi * y / 0.02)
    p[..., 4] = 0.1
    return p


def test_texels_resample_through_the_lens():
    """A wide, distorted lens's view resamples to the texture; ignoring its lens does not."""
    led = np.array([[0.0, 0.0, 1.0]])
    grid = TexelGrid(24, 0.1)
    pin = PinholeCamera.look_at((0.12, -0.1, 0.2), width=640, height=480, fov_deg=40.0)
    lens = PinholeCamera(pin.width, pin.height, pin.focal_px, pin.principal, pin.rotation,
                         pin.center, (-0.25, 0.08, 5e-4, -3e-4, 0.0))
    radiance = SimulatedCamera("c", 0, lens, FlatSample(0.12, _waves), led).radiance({0})
    values, ok = resample_view(radiance[..., 0], lens, grid)
    wrong, ok_wrong = resample_view(radiance[..., 0], pin, grid)
    assert ok.all() and ok_wrong.all()
    pts = grid.points()
    to_led = led[0] - pts
    d2 = (to_led**2).sum(-1)
    expected = _waves(pts[..., 0], pts[..., 1])[..., 0] / np.pi * to_led[..., 2] / d2**1.5
    # Bilinear interpolation of waves 35-70 pixels long (0.12% off for a pinhole's view);
    # at the grid's corners the lens moves the image by 5 pixels, a fifth of a wave.
    assert np.abs(values - expected).max() < 0.004 * expected.max()
    assert np.abs(wrong - expected).max() > 0.05 * expected.max()
