"""Time-lapse sessions against the simulated dome, through the real driver and pty."""

import json
import tracemalloc

import numpy as np
import pytest

from pipeline.capture.clock import SimulatedClock
from pipeline.capture.controller import SerialController
from pipeline.capture.run import SIM_START, run_capture
from pipeline.capture.session import CapturePlan, CaptureSession
from pipeline.capture.sim_controller import FaultPlan
from pipeline.capture.sim_dome import SimulatedDome
from pipeline.core.capture_folder import CaptureFolder
from pipeline.core.errors import DeviceError, InputError
from pipeline.core.exr import read_exr
from pipeline.core.synthetic import make_truth

LEDS = (80, 84, 95, 110)
SMALL = {"resolution": (40, 30), "leds": list(LEDS), "white_shots": 2, "texels": 8,
         "calibration": False}


def frame_bytes(folder):
    """Every image of a capture folder: relative path -> bytes."""
    return {str(p.relative_to(folder)): p.read_bytes()
            for p in sorted(folder.glob("*/**/cam*.exr"))}


def session(out, world, clock, controller, frames=3):
    plan = CapturePlan(frames=frames, interval_s=600.0, leds=LEDS, cameras=tuple(range(16)),
                       white_shots=2, mirror_ball=None)
    return CaptureSession(out, controller, world.cameras, world, clock, plan,
                          dome=world.design, nominal_cameras=world.nominal_cameras)


