"""The ChArUco board: its design, poses, rendering in the simulator, and its corners."""

import numpy as np
import pytest

from pipeline.capture.board import BoardPose, BoardSpec, board_poses, detect_corners
from pipeline.capture.clock import SimulatedClock
from pipeline.capture.run import SIM_START
from pipeline.capture.sim_dome import BoardScene, Optics, SimulatedDome
from pipeline.core.errors import InputError
from pipeline.core.synthetic import make_truth


def test_a_board_spec_refuses_what_cannot_be_printed_or_found():
    spec = BoardSpec()
    assert spec.size_m == pytest.approx((0.18, 0.15))
    assert spec.corners.shape == ((6 - 1) * (5 - 1), 3)
    np.testing.assert_allclose(spec.corners[0], [0.03, 0.03, 0.0])
    assert BoardSpec.from_dict(spec.to_dict()) == spec
    for kw, match in (({"squares": (2, 5)}, "3x3"), ({"marker_m": 0.03}, "smaller"),
                      ({"dictionary": "DICT_6X6_50"}, "unknown dictionary"),
                      ({"squares": (12, 10)}, "do not fit")):
        with pytest.raises(InputError, match=match):
            BoardSpec(**kw)
    with pytest.raises(InputError, match=r"plan\.board: malformed"):
        BoardSpec.from_dict({"squares": [6]}, "plan.board")
    image = spec.image(10)
    assert image.shape == (50, 60) and set(np.unique(image)) == {0.0, 1.0}


def test_poses_face_where_they_are_asked_to():
    spec = BoardSpec()
    flat = BoardPose.facing(spec, (0.01, -0.02, 0.0))
    np.testing.assert_allclose(flat.points(np.array([[0.09, 0.075, 0.0]])),
                               [[0.01, -0.02, 0.0]], atol=1e-15)
    np.testing.assert_allclose(-flat.rotation[:, 2], [0, 0, 1], atol=1e-15)
    assert np.linalg.det(flat.rotation) == pytest.approx(1.0)
    tilted = BoardPose.facing(spec, (0, 0, 0), 45.0, 120.0)
    face = -tilted.rotation[:, 2]
    assert np.degrees(np.arccos(face[2])) == pytest.approx(45.0)
    assert np.degrees(np.arctan2(face[1], face[0])) == pytest.approx(120.0)
    back = BoardPose.from_list(tilted.to_list())
    np.testing.assert_array_equal(back.rotation, tilted.rotation)
    with pytest.raises(InputError, match="12 finite"):
        BoardPose.from_list([0.0] * 11)
    poses = board_poses(spec, [0.0, 72.0, 144.0])
    assert len(poses) == 5 + 3 + 3


@pytest.fixture(scope="module")
def dome():
    world = SimulatedDome(make_truth("drying", (8, 8), seed=0), SimulatedClock(SIM_START),
                          start=SIM_START, duration_s=1.0, width=128, height=96, seed=2,
                          optics=Optics())
    yield world
    world.close()


def test_the_rendered_board_is_its_pattern_where_the_lens_puts_it(dome):
    """A pixel seeing the middle of a square is its reflectance times the LED's irradiance;
    a pixel off the board is dark; a camera behind the board sees nothing."""
    spec = BoardSpec()
    pose = BoardPose.facing(spec, (0.0, 0.0, 0.0))
    cam = dome.cameras[0]
    led = int(np.argmax(cam.leds[:, 2]))
    image = BoardScene(spec, pose).radiance(cam, (led,))[..., 0]
    pin = cam.pinhole
    # The centre of square (2, 1), black at OpenCV's layout's even squares.
    for (i, j) in ((2, 1), (1, 1)):
        point = pose.points(np.array([[(i + 0.5) * spec.square_m, (j + 0.5) * spec.square_m,
                                       0.0]]))[0]
        u, v = pin.project(point[None])[0]
        pattern = spec.image(100)[int((j + 0.5) * 100), int((i + 0.5) * 100)]
        to_led = cam.leds[led] - point
        irradiance = to_led[2] / np.linalg.norm(to_led) ** 3
        albedo = BoardScene.WHITE if pattern else BoardScene.BLACK
        assert image[int(v), int(u)] == pytest.approx(albedo * irradiance / np.pi, rel=0.02)
    # Moved 12 cm towards +x, the board leaves the view's left part dark.
    aside = BoardScene(spec, BoardPose.facing(spec, (0.12, 0.0, 0.0))).radiance(cam, (led,))
    assert (aside[:, :20] == 0).all() and (aside[:, -20:] > 0).mean() > 0.9
    behind = BoardPose.facing(spec, (0.0, 0.0, 0.0), 180.0)
    assert (BoardScene(spec, behind).radiance(cam, (led,)) == 0).all()


def test_corners_are_found_where_the_lens_images_them(dome):
    """At 128x96 through a distorted lens, the corners' error is well under the 0.3 px
    the calibration must reach (the anti-aliased image's limit: about 0.1 px)."""
    spec = BoardSpec()
    errors, found_views = [], 0
    for pose in board_poses(spec, [0.0])[:5]:
        for cam in dome.cameras[6:11]:
            led = int(np.argmax(cam.leds[:, 2]))
            image = BoardScene(spec, pose).radiance(cam, (led,))[..., 0]
            found = detect_corners(image, spec)
            if found is None:
                continue
            ids, uv = found
            found_views += 1
            errors.append(uv - cam.pinhole.project(pose.points(spec.corners[ids])))
    errors = np.concatenate(errors)
    assert found_views >= 15 and len(errors) >= 150
    assert np.sqrt(np.mean(np.sum(errors**2, -1))) < 0.12
    assert np.abs(errors.mean(0)).max() < 0.02  # no bias from the half-pixel conventions
    assert detect_corners(np.zeros((96, 128)), spec) is None
    assert detect_corners(np.full((96, 128), np.nan), spec) is None
