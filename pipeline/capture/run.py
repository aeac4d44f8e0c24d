"""``staf capture``: a time-lapse session against hardware or the simulated dome.

:func:`run_capture` assembles the devices and hands them to a
:class:`~pipeline.capture.session.CaptureSession`. With ``sim`` it builds a
:class:`~pipeline.capture.sim_dome.SimulatedDome` around a synthetic sample
of that family and its simulated controller on a pseudo-terminal, and writes
the simulator's truth (the dome as built, the sample's STAF model) under
``truth/`` so every later stage can be checked against it. With ``port`` it
opens the real controller and takes the cameras from a camera adapter.

Every argument is checked before anything is created (:func:`check_capture`):
a refused command leaves nothing behind.
"""

from __future__ import annotations

import importlib
import json
import math
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..core.errors import InputError
from ..core.folders import write_text_atomic
from .board import BoardPose, BoardSpec, board_poses
from .clock import SimulatedClock, WallClock
from .controller import SerialController
from .dome import STAGE_REPEATABILITY_M, DomeGeometry, default_dome
from .session import CapturePlan, CaptureSession, PromptOperator, wand_positions
from .sim_controller import FaultPlan

SIM_START = 1_798_761_600.0  # 2027-01-01T00:00:00Z: simulated sessions start here
MAX_RESOLUTION = 8192
"""Largest simulated image side, pixels (a frame of 16 such cameras is already ~50 GB)."""
MAX_TEXELS = 4096
"""Largest simulated sample texture side."""
SIM_TIMEOUT_S = 0.25
"""Reply timeout of the simulated controller's driver. The simulator answers within a
few milliseconds (a trigger's rendering included); the margin covers a loaded
machine, and a wait that is still too short costs only a harmless resend."""


