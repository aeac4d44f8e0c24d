"""``staf fit staf``, ``staf fit brdf`` and ``staf bench fit``: their arguments, and the
call of :mod:`pipeline.fit.commands` each makes."""

from __future__ import annotations

from pathlib import Path

from ..core import sizes as S
from ..core.processes import PROCESSES
from ..fit import commands
from ..fit.options import FitOptions
from .common import add_cluster_options, common, int_in, parameter_list, show


def cmd_fit_staf(args) -> int:
    knobs = dict(subset_size=args.subset, iterations=args.iterations,
                 solver_iterations=args.solver_iterations, grid=args.grid, seed=args.seed,
                 tile_pixels=args.tile_pixels, coherence=args.coherence)
    if args.parameters:
        knobs["parameters"] = parameter_list(args.parameters)
    return show(args, commands.fit_staf_command(
        args.tsv_dir, args.out, knobs=knobs, curves=args.curves, report=args.report,
        scheduler=args.scheduler, workers=args.workers, overwrite=args.overwrite))


def cmd_fit_brdf(args) -> int:
    return show(args, commands.fit_brdf_command(
        args.capture_dir, args.out, texels=args.texels, sample_size_m=args.sample_size,
        mirror_exclusion_deg=args.mirror_exclusion, scheduler=args.scheduler,
        workers=args.workers, overwrite=args.overwrite))


def cmd_bench_fit(args) -> int:
    return show(args, commands.bench_fit_command(args.out, size=args.size, frames=args.frames,
                                                 process=args.process, quick=args.quick))


def _add_fit_knobs(p) -> None:
    d = FitOptions()
    p.add_argument("--subset", type=int_in(1, S.MAX_SIDE**2), default=d.subset_size,
                   help=f"pixels in the random subset of the iteration (default {d.subset_size})")
    p.add_argument("--iterations", type=int_in(0, S.MAX_ITERATIONS), default=d.iterations,
                   help=f"two-step iterations on the subset (default {d.iterations})")
    p.add_argument("--solver-iterations", type=int_in(1, S.MAX_ITERATIONS),
                   default=d.solver_iterations,
                   help="Levenberg-Marquardt iterations per pixel "
                        f"(default {d.solver_iterations})")
    p.add_argument("--grid", type=int_in(0, 1024), default=d.grid,
                   help=f"candidate-interval grid points per side (default {d.grid})")
    p.add_argument("--seed", type=int_in(0, S.MAX_SEED), default=d.seed,
                   help="subset seed (default 0)")
    p.add_argument("--coherence", type=int_in(0, 100), default=d.coherence, metavar="N",
                   help="passes making neighbouring texels' rates and offsets coherent, so "
                        f"the factor maps interpolate; 0: every pixel alone (default "
                        f"{d.coherence})")
    p.add_argument("--parameters", metavar="LIST",
                   help="comma-separated parameters to fit (default all: "
                        "Kd.R,Kd.G,Kd.B,Ks,sigma); the others get a flat model")
    p.add_argument("--tile-pixels", type=int_in(1, S.MAX_SIDE**2), default=d.tile_pixels,
                   metavar="N",
                   help="pixels per band of rows, the unit of work and memory (a task on a "
                        f"cluster); does not change the result (default {d.tile_pixels})")


def add_fit(sub) -> None:
    """``staf fit staf`` and ``staf fit brdf``."""
    fit = sub.add_parser("fit", help="fit models").add_subparsers(dest="what", required=True)
    p = common(fit.add_parser("staf", help="fit the STAF model to a TSV-BRDF folder"))
    p.add_argument("tsv_dir", type=Path)
    p.add_argument("--out", type=Path, required=True, help="model folder to write")
    p.add_argument("--report", type=Path, help="also write the JSON fit report here")
    p.add_argument("--curves", default="1",
                   help="temporal curve sets: 1 (the paper's model, default), a number, or "
                        "auto (more when one set does not explain the data)")
    add_cluster_options(p)
    _add_fit_knobs(p)
    p.set_defaults(func=cmd_fit_staf)

    p = common(fit.add_parser("brdf", help="fit the TSV-BRDF of a calibrated capture folder"))
    p.add_argument("capture_dir", type=Path)
    p.add_argument("--out", type=Path, required=True, help="TSV-BRDF folder to write")
    p.add_argument("--texels", type=int_in(1, S.MAX_SIDE),
                   help="texel grid size (default: the capture's)")
    p.add_argument("--sample-size", type=float, help="sample side in metres (default 0.1)")
    p.add_argument("--mirror-exclusion", type=float, default=30.0,
                   help="frontal lights this close to the mirror direction are not used for "
                        "Kd (degrees, default 30)")
    add_cluster_options(p)
    p.set_defaults(func=cmd_fit_brdf)


def add_bench(sub) -> None:
    """``staf bench fit``."""
    bench = sub.add_parser("bench", help="benchmarks").add_subparsers(dest="what", required=True)
    p = common(bench.add_parser("fit", help="sweep the fit's speed/accuracy knobs"))
    p.add_argument("--out", type=Path, default=Path("build/bench-fit"))
    p.add_argument("--size", type=int_in(1, S.MAX_SIDE), default=200)
    p.add_argument("--frames", type=int_in(1, S.MAX_FRAMES), default=30)
    p.add_argument("--process", choices=PROCESSES, default="drying")
    p.add_argument("--quick", action="store_true", help="small sweep (seconds)")
    p.set_defaults(func=cmd_bench_fit)
