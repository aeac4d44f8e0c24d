"""``staf env``, ``staf compile-kernels`` and ``staf demo``: their arguments, and the
calls they make."""

from __future__ import annotations

import sys
from pathlib import Path

from ..core import commands
from ..core import sizes as S
from ..core.outcome import Outcome
from ..core.processes import PROCESSES
from .common import common, int_in, json_option, show, size


def cmd_env(args) -> int:
    return show(args, commands.env_command())


def cmd_compile_kernels(args) -> int:
    # Two stages' kernels, and stages never import each other: the command line (top
    # level) is where the one-time set-up of both is summed.
    from ..capture.camera import compile_kernels as compile_capture_kernels
    from ..capture.sim_dome import compile_kernels as compile_simulator_kernels
    from ..fit.staf_fit import compile_kernels

    seconds = compile_kernels() + compile_capture_kernels() + compile_simulator_kernels()
    return show(args, Outcome({"seconds": round(seconds, 2)},
                              f"compiled (or found cached) the fits' and the capture's "
                              f"kernels in {seconds:.1f} s"))


def cmd_demo(args) -> int:
    # The demo runs every stage (numpy at once): imported when it runs.
    from ..demo import demo_command

    return show(args, demo_command(args.out, frames=args.frames, texels=args.texels,
                                   resolution=args.resolution, process=args.process,
                                   seed=args.seed, overwrite=args.overwrite,
                                   gallery=args.gallery,
                                   capture_progress=sys.stderr.isatty()))


def add_compile_kernels(sub) -> None:
    """``staf compile-kernels``."""
    p = sub.add_parser("compile-kernels",
                       help="compile the BRDF fit's and the capture's numba kernels into "
                            "their cache and check the STAF fit's compiled ones, once per "
                            "machine (make setup runs it; a farm node's image should too)")
    json_option(p)
    p.set_defaults(func=cmd_compile_kernels)


def add_env(sub) -> None:
    """``staf env``."""
    p = sub.add_parser("env", help="print the environment other tools need (USD plugin, "
                                   "MaterialX library)")
    p.add_argument("--json", action="store_true", help="print them as JSON")
    p.set_defaults(func=cmd_env)


def add_demo(sub) -> None:
    """``staf demo``."""
    p = common(sub.add_parser("demo", help="simulated capture -> calibration -> BRDF fit -> "
                                           "STAF fit -> report"))
    p.add_argument("--out", type=Path, default=Path("build/demo"))
    p.add_argument("--frames", type=int_in(1, S.MAX_FRAMES), default=12)
    p.add_argument("--texels", type=int_in(1, S.MAX_SIDE), default=32,
                   help="sample texture and texel grid size")
    p.add_argument("--resolution", default="96x72", type=size,
                   help="simulated camera WIDTHxHEIGHT")
    p.add_argument("--process", choices=PROCESSES, default="drying")
    p.add_argument("--seed", type=int_in(0, S.MAX_SEED), default=0)
    p.add_argument("--gallery", action="store_true",
                   help="then every editing application (normalize, extrapolate, control, "
                        "transfer, synthesize, two curve sets) published and rendered")
    p.set_defaults(func=cmd_demo)