def run_capture(out: str | os.PathLike, *, frames: int, interval_s: float,
                sim: str | None = None, port: str | None = None,
                camera_adapter: str | None = None, dome_file: str | os.PathLike | None = None,
                resume: bool = False, realtime: bool = False, seed: int = 0,
                resolution: tuple[int, int] = (128, 96), fov_deg: float = 20.0,
                texels: int = 64, leds: list[int] | None = None, min_elevation_deg: float = 0.0,
                white_shots: int = 4, calibration: bool = True,
                faults: FaultPlan | None = None, sample=None, progress: bool = False,
                client=None, check_only: bool = False, optics=None,
                stage_repeatability_m: float = STAGE_REPEATABILITY_M) -> dict | None:
    """Run (or resume) a capture session into ``out``; the final manifest.

    Parameters
    ----------
    sim
        Synthetic sample family (``drying``, ``rusting`` ...) for a simulated
        dome; exclusive with ``port``.
    port, camera_adapter
        Hardware: the controller's serial device, and ``"module:function"``
        returning the :class:`~pipeline.capture.camera.Camera` list, one per
        dome camera in trigger-line order.
    resume
        Continue an interrupted session (the same command line plus ``resume``).
    realtime
        Simulated sessions wait real time between frames and expose in real time.
    resolution, fov_deg, texels
        Simulated cameras' image size and field of view; the sample texture's size.
    leds, min_elevation_deg
        LEDs to use (default: every LED at least ``min_elevation_deg`` above the sample).
    calibration
        Capture the wand, board and mirror-ball calibration units (the response
        bracket and the white standard are always captured: the BRDF fit needs
        them).
    faults
        Faults of the simulated controller.
    stage_repeatability_m
        The wand stage's repeatability (metres, one standard deviation; its data
        sheet's), recorded in the plan for the calibration's prior on each wand
        position.
    optics
        The simulated cameras' lenses and response
        (:class:`~pipeline.capture.sim_dome.Optics`; default its plausible ones,
        ``Optics.ideal()`` for pinholes with linear sensors).
    sample
        A :class:`~pipeline.core.staf.StafModel` to simulate instead of the
        synthetic ``sim`` family (its texel grid covers the sample).
    client
        A ``distributed.Client`` that merges the exposures of each light while
        the dome shoots the next (:class:`~pipeline.capture.session.CaptureSession`).
    check_only
        Only check the arguments and the folder (see :func:`check_capture`) and
        return ``None``.

    Raises
    ------
    InputError
        Naming the argument at fault, before anything is created.
    DeviceError
        When the devices fail in a way the session cannot work around; the
        folder then holds the complete units and resumes.
    """
    if (sim is None) == (port is None):
        raise InputError("capture: give exactly one of --sim FAMILY or --port DEVICE")
    out = Path(out)
    _check_out(out)
    dome = DomeGeometry.read(dome_file) if dome_file else default_dome()
    if not -90.0 <= min_elevation_deg <= 90.0:
        raise InputError(f"--min-elevation: expected degrees in -90..90, got "
                         f"{min_elevation_deg}")
    chosen = tuple(int(i) for i in (leds if leds is not None
                                    else dome.upper_hemisphere_leds(min_elevation_deg)))
    bad = [i for i in chosen if not 0 <= i < len(dome.leds)]
    if bad:
        raise InputError(f"--leds: LED {bad[0]} is not in the dome (0..{len(dome.leds) - 1})")
    twice = sorted({i for i in chosen if chosen.count(i) > 1})
    if twice:
        raise InputError(f"--leds: LED {twice[0]} is listed more than once")
    if not chosen:
        raise InputError(f"--min-elevation: no LED of the dome is {min_elevation_deg:g} "
                         "degrees or more above the sample")
    board = BoardSpec() if calibration else None
    plan = CapturePlan(
        frames=frames, interval_s=interval_s, leds=chosen,
        cameras=tuple(range(len(dome.cameras))), white_shots=white_shots,
        wand=tuple(tuple(map(float, p)) for p in wand_positions()) if calibration else (),
        # The response is measured in every session, as the white standard is: no fit
        # of the frames is right without it.
        response_exposures_us=RESPONSE_BRACKET_US,
        calibration_led=max(chosen, key=lambda i: dome.leds[i][2]),
        stage_repeatability_m=stage_repeatability_m,
        **({"board": board, "board_poses": _board_poses(dome, board)}
           if calibration else {"mirror_ball": None}))
    if sim is None:
        if faults is not None:
            raise InputError("capture: --sim-fault-rate, --sim-failed-lamp and "
                             "--sim-failed-camera need --sim (they damage the simulated dome)")
    else:
        _check_sim(dome, resolution, fov_deg, texels, seed, faults)
    # The folder's state (empty, or a session to resume), refused now rather than
    # after the devices are up.
    CaptureSession.check_folder(out, resume=resume)
    if check_only:
        return None
    if sim is None:
        return _hardware(out, plan, dome, port, camera_adapter, resume, progress, client)

    from ..core.synthetic import make_truth
    from .sim_dome import SimulatedDome

    truth = make_truth(sim, (texels, texels), seed=seed) if sample is None else sample
    clock = WallClock() if realtime else SimulatedClock(SIM_START)
    start = SIM_START
    if resume and realtime and (out / "capture.json").is_file():
        start = float(json.loads((out / "capture.json").read_text())["start"])
    elif realtime:
        start = clock.now()
    world = SimulatedDome(truth, clock, start=start,
                          duration_s=max(frames - 1, 1) * interval_s, dome=dome,
                          width=resolution[0], height=resolution[1], fov_deg=fov_deg,
                          seed=seed, mirror_ball=plan.mirror_ball,
                          time_scale=1.0 if realtime else 1000.0, optics=optics)
    info = {"simulation": {"family": sim, "seed": seed, "resolution": list(resolution),
                           "fov_deg": fov_deg, "texels": texels, "realtime": realtime,
                           "sample_size_m": world.sample_size_m,
                           "sample": "synthetic" if sample is None else "given",
                           "faults": None if faults is None else _faults_dict(faults),
                           "optics": world.optics_truth()["design"]}}
    session = None
    try:
        with world.controller(faults) as sim_ctl, \
                SerialController(sim_ctl.port, timeout=SIM_TIMEOUT_S) as controller:
            session = CaptureSession(out, controller, world.cameras, world, clock, plan,
                                     dome=dome, nominal_cameras=world.nominal_cameras,
                                     info=info, progress=progress, client=client)
            manifest = session.run(resume=resume)
    finally:
        world.close()
        # Only into a folder this session wrote: a refused resume leaves it alone.
        if session is not None and session.started and (out / "capture.json").is_file():
            _write_truth(out, world, truth, plan)
    return manifest


def check_capture(out: str | os.PathLike, **settings) -> None:
    """Check the arguments of :func:`run_capture` (same keywords) and the folder.

    Creates nothing: a command line calls it before it starts anything else
    (a cluster, the devices).

    Raises
    ------
    InputError
        Naming the argument at fault.
    """
    run_capture(out, **settings, check_only=True)


def _check_out(out: Path) -> None:
    """Refuse an ``--out`` that cannot become a capture folder."""
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    parent = out
    while not parent.exists():  # the folder and its missing parents are made later
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"--out {out}: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"--out {out}: {parent} is not writable")


