"""Benchmark: lean assets (issue 20, item 3): publish size and time against a baseline
revision, and asset size against evaluation error for the texture encodings.

Usage::

    .venv/bin/python benchmarks/bench_publish.py [--sizes 100,200,400] [--repeats 3]
        [--baseline REV] [--out DIR] [--smoke]

For each size, a synthetic rusting stack (``staf synth``, 30 frames) is fitted once
(``staf fit staf``) and the model published with ``python -m pipeline publish`` as a
new process from this checkout and from a ``git worktree`` of ``--baseline``, with the
same interpreter and packages, alternating, ``--repeats`` times each into a fresh
root: medians of the command's time, the version folder's bytes, and what a second
publish of the same model adds to the asset root (``du``: hard links count once).
At the largest size the encodings are compared on the same model: every factor
texture (with its fitted MIP levels) written as float32, half, and float32 with the
mantissa rounded to 11 bits, in the paper's gauge and the texture gauge, and as
publish chooses; each with its bytes and the model's largest evaluation error from
the stored values (fraction of each parameter's range over
:data:`pipeline.publish.encoding.TIMES`); and the chosen encoding under each
lossless EXR compression.

Writes ``bench_publish.json`` and ``bench_publish.md`` (the lines it prints) to ``--out``
(default ``build/bench-publish``; the fitted models are kept there and reused).

``--smoke``: ``--sizes 16 --repeats 1``, the same baseline worktree and commands (most
of its time is the baseline's first publish compiling its numba kernels, about 20 s).
"""

from __future__ import annotations

import argparse
import dataclasses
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
BASELINE = "1adc459"


def _run(code: Path, *args: str) -> float:
    env = {**os.environ, "PYTHONPATH": str(code)}
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "pipeline", *args], cwd=code, env=env,
                          capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(args[:2])} from {code} failed:\n{done.stderr[-2000:]}")
    return seconds


def _du(path: Path) -> int:
    """Bytes on disk under ``path``, each hard-linked file once (``du -sb``)."""
    return int(subprocess.run(["du", "-sb", str(path)], capture_output=True, text=True,
                              check=True).stdout.split()[0])


def _model(out: Path, size: int) -> Path:
    model = out / f"model-{size}"
    if not (model / "model.json").is_file():
        stack = out / f"stack-{size}"
        shutil.rmtree(stack, ignore_errors=True)
        _run(ROOT, "synth", "--process", "rusting", "--size", str(size), "--frames", "30",
             "--out", str(stack))
        _run(ROOT, "fit", "staf", str(stack), "--out", str(model), "--overwrite")
        shutil.rmtree(stack)
    return model


def _root_growth(code: Path, model: Path, scratch: Path) -> dict:
    """Time and bytes of one publish, and what a second publish of the same model adds
    to the asset folder on disk."""
    root = scratch / "assets"
    shutil.rmtree(root, ignore_errors=True)
    seconds = _run(code, "publish", str(model), "--name", "bench", "--root", str(root))
    one = _du(root / "bench")
    _run(code, "publish", str(model), "--name", "bench", "--root", str(root))
    return {"seconds": seconds, "bytes": _du(root / "bench" / "v001"),
            "second_publish_adds": _du(root / "bench") - one}


