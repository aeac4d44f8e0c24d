import numpy as np
import pytest

from pipeline.capture.dome import DomeGeometry, default_dome, icosahedron
from pipeline.core.errors import InputError


def test_icosahedron_is_regular():
    v, e = icosahedron(2.0)
    assert v.shape == (12, 3) and e.shape == (30, 2)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 2.0)
    lengths = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
    np.testing.assert_allclose(lengths, lengths[0])
    assert np.bincount(e.ravel()).tolist() == [5] * 12  # five struts meet at every hub


def test_default_dome_has_the_papers_lights_and_cameras():
    dome = default_dome(0.5)
    assert dome.leds.shape == (150, 3)
    assert dome.cameras.shape == (16, 3)
    # Cameras: all above the sample, on the sphere, 16 distinct hubs.
    assert (dome.view_directions[:, 2] > 0.3).all()
    np.testing.assert_allclose(np.linalg.norm(dome.cameras, axis=1), 0.5)
    d = np.linalg.norm(dome.cameras[:, None] - dome.cameras[None], axis=-1)
    assert d[~np.eye(16, dtype=bool)].min() > 0.1
    # LEDs lie on struts, 5 evenly spaced per strut.
    v, _ = icosahedron(0.5)
    per_strut = dome.leds.reshape(30, 5, 3)
    steps = np.diff(per_strut, axis=1)
    np.testing.assert_allclose(steps, steps[:, :1].repeat(4, axis=1), atol=1e-12)
    ends = per_strut[:, 0] - steps[:, 0]  # one step before the first LED is a vertex
    assert np.allclose(np.min(np.linalg.norm(ends[:, None] - v[None], axis=-1), axis=1), 0)


def test_about_eighty_lights_are_above_the_sample():
    dome = default_dome()
    upper = dome.upper_hemisphere_leds()
    assert upper.size == 80  # 70 above the plane and 10 on the horizon
    assert int((dome.leds[:, 2] > 1e-9).sum()) == 70
    assert dome.upper_hemisphere_leds(30.0).size < upper.size


def test_five_fold_symmetry_about_the_zenith():
    dome = default_dome()
    c, s = np.cos(2 * np.pi / 5), np.sin(2 * np.pi / 5)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    for pts in (dome.leds, dome.cameras):
        rotated = pts @ rot.T
        d = np.linalg.norm(rotated[:, None] - pts[None], axis=-1)
        assert d.min(axis=1).max() < 1e-9


@pytest.mark.parametrize("suffix", [".json", ".toml"])
def test_description_file_round_trip(tmp_path, suffix):
    dome = default_dome(0.6)
    path = tmp_path / f"dome{suffix}"
    if suffix == ".json":
        dome.write(path)
    else:
        rows = lambda a: ", ".join(f"[{x!r}, {y!r}, {z!r}]" for x, y, z in a.tolist())  # noqa: E731
        path.write_text(f"radius_m = 0.6\nleds = [{rows(dome.leds)}]\n"
                        f"cameras = [{rows(dome.cameras)}]\n")
    back = DomeGeometry.read(path)
    np.testing.assert_allclose(back.leds, dome.leds, atol=1e-9)
    np.testing.assert_allclose(back.cameras, dome.cameras, atol=1e-9)


@pytest.mark.parametrize(("text", "match"), [
    ("{", "not a readable"),
    ('{"radius_m": 1, "leds": [[0, 0, 1]]}', "missing key"),
    ('{"radius_m": 1, "leds": [[0, 0, 1]], "cameras": [[0, 0]]}', r"cameras must be"),
    ('{"radius_m": 1, "leds": [[0, 0, 0]], "cameras": [[0, 0, 1]]}', "sits on the sample"),
    ('{"radius_m": -1, "leds": [[0, 0, 1]], "cameras": [[0, 0, 1]]}', "radius"),
])
def test_bad_description_files_name_the_file(tmp_path, text, match):
    path = tmp_path / "studio_dome.json"
    path.write_text(text)
    with pytest.raises(InputError, match=match) as err:
        DomeGeometry.read(path)
    assert "studio_dome.json" in str(err.value)
