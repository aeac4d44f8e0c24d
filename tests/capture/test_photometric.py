import numpy as np
import pytest

from pipeline.capture.camera import FlatSample, SimulatedCamera
from pipeline.capture.dome import default_dome
from pipeline.capture.hdr import SensorResponse, merge_exposures
from pipeline.capture.photometric import WhiteStandard
from pipeline.core.errors import InputError
from pipeline.core.geometry import PinholeCamera

EXPOSURES = (0.002, 0.082)
# Gain such that the long exposure of a white standard 0.5 m from an LED stays
# below saturation (~2600 DN): 2% shot noise per texel, ~0.2% over a view.
GAIN = 2.5e4


def lambertian(albedo):
    def params(x, y):
        p = np.zeros((*np.shape(x), 5))
        p[..., :3] = albedo
        p[..., 4] = 0.1
        return p
    return params


def capture(cam, led, trigger, shots=1):
    images = []
    for s in range(shots):
        raw = []
        for k, t in enumerate(EXPOSURES):
            cam.expose(1000 * trigger + 10 * s + k, {led}, t)
            raw.append(cam.read_frame())
        images.append(merge_exposures(raw, EXPOSURES, cam.sensor).radiance)
    return images


def test_white_lambertian_reads_one_at_every_light_camera_pair():
    dome = default_dome(0.5)
    leds = dome.upper_hemisphere_leds(20.0)[::6]  # a spread of lights above the sample
    cams = []
    for c, centre in enumerate(dome.cameras[[0, 3, 9, 14]]):
        pin = PinholeCamera.look_at(centre, width=24, height=24, fov_deg=8.0)
        cams.append(SimulatedCamera(f"cam{c}", c, pin, FlatSample(0.06, lambertian(1.0)),
                                    dome.leds, sensor=SensorResponse(gain=GAIN), seed=c))
    standard = WhiteStandard()
    worst = 0.0
    for cam in cams:
        cam.open()
        for led in leds:
            standard.add(led, cam.index, capture(cam, led, 1, shots=8))
            rho, valid = standard.normalize(led, cam.index, capture(cam, led, 2)[0])
            assert valid.mean() > 0.2, (cam.name, led)  # the sample fills part of the view
            worst = max(worst, abs(float(np.nanmean(rho[valid])) - 1.0))
    assert worst < 0.01


def test_grey_sample_reads_its_albedo_and_errors_name_the_pair():
    dome = default_dome(0.5)
    pin = PinholeCamera.look_at(dome.cameras[0], width=16, height=16, fov_deg=8.0)
    white = SimulatedCamera("w", 0, pin, FlatSample(0.06, lambertian(1.0)), dome.leds,
                            sensor=SensorResponse(gain=GAIN))
    grey = SimulatedCamera("g", 0, pin, FlatSample(0.06, lambertian(0.4)), dome.leds,
                           sensor=SensorResponse(gain=GAIN))
    white.open()
    grey.open()
    led = int(dome.upper_hemisphere_leds(45.0)[0])
    standard = WhiteStandard()
    standard.add(led, 0, capture(white, led, 1, shots=8))
    rho, valid = standard.normalize(led, 0, capture(grey, led, 2)[0])
    assert float(np.nanmean(rho[valid])) == pytest.approx(0.4, rel=0.01)
    with pytest.raises(InputError, match="LED 3, camera 0"):
        standard.normalize(3, 0, rho)
    with pytest.raises(InputError, match="image is"):
        standard.normalize(led, 0, np.zeros((2, 2)))


def test_white_sample_reads_one_at_every_pair_of_a_captured_session(tmp_path):
    """Through the whole capture path: a white Lambertian sample in place of the sample,
    normalized by the session's own white-standard unit, at all 16 x 80 pairs."""
    from pipeline.capture.clock import SimulatedClock
    from pipeline.capture.controller import SerialController
    from pipeline.capture.run import SIM_START
    from pipeline.capture.session import CapturePlan, CaptureSession
    from pipeline.capture.sim_dome import SimulatedDome
    from pipeline.core.capture_folder import CaptureFolder
    from pipeline.core.synthetic import make_truth

    class WhiteSampleDome(SimulatedDome):
        def mount(self, fixture):
            super().mount("white_standard" if fixture == "sample" else fixture)

    clock = SimulatedClock(SIM_START)
    world = WhiteSampleDome(make_truth("drying", (4, 4)), clock, start=SIM_START,
                            duration_s=1.0, width=32, height=24, seed=5)
    leds = tuple(int(i) for i in world.design.upper_hemisphere_leds())
    plan = CapturePlan(frames=1, interval_s=1.0, leds=leds, cameras=tuple(range(16)),
                       white_shots=4, mirror_ball=None)
    with world, world.controller() as sim, SerialController(sim.port) as ctl:
        CaptureSession(tmp_path, ctl, world.cameras, world, clock, plan, dome=world.design,
                       nominal_cameras=world.nominal_cameras).run()
    folder = CaptureFolder(tmp_path)
    horizon = set(np.flatnonzero(np.abs(world.design.light_directions[:, 2]) < 1e-9).tolist())
    assert len(horizon) == 10
    worst, pairs = 0.0, 0
    for cam in range(16):
        white, sample = folder.images("calibration/white", cam), folder.images("frames/0000", cam)
        # Ten dark-noise deviations of the long exposure (averaged shots are quieter).
        standard = WhiteStandard(min_radiance=10 * world.sensor.dark_noise(0.082))
        for led in leds:
            channels = [f"led{led:03d}.{c}" for c in "RGB"]
            standard.add(led, cam, [np.stack([white[c] for c in channels], -1)])
            rho, valid = standard.normalize(led, cam, np.stack([sample[c] for c in channels], -1))
            if led in horizon:  # at most a degree above the plane as built: noise, no claim
                continue
            assert valid.any(axis=-1).mean() > 0.1, (cam, led)
            # In standard errors of the pair's mean, from its own pixels' scatter (the
            # white sample is uniform, so the scatter is the noise): over 1120 pairs a
            # deviation beyond 4.5 of them has a 1% chance (1120 x 7e-6).
            values = rho[valid]
            z = abs(float(np.mean(values)) - 1.0) / (np.std(values) / np.sqrt(values.size))
            worst = max(worst, z)
            pairs += 1
    assert pairs == 16 * 70
    assert worst < 4.5
