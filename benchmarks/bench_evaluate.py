"""Benchmark: a STAF model evaluated over every texel, the compiled kernel against NumPy.

Usage::

    .venv/bin/python benchmarks/bench_evaluate.py [--size 4096] [--repeat 3]
        [--out build/bench-evaluate] [--smoke]

A synthetic rusting model of ``--size`` squared texels (``make_truth``) in its texture
gauge is evaluated at global times -0.25, 0.5 and 1.25 by
:meth:`pipeline.core.staf.StafModel.evaluate` (one curve set: the ``staf_evaluate``
kernel on every core) and by the NumPy formula it replaced, the baseline, written out
here as it was: the effective times of every parameter in float32, then per parameter
``A phi(t') + D`` through :class:`~pipeline.core.phi.PhiCurve`. The best of
``--repeat`` runs of each, the ratio, and whether the two are bit for bit the same
(they must be: the kernel does the same operations). What it speeds up: the preview
maps publish bakes (seven evaluations), ``staf eval``, the fitted MIP levels' fine
evaluations (:mod:`pipeline.core.downsample`).

Writes ``bench_evaluate.json`` and ``bench_evaluate.md`` (the lines printed) to
``--out``. ``--smoke``: 160^2 (above ``KERNEL_TEXELS``, so the kernel runs), one repeat.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TIMES = (-0.25, 0.5, 1.25)


def numpy_evaluate(model, t: float) -> np.ndarray:
    """The baseline: ``StafModel.evaluate(t, clamp=False)`` before the kernel."""
    from pipeline.core.params import N_PARAMETERS

    tp = model.effective_time(t)
    out = np.empty_like(model.A)
    for k in range(N_PARAMETERS):
        out[..., k] = model.A[..., k] * model.phi_values(k, tp[..., k]) + model.D[..., k]
    return out


def _best(fn, repeat: int) -> tuple[float, np.ndarray]:
    best, value = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        value = fn()
        best = min(best, time.perf_counter() - t0)
    return best, value


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=4096)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "build" / "bench-evaluate")
    parser.add_argument("--smoke", action="store_true")
    args = parser.parse_args(argv)
    if args.smoke:
        args.size, args.repeat = 160, 1  # above KERNEL_TEXELS: the kernel runs
    from pipeline.core.synthetic import make_truth

    model = make_truth("rusting", (args.size, args.size), seed=1).texture_gauge()
    lines, rows = [], []
    lines.append(f"StafModel.evaluate of a {args.size}x{args.size} rusting model, best of "
                 f"{args.repeat}: the kernel against NumPy (the baseline)")
    for t in TIMES:
        kernel, ours = _best(lambda t=t: model.evaluate(t, clamp=False), args.repeat)
        numpy, theirs = _best(lambda t=t: numpy_evaluate(model, t), args.repeat)
        same = bool(np.array_equal(ours, theirs))
        rows.append({"time": t, "kernel_s": kernel, "numpy_s": numpy,
                     "ratio": numpy / kernel, "identical": same})
        lines.append(f"  t {t:+.2f}: kernel {kernel:.3f} s, numpy {numpy:.3f} s "
                     f"({numpy / kernel:.1f}x), bit for bit the same: {same}")
    for line in lines:
        print(line)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_evaluate.json").write_text(json.dumps(
        {"size": args.size, "repeat": args.repeat, "rows": rows}, indent=2) + "\n")
    (args.out / "bench_evaluate.md").write_text("\n".join(lines) + "\n")
    return 0 if all(r["identical"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
