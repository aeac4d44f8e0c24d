import numpy as np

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
