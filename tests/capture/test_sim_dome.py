"""The simulated dome's cameras: its lenses and sensors as built, and its truth."""

import numpy as np
import pytest

from pipeline.capture.calibration import detect_spot
from pipeline.capture.clock import SimulatedClock
from pipeline.capture.hdr import ResponseCurve
from pipeline.capture.run import SIM_START
from pipeline.capture.sim_dome import Optics, SimulatedDome, WandSpot
from pipeline.core.geometry import PinholeCamera
from pipeline.core.synthetic import make_truth


def dome(optics=None, seed=4, width=128, height=96):
    return SimulatedDome(make_truth("drying", (8, 8), seed=0), SimulatedClock(SIM_START),
                         start=SIM_START, duration_s=1.0, width=width, height=height,
                         seed=seed, optics=optics)


def test_ideal_optics_are_pinholes_with_linear_sensors():
    with dome() as world:
        assert world.optics == Optics()  # real lenses and sensors unless asked otherwise
    with dome(Optics.ideal()) as world:
        assert world.optics.is_ideal
        for cam in world.cameras:
            assert not cam.pinhole.distorted and cam.response.is_identity
            assert cam._vignette is None
        truth = world.optics_truth()
        assert all(c["response"]["strength"] == 0 for c in truth["cameras"])


def test_realistic_optics_differ_per_camera_around_the_design_and_are_the_truth():
    design = Optics()
    assert not design.is_ideal
    with dome(Optics.ideal()) as ideal, dome(design) as real:
        # The same dome is built whatever its lenses.
        for a, b in zip(ideal.truth.cameras, real.truth.cameras, strict=True):
            assert a.focal_px == b.focal_px and a.principal == b.principal
            np.testing.assert_array_equal(a.center, b.center)
            np.testing.assert_array_equal(a.rotation, b.rotation)
        np.testing.assert_array_equal(ideal.truth.leds, real.truth.leds)
        k = np.array([c.pinhole.distortion for c in real.cameras])
        assert len(np.unique(k[:, 0])) == len(k)
        # 16 draws of a spread: within 4 of it from the design, and not all on it.
        spread = np.array(design.distortion_spread)
        assert (np.abs(k - design.distortion) <= 4 * spread + 1e-15).all()
        assert np.abs(k[:, 0].mean() - design.distortion[0]) < 3 * spread[0] / 4
        truth = real.optics_truth()
        for cam, t, built in zip(real.cameras, truth["cameras"], real.truth.cameras,
                                 strict=True):
            assert built.distortion == cam.pinhole.distortion
            assert tuple(t["distortion"].values()) == cam.pinhole.distortion
            assert tuple(t["vignetting"]) == cam.vignetting
            assert t["response"]["strength"] > 0
            np.testing.assert_array_equal(
                ResponseCurve.knee(t["response"]["strength"], t["response"]["black_level"])
                .linear, cam.response.linear)
        assert truth["design"]["distortion"] == list(design.distortion)


def test_a_spot_images_where_the_lens_puts_it():
    """The wand's spot is drawn at the distorted projection, 1-3 pixels off the pinhole's
    near the corners of a 640x480 view; its centroid finds it there."""
    with dome(Optics(), width=640, height=480) as world:
        cam = world.cameras[0]
        pin = cam.pinhole
        pinhole = PinholeCamera(pin.width, pin.height, pin.focal_px, pin.principal,
                                pin.rotation, pin.center)
        for uv in ((60.0, 50.0), (320.0, 240.0), (590.0, 420.0)):
            point = pin.center + 0.5 * pin.rays(np.array(uv))
            image = WandSpot(point, 1e3, 1.0).radiance(cam, ())[..., 0]
            found = np.array(detect_spot(image, min_peak=1.0))
            np.testing.assert_allclose(found, uv, atol=0.02)
            off = np.linalg.norm(pinhole.project(point[None])[0] - uv)
            assert off > 1.0 if uv != (320.0, 240.0) else off < 0.5


@pytest.mark.parametrize("field", ["vignetting", "distortion"])
def test_optics_without_spread_give_every_camera_the_design(field):
    kw = {"distortion_spread": (0.0,) * 5, "vignetting_spread": (0.0,) * 3,
          "response_knee_spread": 0.0}
    with dome(Optics(**kw)) as world:
        values = {tuple(getattr(c.pinhole if field == "distortion" else c, field))
                  for c in world.cameras}
        assert values == {tuple(getattr(Optics(), field))}
