"""Benchmark: ``staf edit synthesize`` to studio sizes, today against a baseline revision
(issue 39).

Usage::

    .venv/bin/python benchmarks/bench_synthesize.py [--cases 128:1024,400:4096]
        [--frames 20] [--baseline REV] [--baseline-max N] [--publish] [--out DIR] [--smoke]

Per case ``IN:OUT``, a fitted synthetic rusting sample of ``IN`` squared texels over
``--frames`` frames (``staf synth``, then ``staf fit staf``) is enlarged to ``OUT``
squared texels by ``python -m pipeline edit synthesize`` as a new process, from this
checkout and from a ``git worktree`` of ``--baseline`` (default 7ebb809, quilting
that scanned every window's pixels for every patch), with the same interpreter:
wall time and the process's peak resident memory (``wait4``'s ``ru_maxrss``). The
baseline runs only up to ``--baseline-max`` texels a side (default 1024: at 4096 it
ran for over 15 minutes). Both syntheses are judged the way ``tests/edit`` judges one:
the mean and spread of every parameter at t = 0 and 1 against the input's, and the
seam statistic of ``edit_report.json``. ``--publish`` then publishes the synthesized
model (``staf publish``, fitted MIP levels included) from each checkout, with its wall
time and peak memory; the baseline's compiled kernels are built in its worktree first
(``build_ext --inplace``, untimed).

Writes ``bench_synthesize.json`` and ``bench_synthesize.md`` (the lines printed) to
``--out`` (default ``build/bench-synthesize``).

``--smoke``: one case, 32:96 over 6 frames (``--cases``, ``--frames`` unless given),
both checkouts, publishing too: the same commands and checks in seconds.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _process import run_staf

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "7ebb809"


def _statistics(model_dir: Path) -> dict:
    """Per time 0 and 1: every parameter's mean and spread over the texels."""
    from pipeline.core.staf import StafModel

    model = StafModel.read(model_dir)
    out = {}
    for t in (0.0, 1.0):
        values = model.evaluate(t).reshape(-1, 5).astype(np.float64)
        out[str(t)] = {"mean": values.mean(0).tolist(), "std": values.std(0).tolist()}
    return out