def _encodings_table(model_dir: Path, scratch: Path) -> list[dict]:
    from pipeline.core.downsample import mip_levels
    from pipeline.core.params import PARAMETER_GROUPS, PARAMETER_NAMES
    from pipeline.core.staf import StafModel
    from pipeline.publish.asset import _write_texture
    from pipeline.publish.encoding import TIMES, Encoding, choose_encodings, stored_factors

    paper = StafModel.read(model_dir)
    exact = paper.evaluate_frames(TIMES)
    span = np.ptp(exact, axis=(0, 1, 2))
    gauged = paper.texture_gauge()
    levels = {"paper": mip_levels(paper), "texture": mip_levels(gauged)}
    t0 = time.perf_counter()
    chosen, _, _ = choose_encodings(gauged, lossy=False)  # what stored_factors can hold
    choose_seconds = time.perf_counter() - t0

    def everywhere(encoding):
        return {g: dict.fromkeys("ADRO", encoding) for g in PARAMETER_GROUPS}

    variants = [("float32", "paper", everywhere(Encoding("float", 23))),
                ("float32, mantissa 11 bits", "paper", everywhere(Encoding("float", 11))),
                ("half", "paper", everywhere(Encoding("half", 10))),
                ("half", "texture", everywhere(Encoding("half", 10))),
                ("float32, mantissa 11 bits", "texture", everywhere(Encoding("float", 11))),
                ("chosen by publish (lossless)", "texture", chosen)]
    variants += [(f"chosen, {c}", "texture",
                  {g: {f: dataclasses.replace(e, compression=c) for f, e in d.items()}
                   for g, d in chosen.items()}) for c in ("zips", "piz", "rle", "none")]
    rows = []
    for name, gauge, encodings in variants:
        model = paper if gauge == "paper" else gauged
        folder = scratch / "textures"
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir(parents=True)
        t0 = time.perf_counter()
        for group, ks in PARAMETER_GROUPS.items():
            for f in "ADRO":
                _write_texture(folder / f"{group}_{f}.exr",
                               [getattr(model, f)[..., k] for k in ks],
                               [[getattr(m, f)[..., k] for k in ks] for m in levels[gauge]],
                               encodings[group][f])
        seconds = time.perf_counter() - t0
        back = dataclasses.replace(model, **stored_factors(model, encodings)) \
            .evaluate_frames(TIMES)
        error = np.abs(back - exact).max(axis=(0, 1, 2)) / span
        pixel_types = sorted({e.pixel_type for d in encodings.values() for e in d.values()})
        rows.append({"encoding": name, "gauge": gauge, "pixel_types": pixel_types,
                     "compression": encodings["Kd"]["A"].compression,
                     "bytes": sum(p.stat().st_size for p in folder.iterdir()),
                     "write_seconds": round(seconds, 3),
                     "max_error": dict(zip(PARAMETER_NAMES, np.round(error, 7).tolist(),
                                           strict=True))})
    rows.append({"choose_seconds": round(choose_seconds, 3)})
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="100,200,400")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--baseline", default=BASELINE)
    parser.add_argument("--out", type=Path, default=Path("build/bench-publish"))
    parser.add_argument("--smoke", action="store_true",
                        help="one 16x16 size, one repeat (the suite runs it)")
    args = parser.parse_args(argv)
    if args.smoke:
        args.sizes, args.repeats = "16", 1
    args.out = args.out.resolve()  # the commands run in their own checkout
    args.out.mkdir(parents=True, exist_ok=True)
    sizes = [int(s) for s in args.sizes.split(",")]
    scratch = Path(tempfile.mkdtemp(prefix="bench-publish-"))
    baseline = scratch / "baseline"
    subprocess.run(["git", "worktree", "add", "--detach", str(baseline), args.baseline],
                   cwd=ROOT, check=True, capture_output=True)
    results = {"baseline": args.baseline, "repeats": args.repeats, "sizes": {}}
    lines = []

    def say(line: str) -> None:
        lines.append(line)
        print(line, flush=True)

    try:
        for size in sizes:
            model = _model(args.out, size)
            runs = {"today": [], "baseline": []}
            for _ in range(args.repeats):
                for label, code in (("baseline", baseline), ("today", ROOT)):
                    runs[label].append(_root_growth(code, model, scratch))
            row = {label: {key: float(np.median([r[key] for r in rs])) for key in rs[0]}
                   for label, rs in runs.items()}
            row["ratio_seconds"] = row["baseline"]["seconds"] / row["today"]["seconds"]
            row["ratio_bytes"] = row["baseline"]["bytes"] / row["today"]["bytes"]
            results["sizes"][size] = row
            say(f"{size}x{size}: publish {row['today']['seconds']:.2f} s "
                f"(baseline {row['baseline']['seconds']:.2f} s, "
                f"{row['ratio_seconds']:.2f}x); version {row['today']['bytes'] / 1e6:.2f} MB "
                f"(baseline {row['baseline']['bytes'] / 1e6:.2f} MB, "
                f"{row['ratio_bytes']:.2f}x smaller); a second publish adds "
                f"{row['today']['second_publish_adds'] / 1e6:.3f} MB "
                f"(baseline {row['baseline']['second_publish_adds'] / 1e6:.2f} MB)")
        results["encodings"] = _encodings_table(_model(args.out, max(sizes)), scratch)
        for row in results["encodings"][:-1]:
            say(f"{row['encoding']:<28} {row['gauge']:<8} {row['compression']:<5} "
                f"{row['bytes'] / 1e6:6.2f} MB  write {row['write_seconds']:.2f} s  "
                f"max error {max(row['max_error'].values()) * 100:.4f}% of range")
        say(f"choosing the encodings: {results['encodings'][-1]['choose_seconds']} s")
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(baseline)], cwd=ROOT,
                       capture_output=True)
        shutil.rmtree(scratch, ignore_errors=True)
    (args.out / "bench_publish.json").write_text(json.dumps(results, indent=1) + "\n")
    (args.out / "bench_publish.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