def _check_sim(dome: DomeGeometry, resolution, fov_deg, texels, seed, faults) -> None:
    """Refuse simulation settings the simulated dome cannot be built with."""
    try:
        width, height = (int(v) for v in resolution)
    except (TypeError, ValueError):
        raise InputError(f"--resolution: expected WIDTHxHEIGHT, got {resolution!r}") from None
    if not (1 <= width <= MAX_RESOLUTION and 1 <= height <= MAX_RESOLUTION):
        raise InputError(f"--resolution: width and height must be 1..{MAX_RESOLUTION} "
                         f"pixels, got {width}x{height}")
    if not 0.0 < fov_deg < 180.0:
        raise InputError(f"--fov: expected degrees between 0 and 180 (exclusive), "
                         f"got {fov_deg}")
    if isinstance(texels, bool) or not isinstance(texels, int) or \
            not 1 <= texels <= MAX_TEXELS:
        raise InputError(f"--texels: expected 1..{MAX_TEXELS}, got {texels}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise InputError(f"--seed: expected a non-negative integer, got {seed}")
    if faults is not None:
        lamp = next((i for i in sorted(faults.failed_lamps)
                     if not 0 <= i < len(dome.leds)), None)
        if lamp is not None:
            raise InputError(f"--sim-failed-lamp: LED {lamp} is not in the dome "
                             f"(0..{len(dome.leds) - 1})")
        cam = next((i for i in sorted(faults.failed_cameras)
                    if not 0 <= i < len(dome.cameras)), None)
        if cam is not None:
            raise InputError(f"--sim-failed-camera: camera {cam} is not in the dome "
                             f"(0..{len(dome.cameras) - 1})")


def check_fault_rate(rate: float, option: str = "--sim-fault-rate") -> float:
    """``rate`` if it is a probability (0 to 1), else :class:`InputError` naming ``option``."""
    if not (isinstance(rate, int | float) and math.isfinite(rate) and 0.0 <= rate <= 1.0):
        raise InputError(f"{option}: expected the fraction of frames damaged, 0 to 1, "
                         f"got {rate}")
    return float(rate)


def _faults_dict(faults: FaultPlan) -> dict:
    d = asdict(faults)
    d["failed_lamps"] = sorted(d["failed_lamps"])
    d["failed_cameras"] = sorted(d["failed_cameras"])
    return d


def _write_truth(out: Path, world, truth, plan: CapturePlan) -> None:
    """The simulator's truth, for checking calibration and fits (not used by them)."""
    # A run killed while writing these left its temporary files (the model's staging
    # folder is cleared by its writer); they are this session's to remove.
    for name in ("calibration", "wand", "optics", "board"):
        for tmp in (out / "truth").glob(f".{name}.tmp*"):
            tmp.unlink(missing_ok=True)
    world.truth.write(out / "truth" / "calibration.json")
    stage = {"commanded": [list(p) for p in plan.wand],
             "actual": [world.wand_position(p).tolist() for p in plan.wand]}
    write_text_atomic(out / "truth" / "wand.json", json.dumps(stage) + "\n")
    poses = [BoardPose.from_list(p) for p in plan.board_poses]
    write_text_atomic(out / "truth" / "board.json", json.dumps(
        {"asked": [p.to_list() for p in poses],
         "actual": [world.board_pose(p).to_list() for p in poses]}) + "\n")
    write_text_atomic(out / "truth" / "optics.json",
                      json.dumps(world.optics_truth(), indent=1) + "\n")
    model_dir = out / "truth" / "model"
    if not model_dir.exists():
        truth.write(model_dir)


#: The response bracket: 0.1 ms to 0.32 s, three exposures an octave (the white
#: standard's radiance spans less than an octave in a view, so each code of the ADC
#: is reached at some exposure).
RESPONSE_BRACKET_US = tuple(round(320_000 * 2.0 ** (-k / 3)) for k in range(36, -1, -1))


def _board_poses(dome: DomeGeometry, board: BoardSpec) -> tuple[tuple[float, ...], ...]:
    """The board's poses for this dome: tilted towards each camera lower than 45 degrees."""
    cams = np.asarray(dome.cameras, np.float64)
    low = cams[np.degrees(np.arctan2(cams[:, 2], np.hypot(cams[:, 0], cams[:, 1]))) < 45]
    azimuths = np.degrees(np.arctan2(low[:, 1], low[:, 0]))
    return tuple(tuple(p.to_list()) for p in board_poses(board, azimuths))


def _hardware(out, plan, dome, port, camera_adapter, resume, progress, client) -> dict:
    if not camera_adapter:
        raise InputError("capture: --port needs --camera-adapter MODULE:FUNCTION returning "
                         "the dome's Camera objects (see pipeline.capture.camera.Camera)")
    module, _, name = camera_adapter.partition(":")
    try:
        factory = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError, ValueError) as exc:
        raise InputError(f"capture: cannot load camera adapter {camera_adapter!r} ({exc})") \
            from None
    cameras = list(factory())
    with SerialController(port) as controller:
        nominal = dome.nominal_cameras(cameras[0].width, cameras[0].height) \
            if hasattr(cameras[0], "width") else dome.nominal_cameras()
        session = CaptureSession(out, controller, cameras, PromptOperator(), WallClock(), plan,
                                 dome=dome, nominal_cameras=nominal,
                                 info={"hardware": {"port": str(port),
                                                    "camera_adapter": camera_adapter}},
                                 progress=progress, client=client)
        return session.run(resume=resume)
