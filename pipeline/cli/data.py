"""``staf import cave`` and ``staf synth``: their arguments, and the call of
:mod:`pipeline.core.commands` each makes."""

from __future__ import annotations

from pathlib import Path

from ..core import commands
from ..core import sizes as S
from ..core.processes import PROCESSES
from .common import common, int_in, real_in, show


def cmd_import_cave(args) -> int:
    return show(args, commands.import_cave_command(args.src, args.out,
                                                   model_out=args.model_out,
                                                   overwrite=args.overwrite))


def cmd_synth(args) -> int:
    return show(args, commands.synth_command(
        args.out, process=args.process, size=args.size, frames=args.frames, noise=args.noise,
        seed=args.seed, truth_out=args.truth_out, overwrite=args.overwrite))


def add_import(sub) -> None:
    """``staf import cave``."""
    imp = sub.add_parser("import", help="import external data").add_subparsers(
        dest="what", required=True)
    p = common(imp.add_parser("cave", help="import a Columbia STAF database sample"))
    p.add_argument("src", type=Path, help="sample folder (tvBTFss-info.txt, TSparamNew/, SIM/)")
    p.add_argument("--out", type=Path, required=True, help="TSV-BRDF folder to write")
    p.add_argument("--model-out", type=Path, help="also import the SIM/ STAF model here")
    p.set_defaults(func=cmd_import_cave)


def add_synth(sub) -> None:
    """``staf synth``."""
    p = common(sub.add_parser("synth", help="write a synthetic TSV-BRDF sample"))
    p.add_argument("--process", choices=PROCESSES, default="drying")
    p.add_argument("--size", type=int_in(1, S.MAX_SIDE), default=64)
    p.add_argument("--frames", type=int_in(1, S.MAX_FRAMES), default=30)
    p.add_argument("--noise", type=real_in(0.0, 1.0), default=0.01,
                   help="noise as a fraction of each parameter's peak (default 0.01)")
    p.add_argument("--seed", type=int_in(0, S.MAX_SEED), default=0)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--truth-out", type=Path, help="also write the ground-truth model")
    p.set_defaults(func=cmd_synth)