def make_world(seed=0):
    clock = SimulatedClock(SIM_START)
    truth = make_truth("drying", (8, 8), seed=seed)
    world = SimulatedDome(truth, clock, start=SIM_START, duration_s=1200.0, width=40,
                          height=30, seed=seed)
    return world, clock


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted session on a clean line."""
    out = tmp_path_factory.mktemp("reference") / "capture"
    world, clock = make_world()
    with world, world.controller() as sim, SerialController(sim.port) as ctl:
        manifest = session(out, world, clock, ctl).run()
    return out, manifest


def test_session_layout_manifest_and_hdr_images(reference):
    out, manifest = reference
    assert [u["unit"] for u in manifest["units"]] == [
        "calibration/white", "frames/0000", "frames/0001", "frames/0002"]
    folder = CaptureFolder(out)
    assert folder.frames() == ["frames/0000", "frames/0001", "frames/0002"]
    entry = folder.unit("frames/0001")
    assert entry["scheduled"] == SIM_START + 600.0  # the sample's clock, not the wall's
    assert entry["images"] == 16 * len(LEDS) * 2
    assert entry["faults"] == [] and entry["controller"]["retries"] == 0
    images = folder.images("frames/0001", 0)
    assert sorted(images) == sorted(f"led{i:03d}.{c}" for i in LEDS for c in "RGB")
    assert images["led080.R"].shape == (30, 40)
    assert not list(out.glob(".staging-*"))
    # The white standard is brighter than the darker-than-white sample.
    white = folder.images("calibration/white", 0)["led080.G"]
    sample = images["led080.G"]
    lit = white > 0.1 * np.nanmax(white)
    assert np.nanmedian(sample[lit] / white[lit]) < 1.0


def test_faults_on_the_line_are_recovered_and_change_no_byte(reference, tmp_path):
    """Dropped, corrupted, delayed bytes and garbage: retries, same images."""
    ref_out, _ = reference
    out = tmp_path / "capture"
    world, clock = make_world()
    faults = FaultPlan(seed=3, drop_rx=0.002, corrupt_rx=0.002, drop_tx=0.002,
                       corrupt_tx=0.002, garbage_tx=0.02, delay_probability=0.01, delay_s=0.05)
    with world, world.controller(faults) as sim, \
            SerialController(sim.port, timeout=0.2, retries=6) as ctl:
        manifest = session(out, world, clock, ctl).run()
    retries = sum(u["controller"]["retries"] for u in manifest["units"])
    assert retries > 0  # the faults did happen
    assert frame_bytes(out) == frame_bytes(ref_out)


def test_interrupted_session_resumes_byte_identical(reference, tmp_path):
    ref_out, _ = reference
    out = tmp_path / "capture"
    world, clock = make_world()
    stop_after = 16 + 3  # triggers: inside frames/0000 (white takes 4 LEDs x 2 shots x 2)
    with world, world.controller() as sim, \
            SerialController(sim.port, timeout=0.1, retries=2) as ctl:
        count = [0]
        expose = world.on_trigger

        def on_trigger(event):
            expose(event)
            count[0] += 1
            if count[0] == stop_after:
                sim.disconnect()  # the controller goes silent mid-session

        sim._on_trigger = on_trigger
        with pytest.raises(DeviceError, match="no reply to"):
            session(out, world, clock, ctl).run()
    assert (out / "calibration/white/unit.json").is_file()
    assert not (out / "frames").exists() and not list(out.glob(".staging-*"))
    kept = frame_bytes(out)

    world, clock = make_world()
    with world, world.controller() as sim, SerialController(sim.port) as ctl:
        manifest = session(out, world, clock, ctl).run(resume=True)
    assert [u["unit"] for u in manifest["units"]][-1] == "frames/0002"
    assert {k: v for k, v in frame_bytes(out).items() if k in kept} == kept
    assert frame_bytes(out) == frame_bytes(ref_out)


def test_resume_refuses_another_plan_and_fresh_runs_refuse_a_used_folder(reference, tmp_path):
    ref_out, _ = reference
    world, clock = make_world()
    with world, world.controller() as sim, SerialController(sim.port) as ctl:
        with pytest.raises(InputError, match="exists and is not empty"):
            session(ref_out, world, clock, ctl).run()
        with pytest.raises(InputError, match="differs in frames"):
            session(ref_out, world, clock, ctl, frames=5).run(resume=True)
        other = tmp_path / "other"
        other.mkdir()
        (other / "notes.txt").write_text("not a capture")
        with pytest.raises(InputError, match="nothing to resume"):
            session(other, world, clock, ctl).run(resume=True)
        assert sorted(p.name for p in other.iterdir()) == ["notes.txt"]
        (tmp_path / "file").write_text("x")
        with pytest.raises(InputError, match="exists and is not a folder"):
            session(tmp_path / "file", world, clock, ctl).run()


def test_failed_lamp_and_camera_are_recorded_and_worked_around(tmp_path):
    out = tmp_path / "capture"
    world, clock = make_world()
    faults = FaultPlan(failed_lamps=frozenset({95}), failed_cameras=frozenset({7}))
    with world, world.controller(faults) as sim, SerialController(sim.port) as ctl:
        manifest = session(out, world, clock, ctl, frames=1).run()
    first = manifest["units"][0]
    assert "lamp failed: LED 95" in first["faults"]
    assert "camera failed: camera 7" in first["faults"]
    assert 7 not in first["cameras"] and 95 in first["skipped_leds"]
    folder = CaptureFolder(out)
    assert folder.images("frames/0000", 7) == {}
    channels = folder.images("frames/0000", 3)
    assert "led095.R" not in channels and "led084.R" in channels


def test_a_camera_that_stops_delivering_is_dropped_after_a_retry(tmp_path):
    out = tmp_path / "capture"
    world, clock = make_world()
    world.cameras[5].expose = lambda *a, **k: None  # triggered, but never delivers
    with world, world.controller() as sim, SerialController(sim.port) as ctl:
        plan = CapturePlan(frames=1, interval_s=1.0, leds=LEDS[:1], cameras=tuple(range(16)),
                           white_shots=1, mirror_ball=None)
        cams = world.cameras
        for cam in cams:  # keep the test fast: a missed trigger times out after 0.05 s
            cam.wait_for_trigger = _quick(cam.wait_for_trigger)
        manifest = CaptureSession(out, ctl, cams, world, clock, plan, dome=world.design,
                                  nominal_cameras=world.nominal_cameras).run()
    faults = manifest["units"][0]["faults"]
    assert faults == ["no frame after two triggers: camera 5"]
    assert all(5 not in u["cameras"] for u in manifest["units"])


def _quick(wait):
    return lambda timeout_s: wait(min(timeout_s, 0.05))


def test_memory_stays_bounded_by_one_frame(tmp_path):
    """Peak memory of a 4-frame session is that of a 1-frame one (one frame held at a time)."""
    peaks = {}
    for frames in (1, 4):
        world, clock = make_world()
        with world, world.controller() as sim, SerialController(sim.port) as ctl:
            tracemalloc.start()
            session(tmp_path / f"f{frames}", world, clock, ctl, frames=frames).run()
            peaks[frames] = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
    frame_bytes_held = 16 * len(LEDS) * 3 * 40 * 30 * 4  # one frame of float32 images
    assert peaks[4] < peaks[1] + 0.5 * frame_bytes_held


def test_run_capture_writes_truth_and_the_cli_settings(tmp_path):
    out = tmp_path / "capture"
    manifest = run_capture(out, frames=2, interval_s=60.0, sim="rusting", **SMALL)
    assert manifest["info"]["simulation"]["family"] == "rusting"
    assert (out / "truth" / "calibration.json").is_file()
    assert (out / "truth" / "model").is_dir()
    optics = json.loads((out / "truth" / "optics.json").read_text())
    assert optics["format"] == "staf-sim-optics" and len(optics["cameras"]) == 16
    assert manifest["info"]["simulation"]["optics"]["response_knee"] > 0  # real by default
    # Resuming a finished session captures nothing and keeps every byte.
    before = frame_bytes(out)
    again = run_capture(out, frames=2, interval_s=60.0, sim="rusting", resume=True, **SMALL)
    assert len(again["units"]) == len(manifest["units"])
    assert frame_bytes(out) == before
    with pytest.raises(InputError, match="same settings"):
        run_capture(out, frames=2, interval_s=60.0, sim="rusting", resume=True, seed=9,
                    **SMALL)
    with pytest.raises(InputError, match="exactly one of"):
        run_capture(out, frames=2, interval_s=60.0)
    with pytest.raises(InputError, match="camera-adapter"):
        run_capture(tmp_path / "hw", frames=2, interval_s=60.0, port="/dev/null")
    assert json.loads((out / "capture.json").read_text())["format"] == "staf-capture"
    assert read_exr(out / "frames/0001/cam00.exr")["led080.R"].dtype == np.float32


def test_a_session_merging_on_dask_workers_writes_the_same_bytes(reference, tmp_path):
    """Each light's HDR merge as a task on two local workers, one of them killed
    (SIGKILL) mid-session: Dask reruns its tasks elsewhere, the images are the same."""
    import os
    import signal

    import distributed  # noqa: F401  (required)

    from pipeline.core.cluster import dask_client

    ref_out, _ = reference
    out = tmp_path / "capture"
    world, clock = make_world()
    with dask_client(workers=2) as client, world, world.controller() as sim, \
            SerialController(sim.port) as ctl:
        pids = client.run(os.getpid)
        count = [0]
        expose = world.on_trigger

        def on_trigger(event):
            expose(event)
            count[0] += 1
            if count[0] == 20:  # inside frames/0000: the merge of its first light is out
                os.kill(next(iter(pids.values())), signal.SIGKILL)

        sim._on_trigger = on_trigger
        run = session(out, world, clock, ctl)
        run.client = client
        manifest = run.run()
    assert count[0] == 16 + 3 * 8  # every trigger of the plan
    assert [u["unit"] for u in manifest["units"]][-1] == "frames/0002"
    assert frame_bytes(out) == frame_bytes(ref_out)


def test_capture_command_line_on_workers(tmp_path):
    import subprocess
    import sys

    import distributed  # noqa: F401  (required)

    def capture(out, *extra):
        done = subprocess.run(
            [sys.executable, "-m", "pipeline", "capture", "--sim", "rusting", "--frames", "2",
             "--interval", "60", "--out", str(out), "--resolution", "40x30", "--texels", "8",
             "--leds", "80,84,95", "--no-calibration", "--white-shots", "1", *extra],
            capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        return frame_bytes(out)

    here = capture(tmp_path / "here")
    assert len(here) == 4 * 16  # the response bracket, the white standard, two frames
    assert capture(tmp_path / "workers", "--workers", "2") == here


def test_a_session_with_lenses_records_them_and_resumes_only_with_them(tmp_path):
    from pipeline.capture.sim_dome import Optics

    out = tmp_path / "capture"
    manifest = run_capture(out, frames=1, interval_s=60.0, sim="rusting", optics=Optics(),
                           **SMALL)
    assert manifest["info"]["simulation"]["optics"]["response_knee"] == Optics().response_knee
    truth = json.loads((out / "truth" / "optics.json").read_text())
    assert all(c["response"]["strength"] > 0 for c in truth["cameras"])
    with pytest.raises(InputError, match="same settings"):
        run_capture(out, frames=1, interval_s=60.0, sim="rusting", resume=True,
                    optics=Optics.ideal(), **SMALL)
    run_capture(out, frames=1, interval_s=60.0, sim="rusting", resume=True, **SMALL)


def test_the_response_is_measured_first_and_every_later_merge_uses_it(tmp_path):
    """A session of cameras with knee responses: each camera's curve from the bracket is
    within 1% of its truth over the used range, and a frame captured again after a
    resume (the curve read back from the unit) has the same bytes."""
    import shutil

    from pipeline.capture.hdr import ResponseCurve
    from pipeline.capture.sim_dome import Optics

    out = tmp_path / "capture"
    settings = {**SMALL, "calibration": True, "optics": Optics()}
    manifest = run_capture(out, frames=1, interval_s=60.0, sim="rusting", **settings)
    assert manifest["units"][0]["unit"] == "calibration/response"
    entry = json.loads((out / "calibration/response/unit.json").read_text())
    truth = json.loads((out / "truth/optics.json").read_text())["cameras"]
    codes = np.arange(4096)
    used = (codes >= 64 + 0.02 * 3936) & (codes <= 4000)
    for cam in range(16):
        fitted = ResponseCurve.polynomial(entry["response"][str(cam)]["coefficients"], 64.0,
                                          4000.0).linear
        true = ResponseCurve.knee(truth[cam]["response"]["strength"], 64.0).linear
        ratio = (fitted[used] - 64) / (true[used] - 64)
        assert np.abs(ratio / ratio[-1] - 1).max() < 0.01, cam
    raw = read_exr(out / "calibration/response/cam03.exr")
    assert len(raw) == 3 * len(manifest["plan"]["response_exposures_us"])
    frame = (out / "frames/0000/cam03.exr").read_bytes()
    shutil.rmtree(out / "frames/0000")
    run_capture(out, frames=1, interval_s=60.0, sim="rusting", resume=True, **settings)
    assert (out / "frames/0000/cam03.exr").read_bytes() == frame


def test_a_failed_calibration_lamp_leaves_the_cameras_linear_and_says_so(tmp_path):
    """The LED that lights the response bracket and the board fails: the session goes on,
    each unit records it, and no response is fitted (the merges are a linear sensor's)."""
    out = tmp_path / "first"
    led = run_capture(out, frames=1, interval_s=60.0, sim="rusting",
                      **{**SMALL, "calibration": True})["plan"]["calibration_led"]
    out = tmp_path / "capture"
    manifest = run_capture(out, frames=1, interval_s=60.0, sim="rusting",
                           faults=FaultPlan(failed_lamps=frozenset({led})),
                           **{**SMALL, "calibration": True})
    units = {u["unit"]: u for u in manifest["units"]}
    assert f"lamp failed: LED {led} (the response bracket's)" in \
        units["calibration/response"]["faults"]
    assert units["calibration/response"]["response"] == {}
    assert f"lamp failed: LED {led} (the board's)" in units["calibration/board"]["faults"]
    assert f"lamp failed: LED {led}" in units["frames/0000"]["faults"]


def test_capture_plan_keeps_the_stages_repeatability_and_refuses_a_bad_one():
    from pipeline.capture.dome import STAGE_REPEATABILITY_M

    plan = CapturePlan(frames=1, interval_s=1.0, leds=(0,), cameras=(0,),
                       stage_repeatability_m=5e-6)
    assert CapturePlan.from_dict(json.loads(json.dumps(plan.to_dict()))) == plan
    older = plan.to_dict()
    del older["stage_repeatability_m"]  # a plan written before the field: the dome's stage
    assert CapturePlan.from_dict(older).stage_repeatability_m == STAGE_REPEATABILITY_M
    for bad in (0.0, -1e-5, float("nan"), float("inf")):
        with pytest.raises(InputError, match="capture plan: the stage's repeatability must "
                                             "be a positive number of metres"):
            CapturePlan(frames=1, interval_s=1.0, leds=(0,), cameras=(0,),
                        stage_repeatability_m=bad)
