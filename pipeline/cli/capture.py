"""``staf capture`` and ``staf calibrate``: their arguments, and the call of
:mod:`pipeline.capture.commands` each makes."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..capture import commands
from ..core import sizes as S
from ..core.errors import InputError
from ..core.processes import PROCESSES
from .common import add_cluster_options, int_in, json_option, real_in, show, size


def cmd_capture(args) -> int:
    leds = None
    if args.leds is not None:
        try:
            leds = [int(v) for v in args.leds.split(",")]
        except ValueError:
            raise InputError(f"--leds: expected comma-separated LED indices such as 80,84,95, "
                             f"got {args.leds!r}") from None
    try:
        resolution = size(args.resolution)
    except argparse.ArgumentTypeError as exc:
        raise InputError(f"--resolution: {exc}") from None
    return show(args, commands.capture_command(
        args.out, fault_rate=args.sim_fault_rate, failed_lamps=args.sim_failed_lamp,
        failed_cameras=args.sim_failed_camera, ideal_optics=args.sim_ideal_optics,
        stage_repeatability_m=args.stage_repeatability, scheduler=args.scheduler,
        workers=args.workers, progress=sys.stderr.isatty(),
        frames=args.frames, interval_s=args.interval, sim=args.sim, port=args.port,
        camera_adapter=args.camera_adapter, dome_file=args.dome, resume=args.resume,
        realtime=args.realtime, seed=args.seed, resolution=resolution, fov_deg=args.fov,
        texels=args.texels, leds=leds, min_elevation_deg=args.min_elevation,
        white_shots=args.white_shots, calibration=not args.no_calibration))


def cmd_calibrate(args) -> int:
    return show(args, commands.calibrate_command(args.capture_dir,
                                                 distortion=not args.pinhole))


def add_capture(sub) -> None:
    """``staf capture``."""
    p = sub.add_parser("capture", help="run a time-lapse capture session")
    json_option(p)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--sim", choices=PROCESSES, help="simulated dome with this sample family")
    src.add_argument("--port", help="serial device of the dome controller (hardware)")
    p.add_argument("--camera-adapter", help="hardware cameras: MODULE:FUNCTION returning them")
    p.add_argument("--frames", type=int_in(1, S.MAX_FRAMES), required=True,
                   help="time frames to capture")
    p.add_argument("--interval", type=real_in(0.0, S.MAX_TIME), required=True,
                   help="seconds between the starts of consecutive frames")
    p.add_argument("--out", type=Path, required=True, help="capture folder")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted session (same command line)")
    p.add_argument("--realtime", action="store_true",
                   help="simulated sessions wait for real time between frames")
    p.add_argument("--dome", type=Path, help="dome description (JSON/TOML; default: the paper's)")
    p.add_argument("--leds", help="comma-separated LED indices (default: upper hemisphere)")
    p.add_argument("--min-elevation", type=float, default=0.0,
                   help="lowest LED elevation used, degrees (default 0)")
    p.add_argument("--white-shots", type=int_in(1, 256), default=4,
                   help="shots of the white standard averaged per pair (default 4)")
    p.add_argument("--stage-repeatability", type=float, metavar="METRES",
                   help="the wand stage's repeatability, one standard deviation (its data "
                        "sheet's; default the dome's stage, 2e-5 m): the calibration's "
                        "prior on each wand position")
    p.add_argument("--no-calibration", action="store_true",
                   help="skip the wand, board and mirror-ball captures")
    p.add_argument("--sim-ideal-optics", action="store_true",
                   help="simulated pinhole cameras with linear sensors (default: each with "
                        "its own distorted lens, vignetting and response curve)")
    p.add_argument("--seed", type=int_in(0, S.MAX_SEED), default=0, help="simulation seed")
    p.add_argument("--resolution", default="128x96", help="simulated camera WIDTHxHEIGHT")
    p.add_argument("--fov", type=real_in(0.0, 179.0, open_low=True), default=16.0,
                   help="simulated cameras' field of view")
    p.add_argument("--texels", type=int_in(1, S.MAX_SIDE), default=64,
                   help="simulated sample texture size")
    p.add_argument("--sim-fault-rate", type=float, default=0.0,
                   help="fraction of frames damaged on the simulated line (a byte lost or "
                        "a bit flipped), each direction, 0 to 1 (default 0)")
    p.add_argument("--sim-failed-lamp", type=int_in(0, 1 << 20), action="append", default=[],
                   help="an LED of the simulated dome that fails (repeatable)")
    p.add_argument("--sim-failed-camera", type=int_in(0, 1 << 20), action="append", default=[],
                   help="a camera of the simulated dome that fails (repeatable)")
    add_cluster_options(p, "merge each light's exposures")
    p.set_defaults(func=cmd_capture)


def add_calibrate(sub) -> None:
    """``staf calibrate``."""
    p = sub.add_parser("calibrate", help="geometric calibration of a capture folder")
    p.add_argument("--json", action="store_true", help="print the calibration report as JSON")
    p.add_argument("--pinhole", action="store_true",
                   help="ignore the lenses' distortion (pinhole cameras), to compare")
    p.add_argument("capture_dir", type=Path)
    p.set_defaults(func=cmd_calibrate)
