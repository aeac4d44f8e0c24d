"""Benchmark: the project's full-resolution Eq. 6 step vs. per-pixel scipy Levenberg-Marquardt.

Usage::

    .venv/bin/python benchmarks/bench_eq6.py [--size 400] [--frames 30]
        [--baseline-pixels 2000] [--process drying] [--json FILE] [--out DIR] [--smoke]

One run, one synthetic sample (default: ``drying``, 400x400, 30 frames, 1%
noise, all five parameters):

1. warm-up: ``solve_eq6`` on a few pixels; its time (the compiled kernels
   load, their thread pool starts) is reported separately;
2. ``fit_staf`` on the sample, untraced: its per-parameter phase timings
   (the subset iteration of one parameter, 400 pixels x 5 iterations, has
   the floor <= 1 s) and its fitted phi curves, which serve as *the same
   phi* for both methods below;
3. ``fit_staf`` again under :mod:`tracemalloc` (numpy's allocations are
   traced; the compiled kernels allocate nothing large): peak traced memory vs.
   the input stack's ``tsv.values.nbytes`` (floor: <= 3x), and ``ru_maxrss``;
4. the project's step: ``solve_eq6`` on all pixels of all 5 parameters with
   that phi and the keywords of the fit's own full-resolution call
   (:func:`pipeline.fit.staf_fit.full_resolution_settings`:
   ``max_iter``, ``grid``, ``starts``, amplitude bound ``a_max``,
   ``good_fit``; floor: <= 10 s for 400x400x30);
5. the baseline (:func:`pipeline.fit.bench.baseline_point`):
   ``scipy.optimize.least_squares(method="lm")`` per pixel on
   ``--baseline-pixels`` random pixels (the same pixels for every parameter
   and for both methods' errors), started at the paper's ``A = 1, D = 0,
   R = 1, O = 0`` with an analytic Jacobian; its time per pixel is scaled to
   H * W pixels x 5 parameters (floor: project >= 200x faster);
6. RMS of the residual vs. the noisy data and vs. the clean stack on the
   sample, for both methods, and the project's over all pixels (floor:
   project RMS <= 1.02 x baseline RMS, per parameter and pooled).

The baseline runs in one Python thread; the project's kernels use a thread per
core (printed). Nothing in the environment is changed. The exit status
is 0 unless ``--strict`` is given and a floor fails.

Writes to ``--out`` (default ``build/bench-eq6``): ``eq6.json`` (every figure, as
``--json FILE`` also writes) and ``eq6.txt`` (the printed table, the speed ratio and the
floors' verdicts).

``--smoke``: the same steps on a 32x32 sample of 12 frames, the baseline on 50 pixels
per parameter (seconds; the floors, sized for 400x400x30, are printed, not meant to pass).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import resource
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from pipeline.core import kernels
from pipeline.core.eq6 import Eq6Result, solve_eq6
from pipeline.core.params import PARAMETER_NAMES
from pipeline.core.synthetic import synthesize
from pipeline.fit.bench import (
    baseline_point,
    parameter_series,
    pooled_rms,
    random_pixels,
    squared_errors,
)
from pipeline.fit.staf_fit import FitOptions, data_range, fit_staf, full_resolution_settings

FLOOR_FULL_RES_S = 10.0
FLOOR_SPEEDUP = 200.0
FLOOR_RMS_RATIO = 1.02
FLOOR_SUBSET_S = 1.0
FLOOR_PEAK_RATIO = 3.0
SMOKE_SIZE, SMOKE_FRAMES, SMOKE_PIXELS = 32, 12, 50

clock = time.perf_counter


def _parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", type=int, default=400, help="image side in pixels (default 400)")
    ap.add_argument("--frames", type=int, default=30, help="frames (default 30)")
    ap.add_argument("--baseline-pixels", type=int, default=2000,
                    help="random pixels per parameter for the baseline (default 2000)")
    ap.add_argument("--process", default="drying", help="synthetic process (default drying)")
    ap.add_argument("--noise", type=float, default=0.01, help="noise fraction (default 0.01)")
    ap.add_argument("--seed", type=int, default=0, help="seed of data and pixel sample")
    ap.add_argument("--baseline-start", choices=("paper", "linear"), default="paper",
                    help="baseline start: paper A=1,D=0,R=1,O=0 (default) or linear A,D")
    ap.add_argument("--baseline-jac", choices=("analytic", "2-point", "3-point"),
                    default="analytic", help="baseline Jacobian (default analytic)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="time the project's step this many times, report the fastest "
                         "(default 1)")
    ap.add_argument("--json", metavar="FILE", help="write all figures as JSON to FILE")
    ap.add_argument("--strict", action="store_true", help="exit with status 1 if a floor fails")
    ap.add_argument("--out", type=Path, default=Path("build/bench-eq6"),
                    help="folder for eq6.json and eq6.txt (default build/bench-eq6)")
    ap.add_argument("--smoke", action="store_true",
                    help="32x32 pixels, 12 frames, baseline on 50 pixels (seconds)")
    args = ap.parse_args(argv)
    if args.smoke:
        args.size, args.frames, args.baseline_pixels = SMOKE_SIZE, SMOKE_FRAMES, SMOKE_PIXELS
    return args


def _solve_like_fit_staf(times, values, weights, phi, kwargs, chunk):
    """``solve_eq6`` over all pixels as ``fit_staf`` runs it: in chunks, BLAS single-threaded."""
    parts = []
    with threadpool_limits(limits=1, user_api="blas"):
        for start in range(0, values.shape[0], chunk):
            sl = slice(start, start + chunk)
            parts.append(solve_eq6(times, values[sl], weights[sl], phi, **kwargs))
    return Eq6Result(**{f: np.concatenate([getattr(r, f) for r in parts])
                        for f in Eq6Result.__dataclass_fields__})


def _mib(n_bytes: float) -> float:
    return n_bytes / 2**20


def _verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def main(argv=None) -> int:
    args = _parse(argv)
    h = w = args.size
    n_pix = h * w
    options = FitOptions(seed=args.seed)
    out: dict = {"config": {
        "size": [h, w], "frames": args.frames, "process": args.process, "noise": args.noise,
        "seed": args.seed, "baseline_pixels": args.baseline_pixels,
        "baseline_start": args.baseline_start, "baseline_jac": args.baseline_jac,
        "solver_iterations": options.solver_iterations, "grid": options.grid,
        "kernel_threads": kernels.loaded()["threads"], "repeat": args.repeat,
    }}

    out["loadavg_start"] = os.getloadavg()[0]
    t0 = clock()
    sample = synthesize(args.process, (h, w), args.frames, noise=args.noise, seed=args.seed)
    tsv = sample.tsv
    times = np.asarray(tsv.time.times, np.float64)
    out["synthesize_s"] = clock() - t0
    print(f"data: {args.process} {w}x{h}, {args.frames} frames, {args.noise:.0%} noise; "
          f"stack {_mib(tsv.values.nbytes):.1f} MiB; synthesized in {out['synthesize_s']:.1f} s",
          flush=True)

    # 1. warm-up on a few pixels (the compiled kernels load, the thread pool starts).
    few = parameter_series(tsv.values, 0, np.arange(min(8, n_pix)))
    t0 = clock()
    solve_eq6(times, few, np.ones_like(few), sample.truth.phi[0],
              max_iter=options.solver_iterations, grid=options.grid)
    out["compile_s"] = clock() - t0
    print(f"first call (the kernels load): {out['compile_s']:.2f} s", flush=True)

    # 2. the fit: timings and the phi both methods share.
    t0 = clock()
    model, report = fit_staf(tsv, options)
    out["fit_wall_s"] = clock() - t0
    out["fit_rms"] = report.rms
    out["fit_timings_s"] = report.phase_timings()
    out["fit_parameter_timings_s"] = {p.name: dict(p.timings_s) for p in report.parameters}
    phis = model.phi
    print(f"fit_staf: {out['fit_wall_s']:.1f} s, RMS {report.rms:.5f}", flush=True)

    # 3. peak memory of a fit under tracemalloc.
    tracemalloc.start()
    tracemalloc.reset_peak()
    t0 = clock()
    fit_staf(tsv, options)
    traced_s = clock() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    out["memory"] = {
        "traced_fit_s": traced_s,
        "tracemalloc_peak_bytes": peak,
        "input_values_bytes": int(tsv.values.nbytes),
        "peak_over_input": peak / tsv.values.nbytes,
        "ru_maxrss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
    }
    print(f"traced fit_staf: {traced_s:.1f} s, peak {_mib(peak):.1f} MiB", flush=True)

    # 4. the project's full-resolution Eq. 6 step with the fitted phi.
    pixels = random_pixels(n_pix, args.baseline_pixels, args.seed)
    project: dict = {}
    full_err, sample_err = [], []
    for k, name in enumerate(PARAMETER_NAMES):
        t0 = clock()
        values = np.ascontiguousarray(tsv.values[..., k].reshape(tsv.n_frames, n_pix).T)
        weights = np.ascontiguousarray(
            tsv.valid[..., k].reshape(tsv.n_frames, n_pix).T, dtype=np.float32)
        layout_s = clock() - t0
        kwargs = full_resolution_settings(phis[k], options, data_range(values, weights > 0),
                                          report.parameters[k].noise_floor ** 2)
        solve_s = float("inf")
        for _ in range(max(args.repeat, 1)):
            t0 = clock()
            res = _solve_like_fit_staf(times, values, weights, phis[k], kwargs,
                                       options.chunk_pixels)
            solve_s = min(solve_s, clock() - t0)
        clean = parameter_series(sample.clean, k)
        e_full = squared_errors(times, phis[k], res.A, res.D, res.R, res.O, values, weights,
                                clean)
        e_sample = squared_errors(times, phis[k], res.A[pixels], res.D[pixels], res.R[pixels],
                                  res.O[pixels], values[pixels], weights[pixels], clean[pixels])
        full_err.append(e_full)
        sample_err.append(e_sample)
        project[name] = {"layout_s": layout_s, "solve_s": solve_s, "solve_eq6_kwargs": kwargs,
                         "rms_all": pooled_rms([e_full]),
                         "rms_clean_all": pooled_rms([e_full], "sse_clean"),
                         "rms_sample": pooled_rms([e_sample]),
                         "rms_clean_sample": pooled_rms([e_sample], "sse_clean")}
        print(f"project Eq. 6 {name}: {solve_s:.2f} s", flush=True)
        del values, weights, clean
    full_res_s = sum(p["solve_s"] for p in project.values())
    out["project"] = {
        "parameters": project,
        "full_res_s": full_res_s,
        "layout_s": sum(p["layout_s"] for p in project.values()),
        "rms_all": pooled_rms(full_err), "rms_clean_all": pooled_rms(full_err, "sse_clean"),
        "rms_sample": pooled_rms(sample_err),
        "rms_clean_sample": pooled_rms(sample_err, "sse_clean"),
    }

    # 5. the baseline on the same pixels and phi.
    base, _ = baseline_point(
        tsv, phis, pixels, clean=sample.clean, start=args.baseline_start, jac=args.baseline_jac,
        progress=lambda label, done, total: print(f"{label} ({done}/{total})", flush=True))
    for p in base["parameters"].values():
        p.pop("errors")
    out["baseline"] = base

    # 6. verdicts.
    speedup = base["full_image_s"] / full_res_s
    rms_ok = {name: project[name]["rms_sample"] <= FLOOR_RMS_RATIO * base["parameters"][name]["rms"]
              for name in PARAMETER_NAMES}
    rms_ok["pooled"] = out["project"]["rms_sample"] <= FLOOR_RMS_RATIO * base["rms"]
    subset = {name: t.get("subset_iteration", 0.0)
              for name, t in out["fit_parameter_timings_s"].items()}
    floors = {
        "full_res_le_10s": full_res_s <= FLOOR_FULL_RES_S,
        "speedup_ge_200x": speedup >= FLOOR_SPEEDUP,
        "rms_le_1.02x_baseline": all(rms_ok.values()),
        "subset_iteration_le_1s": all(s <= FLOOR_SUBSET_S for s in subset.values()),
        "peak_memory_le_3x_input": out["memory"]["peak_over_input"] <= FLOOR_PEAK_RATIO,
    }
    out["speedup"] = speedup
    out["rms_ok"] = rms_ok
    out["floors"] = floors

    out["loadavg_end"] = os.getloadavg()[0]
    table = io.StringIO()
    with contextlib.redirect_stdout(table):
        _print_table(args, out, subset)
    print(table.getvalue(), end="")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "eq6.txt").write_text(table.getvalue())
    (args.out / "eq6.json").write_text(json.dumps(out, indent=2) + "\n")
    print(f"\nwrote {args.out / 'eq6.json'}, {args.out / 'eq6.txt'}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
        print(f"\nwrote {args.json}")
    return 1 if args.strict and not all(floors.values()) else 0


def _print_table(args, out, subset) -> None:
    h, w = out["config"]["size"]
    proj, base, mem = out["project"], out["baseline"], out["memory"]
    floors = out["floors"]
    line = "-" * 92
    print(f"\n{line}\nEq. 6 benchmark: {args.process} {w}x{h}x{args.frames}, 5 parameters, "
          f"{args.noise:.0%} noise; kernel threads {out['config']['kernel_threads']}; "
          f"baseline on {base['pixels_per_parameter']} px/param\n"
          f"1-min load average at start {out['loadavg_start']:.2f}, at end "
          f"{out['loadavg_end']:.2f} (other processes distort the timings)\n{line}")
    print(f"{'parameter':<9} | {'project s':>9} | {'baseline s':>10} {'(est. full)':>11} | "
          f"{'RMS proj':>9} {'RMS base':>9} | {'clean proj':>10} {'clean base':>10} | "
          f"{'RMS all px':>10}")
    for name in PARAMETER_NAMES:
        p, b = proj["parameters"][name], base["parameters"][name]
        print(f"{name:<9} | {p['solve_s']:>9.2f} | {b['measured_s']:>10.2f} "
              f"{b['full_image_s']:>11.0f} | {p['rms_sample']:>9.5f} {b['rms']:>9.5f} | "
              f"{p['rms_clean_sample']:>10.5f} {b['rms_clean']:>10.5f} | {p['rms_all']:>10.5f}")
    print(f"{'all':<9} | {proj['full_res_s']:>9.2f} | {base['measured_s']:>10.2f} "
          f"{base['full_image_s']:>11.0f} | {proj['rms_sample']:>9.5f} {base['rms']:>9.5f} | "
          f"{proj['rms_clean_sample']:>10.5f} {base['rms_clean']:>10.5f} | "
          f"{proj['rms_all']:>10.5f}")
    print(line)
    print(f"project full-res Eq. 6 (solve_eq6, all {h * w} px x 5): {proj['full_res_s']:.2f} s "
          f"(+ {proj['layout_s']:.2f} s pixel-major layout; first call "
          f"{out['compile_s']:.2f} s excluded)")
    kw = proj["parameters"][PARAMETER_NAMES[0]]["solve_eq6_kwargs"]
    print("solve_eq6 keywords (as fit_staf's full-resolution call; a_max, good_fit per "
          f"parameter), {PARAMETER_NAMES[0]}: "
          + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                      for k, v in kw.items()))
    print(f"project RMS over all pixels: {proj['rms_all']:.5f} vs noisy, "
          f"{proj['rms_clean_all']:.5f} vs clean")
    print(f"baseline: {base['method']}, start {base['start']}, jac {base['jac']}; "
          f"{base['measured_s']:.1f} s measured, {base['full_image_s']:.0f} s "
          f"(= {base['full_image_s'] / 60:.1f} min) scaled to {h * w} px x 5")
    print(f"speed ratio baseline / project: {out['speedup']:.0f}x")
    print(f"fit_staf: {out['fit_wall_s']:.1f} s total, phases "
          + ", ".join(f"{k} {v:.2f} s" for k, v in out["fit_timings_s"].items()))
    print("subset iteration per parameter: "
          + ", ".join(f"{k} {v:.3f} s" for k, v in subset.items()))
    print(f"peak traced memory of fit_staf: {_mib(mem['tracemalloc_peak_bytes']):.1f} MiB = "
          f"{mem['peak_over_input']:.2f}x the input values ({_mib(mem['input_values_bytes']):.1f}"
          f" MiB); ru_maxrss {mem['ru_maxrss_kib'] / 1024:.1f} MiB (whole process)")
    print(line)
    rms_fail = [k for k, ok in out["rms_ok"].items() if not ok]
    print(f"[{_verdict(floors['full_res_le_10s'])}] full-res Eq. 6, 5 params: "
          f"{proj['full_res_s']:.2f} s <= {FLOOR_FULL_RES_S:.0f} s")
    print(f"[{_verdict(floors['speedup_ge_200x'])}] speed-up vs baseline: "
          f"{out['speedup']:.0f}x >= {FLOOR_SPEEDUP:.0f}x")
    print(f"[{_verdict(floors['rms_le_1.02x_baseline'])}] project RMS <= 1.02 x baseline RMS "
          f"(per parameter and pooled): {proj['rms_sample']:.5f} vs {base['rms']:.5f}"
          + (f"; fails for {', '.join(rms_fail)}" if rms_fail else ""))
    print(f"[{_verdict(floors['subset_iteration_le_1s'])}] subset iteration of one parameter "
          f"<= {FLOOR_SUBSET_S:.0f} s: max {max(subset.values()):.3f} s")
    print(f"[{_verdict(floors['peak_memory_le_3x_input'])}] peak memory <= "
          f"{FLOOR_PEAK_RATIO:.0f}x input: {mem['peak_over_input']:.2f}x")


if __name__ == "__main__":
    sys.exit(main())
