"""Benchmark: the whole ``staf fit staf`` command, today against a baseline revision (issue 20).

Usage::

    .venv/bin/python benchmarks/bench_staf_command.py [--sizes 100,200,400] [--frames 30]
        [--repeats 3] [--baseline REV] [--out DIR] [--smoke]

Times what a user waits for: ``python -m pipeline fit staf TSV --out MODEL`` as a
new process, on synthetic rusting stacks of ``--sizes`` squared texels over
``--frames`` frames (written once by ``staf synth``). The same command runs from
this checkout and from a ``git worktree`` of ``--baseline`` (default: the commit
before issue 20's work), with the same interpreter and packages, alternating,
``--repeats`` times each: medians and the ratio. Warm runs reuse numba's cache;
one cold run per checkout and size starts from an empty cache
(``NUMBA_CACHE_DIR``), and one first fit after ``staf compile-kernels`` (what
``make setup`` leaves on a fresh machine) shows what a new install pays. The fitted maps
of both are compared (largest difference per factor map, and the RMS difference of their
evaluations over texels and frames), and so is each fit's error against the synthetic
truth: the RMS over texels and frames of the model's evaluation minus the truth's, per
parameter (the two codes' fits are the same model when these agree within their noise,
whether or not the maps are the same bit for bit).

Writes to ``--out`` (default ``build/bench-staf-command``): ``bench_staf_command.json``
(the baseline and a row per size) and ``bench_staf_command.md``, the line printed per
size.

``--smoke``: one size, 16 squared texels over 8 frames, one warm repeat (``--sizes``,
``--frames``, ``--repeats`` unless given): the same cold and warm fits of both
checkouts, the same comparisons and ratios, but no ``compile-kernels`` and first fit
after it (that step takes the same ~30 s of CPU at every size; the row has no
``compile_kernels_s`` / ``today_after_setup_s``). About 20 s of CPU, most of it the
baseline's cold fit compiling its kernels (40 s of wall time on a busy 2-core machine).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "cdf9a4f"


def _fit(code: Path, tsv: Path, out: Path, cache: Path) -> float:
    # Bytecode caches written and used, as in a user's shell (some sandboxes set
    # PYTHONDONTWRITEBYTECODE, which makes every run compile the modules it changed).
    env = {**{k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"},
           "PYTHONPATH": str(code), "NUMBA_CACHE_DIR": str(cache)}
    shutil.rmtree(out, ignore_errors=True)
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "pipeline", "fit", "staf", str(tsv), "--out",
                           str(out)], cwd=code, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"fit from {code} failed:\n{done.stderr[-2000:]}")
    return seconds


def _rms(difference: np.ndarray) -> dict[str, float]:
    """Per parameter, the RMS over texels and frames of ``(F, H, W, 5)`` differences."""
    from pipeline.core.params import PARAMETER_NAMES

    flat = difference.reshape(-1, difference.shape[-1]).astype(np.float64)
    return dict(zip(PARAMETER_NAMES, np.sqrt(np.mean(flat**2, axis=0)).tolist(), strict=True))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes")
    parser.add_argument("--frames", type=int)
    parser.add_argument("--repeats", type=int)
    parser.add_argument("--baseline", default=BASELINE)
    parser.add_argument("--process", default="rusting", help="synthetic process")
    parser.add_argument("--out", type=Path, default=Path("build/bench-staf-command"))
    parser.add_argument("--smoke", action="store_true",
                        help="one 16 x 16 x 8 stack, one repeat (module docstring)")
    args = parser.parse_args(argv)
    for name, full, smoke in (("sizes", "100,200,400", "16"), ("frames", 30, 8),
                              ("repeats", 3, 1)):
        if getattr(args, name) is None:
            setattr(args, name, smoke if args.smoke else full)
    from pipeline.core.params import PARAMETER_NAMES
    from pipeline.core.staf import StafModel
    from pipeline.core.tsv import TsvBrdf

    sizes = [int(s) for s in args.sizes.split(",")]
    work = Path(tempfile.mkdtemp(prefix="bench-staf-"))
    baseline = work / "baseline"
    subprocess.run(["git", "worktree", "add", "--detach", str(baseline), args.baseline],
                   cwd=ROOT, check=True, capture_output=True)
    rows, lines = [], []
    try:
        for size in sizes:
            tsv = work / f"tsv{size}"
            truth = work / f"truth{size}"
            subprocess.run([sys.executable, "-m", "pipeline", "synth", "--process", args.process,
                            "--size", str(size), "--frames", str(args.frames), "--out",
                            str(tsv), "--truth-out", str(truth)], cwd=ROOT, check=True,
                           capture_output=True)
            row = {"size": size, "frames": args.frames, "process": args.process}
            for name, code in (("today", ROOT), ("baseline", baseline)):
                cold = work / f"cache-{name}-{size}"
                row[f"{name}_cold_s"] = _fit(code, tsv, work / f"m-{name}", cold)
            # A fresh install as make setup leaves it: the kernels compiled, no fit run yet.
            # (Not in --smoke: compile-kernels takes the same ~30 s at every size.)
            if not args.smoke:
                installed = work / f"cache-setup-{size}"
                start = time.perf_counter()
                subprocess.run([sys.executable, "-m", "pipeline", "compile-kernels"], cwd=ROOT,
                               env={**os.environ, "PYTHONPATH": str(ROOT),
                                    "NUMBA_CACHE_DIR": str(installed)}, check=True,
                               capture_output=True)
                row["compile_kernels_s"] = time.perf_counter() - start
                row["today_after_setup_s"] = _fit(ROOT, tsv, work / "m-today", installed)
            warm = {name: [] for name in ("today", "baseline")}
            for _ in range(args.repeats):
                for name, code in (("today", ROOT), ("baseline", baseline)):
                    warm[name].append(_fit(code, tsv, work / f"m-{name}",
                                           work / f"cache-{name}-{size}"))
            for name, values in warm.items():
                row[f"{name}_warm_s"] = float(np.median(values))
            row["speedup_warm"] = row["baseline_warm_s"] / row["today_warm_s"]
            row["speedup_cold"] = row["baseline_cold_s"] / row["today_cold_s"]
            today, base = (StafModel.read(work / f"m-{n}") for n in ("today", "baseline"))
            row["max_difference"] = {f: float(np.abs(getattr(today, f) - getattr(base, f))
                                              .max()) for f in "ADRO"}
            times = TsvBrdf.read_header(tsv).time.times
            clean = StafModel.read(truth).evaluate_frames(times)
            evaluated = {}
            for name, model in (("today", today), ("baseline", base)):
                evaluated[name] = model.evaluate_frames(times).astype(np.float64)
                row[f"{name}_error_rms"] = _rms(evaluated[name] - clean)
            # Where the fits differ (another minimum along a valley of Eq. 6), what a renderer
            # evaluates from them differs by this much.
            row["evaluation_difference_rms"] = _rms(evaluated["today"] - evaluated["baseline"])
            rows.append(row)
            line = (f"{size}x{size}x{args.frames}: today {row['today_warm_s']:.2f} s warm "
                    f"({row['today_cold_s']:.2f} s cold, " + (
                        f"{row['today_after_setup_s']:.2f} s first fit after setup"
                        if "today_after_setup_s" in row else "no fit after setup: --smoke")
                    + f"), baseline {args.baseline} "
                    f"{row['baseline_warm_s']:.2f} s ({row['baseline_cold_s']:.2f} s): "
                    f"{row['speedup_warm']:.2f}x warm, {row['speedup_cold']:.2f}x cold; "
                    f"largest map difference {max(row['max_difference'].values()):.2e}, "
                    "evaluations' RMS difference " + ", ".join(
                        f"{p} {v:.1e}" for p, v in row["evaluation_difference_rms"].items())
                    + "; "
                    "error against the truth (RMS) today / baseline: " + ", ".join(
                        f"{p} {row['today_error_rms'][p]:.2e} / {row['baseline_error_rms'][p]:.2e}"
                        for p in PARAMETER_NAMES))
            lines.append(line)
            print(line, flush=True)
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(baseline)], cwd=ROOT,
                       capture_output=True)
        shutil.rmtree(work, ignore_errors=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_staf_command.json").write_text(json.dumps(
        {"baseline": args.baseline, "rows": rows}, indent=1) + "\n")
    (args.out / "bench_staf_command.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