def _relative(stats: dict, reference: dict) -> tuple[float, float]:
    """The largest relative difference of a parameter's mean, and of its spread, from
    the input's, at t = 0 and 1 (what ``tests/edit`` bounds: 5% and 20%)."""
    means, spreads = [0.0], [0.0]
    for t, ref in reference.items():
        mean0, std0 = np.asarray(ref["mean"]), np.asarray(ref["std"])
        mean, std = np.asarray(stats[t]["mean"]), np.asarray(stats[t]["std"])
        means.append(float(np.max(np.abs(mean - mean0) / np.maximum(np.abs(mean0), 1e-12))))
        varies = std0 > 1e-6 * np.maximum(np.abs(mean0), 1e-12)
        if varies.any():
            spreads.append(float(np.max(np.abs(std - std0)[varies] / std0[varies])))
    return max(means), max(spreads)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", help="IN:OUT texels a side, comma-separated")
    parser.add_argument("--frames", type=int)
    parser.add_argument("--baseline", default=BASELINE)
    parser.add_argument("--baseline-max", type=int, default=1024)
    parser.add_argument("--publish", action="store_true",
                        help="also publish each synthesized model from each checkout")
    parser.add_argument("--out", type=Path, default=Path("build/bench-synthesize"))
    parser.add_argument("--smoke", action="store_true",
                        help="one 32:96 case over 6 frames (module docstring)")
    args = parser.parse_args(argv)
    args.publish = args.publish or args.smoke
    for name, full, smoke in (("cases", "128:1024,400:4096", "32:96"), ("frames", 20, 6)):
        if getattr(args, name) is None:
            setattr(args, name, smoke if args.smoke else full)
    cases = [tuple(int(v) for v in case.split(":")) for case in args.cases.split(",")]
    args.out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="bench-synthesize-"))
    baseline = work / "baseline"
    subprocess.run(["git", "worktree", "add", "--detach", str(baseline), args.baseline],
                   cwd=ROOT, check=True, capture_output=True)
    if args.publish:  # the baseline's Eq. 6 kernels are C, built with its package
        subprocess.run([sys.executable, "-c", "from setuptools import setup; setup()",
                        "build_ext", "--inplace"], cwd=baseline, check=True,
                       capture_output=True)
    rows, lines = [], [f"staf edit synthesize: today against {args.baseline}, fitted "
                       f"rusting samples over {args.frames} frames, new processes"]
    print(lines[0], flush=True)
    try:
        for size_in, size_out in cases:
            tsv, model = work / f"tsv{size_in}", work / f"model{size_in}"
            if not model.exists():
                run_staf(ROOT, "synth", "--process", "rusting", "--size", str(size_in),
                         "--frames", str(args.frames), "--out", str(tsv))
                run_staf(ROOT, "fit", "staf", str(tsv), "--out", str(model))
            reference = _statistics(model)
            row = {"input": size_in, "output": size_out, "frames": args.frames}
            codes = [("today", ROOT)]
            if size_out <= args.baseline_max:
                codes.append(("baseline", baseline))
            for name, code in codes:
                out = work / f"synth-{name}"
                shutil.rmtree(out, ignore_errors=True)
                seconds, peak = run_staf(code, "edit", "synthesize", str(model),
                                         "--size", f"{size_out}x{size_out}", "--seed", "1",
                                         "--out", str(out))
                report = json.loads((out / "edit_report.json").read_text())
                row[name] = {"seconds": seconds, "peak_rss_mib": peak,
                             "seam_jump_ratio": report["seam_jump_ratio"],
                             "mean_off": None, "spread_off": None}
                row[name]["mean_off"], row[name]["spread_off"] = _relative(
                    _statistics(out), reference)
                if args.publish:
                    root = work / f"assets-{name}"
                    shutil.rmtree(root, ignore_errors=True)
                    seconds, peak = run_staf(code, "publish", str(out), "--name",
                                             "synth", "--root", str(root))
                    version = root / "synth" / "v001"
                    row[name]["publish"] = {
                        "seconds": seconds, "peak_rss_mib": peak,
                        "bytes": sum(f.stat().st_size for f in version.rglob("*")
                                     if f.is_file())}
            line = (f"{size_in}^2 -> {size_out}^2: today {row['today']['seconds']:.1f} s, "
                    f"{row['today']['peak_rss_mib']:.0f} MiB peak, seams "
                    f"{row['today']['seam_jump_ratio']:.2f}, means within "
                    f"{row['today']['mean_off']:.1%} and spreads within "
                    f"{row['today']['spread_off']:.1%} of the input's")
            if args.publish:
                for name, _ in codes:
                    published = row[name]["publish"]
                    line += (f"; publish ({name}) {published['seconds']:.1f} s, "
                             f"{published['peak_rss_mib']:.0f} MiB peak, "
                             f"{published['bytes'] / 2**20:.1f} MiB asset")
            if "baseline" in row:
                row["speedup"] = row["baseline"]["seconds"] / row["today"]["seconds"]
                line += (f"; baseline {row['baseline']['seconds']:.1f} s, "
                         f"{row['baseline']['peak_rss_mib']:.0f} MiB, seams "
                         f"{row['baseline']['seam_jump_ratio']:.2f}, means within "
                         f"{row['baseline']['mean_off']:.1%}, spreads within "
                         f"{row['baseline']['spread_off']:.1%}: {row['speedup']:.1f}x")
            else:
                line += f" (baseline not run above {args.baseline_max}^2)"
            print(line, flush=True)
            lines.append(line)
            rows.append(row)
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(baseline)], cwd=ROOT,
                       capture_output=True)
        shutil.rmtree(work, ignore_errors=True)
    (args.out / "bench_synthesize.json").write_text(json.dumps(
        {"baseline": args.baseline, "smoke": args.smoke, "rows": rows}, indent=2))
    (args.out / "bench_synthesize.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
