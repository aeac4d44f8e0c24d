"""The white standard's normalization, as the BRDF fit does it (the one photometric path).

A session captures a Lambertian sample of known albedo in place of the
sample; the fit's observations (``CaptureObservations.frame``) of it, divided by
the session's own white-standard unit, read that albedo at every light/camera
pair, within the noise the fit says they have.
"""

import numpy as np
import pytest

from pipeline.capture.camera import FlatSample
from pipeline.capture.clock import SimulatedClock
from pipeline.capture.controller import SerialController
from pipeline.capture.run import RESPONSE_BRACKET_US, SIM_START
from pipeline.capture.session import CapturePlan, CaptureSession
from pipeline.capture.sim_dome import Optics, SimulatedDome
from pipeline.core.capture_folder import CALIBRATION
from pipeline.core.synthetic import make_truth
from pipeline.fit.brdf_fit import BrdfOptions, CaptureObservations


def lambertian(albedo):
    def params(x, y):
        p = np.zeros((*np.shape(x), 5))
        p[..., :3] = albedo
        p[..., 4] = 0.1
        return p
    return params


def capture_lambertian(out, albedo, optics):
    """A session whose sample is a Lambertian plane of ``albedo``, calibrated with the
    dome's truth (the geometry is not what this checks)."""

    class LambertianDome(SimulatedDome):
        def _sample_scene(self):
            return (0,), FlatSample(self.sample_size_m, lambertian(albedo))

    clock = SimulatedClock(SIM_START)
    world = LambertianDome(make_truth("drying", (4, 4)), clock, start=SIM_START,
                           duration_s=1.0, width=32, height=24, seed=5, optics=optics)
    leds = tuple(int(i) for i in world.design.upper_hemisphere_leds())
    top = max(leds, key=lambda i: world.design.leds[i][2])
    plan = CapturePlan(frames=1, interval_s=1.0, leds=leds, cameras=tuple(range(16)),
                       white_shots=4, mirror_ball=None, response_exposures_us=RESPONSE_BRACKET_US,
                       calibration_led=top)
    with world, world.controller() as sim, SerialController(sim.port) as ctl:
        CaptureSession(out, ctl, world.cameras, world, clock, plan, dome=world.design,
                       nominal_cameras=world.nominal_cameras,
                       info={"simulation": {"texels": 8, "sample_size_m": 0.1}}).run()
    world.truth.write(out / CALIBRATION)
    horizon = np.flatnonzero(np.abs(world.design.light_directions[:, 2]) < 1e-9)
    return world, leds, set(horizon.tolist())


@pytest.mark.parametrize("albedo, optics", [(1.0, Optics.ideal()), (0.4, Optics())])
def test_a_lambertian_sample_reads_its_albedo_at_every_pair(tmp_path, albedo, optics):
    """White on ideal cameras, and grey on cameras with lenses, vignetting and a knee
    response (the response measured by the session, the vignetting divided out by the
    standard's own image): in standard errors of each pair's mean, by the fit's own
    variances; over ~1100 pairs a deviation beyond 4.5 of them has a 1% chance."""
    _, leds, horizon = capture_lambertian(tmp_path, albedo, optics)
    with CaptureObservations(tmp_path, BrdfOptions(texels=8)) as obs:
        frame = obs.frame("frames/0000")
        pairs = obs.pairs
    worst, checked = 0.0, 0
    for p, (cam, led) in enumerate(pairs):
        if led in horizon:  # at most a degree above the plane as built: noise, no claim
            continue
        ok = frame.usable[:, p]
        assert ok.mean() > 0.1, (cam, led)
        values, variance = frame.rho[ok, p], frame.variance[ok, p]
        mean = float(values.mean())
        se = float(np.sqrt(variance.sum()) / values.size)
        worst = max(worst, abs(mean - albedo) / se)
        checked += 1
    assert checked == 16 * (len(leds) - len(horizon & set(leds)))
    assert worst < 4.5
