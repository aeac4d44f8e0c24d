"""Benchmark: texture bytes against the error they cause in the image (issue 39).

Usage::

    .venv/bin/python benchmarks/bench_encodings.py [--model DIR | --size 1024]
        [--budgets 0.125,0.25,0.5,1,2,4,8] [--out DIR] [--smoke]

The model: ``--model`` (a model folder), or a fitted synthetic rusting sample of 128^2
texels over 20 frames (``staf synth``, ``staf fit staf``) enlarged to ``--size``
squared by ``staf edit synthesize``. In its texture gauge (what publish stores),
:func:`pipeline.publish.encoding.choose_encodings` chooses every factor texture's
encoding for each display budget of ``--budgets`` (8-bit display steps at the 99.9th
percentile) and once lossless (``lossy=False``: the parameter budget alone, what
publish chose before issue 39, the baseline): the level-0 bytes of the twelve factor
textures (each estimated from its sampled tiles' file, as publish ranks them) and
the whole asset's display error as publish measured it (every texture as stored,
rendered against the exact model on the sample). Then the model is published twice,
with the default budget and ``--lossless`` (``staf publish`` as new processes): the
textures' bytes on disk, and the display error of the published files read back
(``read_asset``) on tiles the choice did not sample (another seed), the check that
the choice's sample speaks for the map.

Writes ``bench_encodings.json``, ``bench_encodings.md`` (the lines printed) and
``bench_encodings.png``: the asset's bytes against its display error per budget, the
default marked, the lossless baseline beside it; and every texture's candidates at
the default budget, the chosen ones marked.

``--smoke``: a 64^2 model, budgets 0.5 and 2: the same calls and checks in seconds.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _staf(*args: str) -> None:
    done = subprocess.run([sys.executable, "-m", "pipeline", *args], cwd=ROOT,
                          capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"staf {' '.join(args)} failed:\n{done.stderr[-2000:]}")


def _model(args, work: Path) -> Path:
    if args.model:
        return Path(args.model)
    size_in = min(128, args.size)
    tsv, fitted, model = work / "tsv", work / "fitted", work / f"model{args.size}"
    _staf("synth", "--process", "rusting", "--size", str(size_in), "--frames",
          str(args.frames), "--out", str(tsv))
    _staf("fit", "staf", str(tsv), "--out", str(fitted))
    if args.size == size_in:
        return fitted
    _staf("edit", "synthesize", str(fitted), "--size", f"{args.size}x{args.size}",
          "--seed", "1", "--out", str(model))
    return model


def _published_check(model_dir: Path, version: Path) -> dict:
    """Bytes of the version's factor textures on disk, and the display error of its
    files read back on tiles of another seed than the choice's."""
    from pipeline.core.params import N_PARAMETERS
    from pipeline.core.shading.usd_material import read_asset
    from pipeline.core.staf import StafModel
    from pipeline.publish import display_error as de
    from pipeline.publish.encoding import DISPLAY_TIMES, _Sample

    exact_model = StafModel.read(model_dir)
    stored_model = read_asset(version / f"{version.parent.name}.usda")
    sample = _Sample(exact_model.shape, seed=1)
    texels = sample.index[sample.display]

    def at(model):
        return np.stack([model.evaluate(float(t)).reshape(-1, N_PARAMETERS)[texels]
                         for t in DISPLAY_TIMES], 1)

    errors = de.display_error(at(exact_model), at(stored_model))
    factor_bytes = sum(p.stat().st_size for p in (version / "textures").glob("*_[ADRO].exr"))
    return {"texture_bytes": factor_bytes, **de.summary(errors),
            "texels_checked": int(texels.size)}


def _plot(rows, lossless, default_budget, trials, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.8))
    errors = [r["p99.9"] for r in rows]
    sizes = [r["bytes"] / 2**20 for r in rows]
    a.plot(errors, sizes, "o-", label="lossy allowed, per display budget")
    for r in rows:
        a.annotate(f"{r['budget']:g}", (r["p99.9"], r["bytes"] / 2**20),
                   textcoords="offset points", xytext=(4, 4), fontsize=8)
    chosen = next(r for r in rows if r["budget"] == default_budget)
    a.plot([chosen["p99.9"]], [chosen["bytes"] / 2**20], "r*", ms=16,
           label=f"default ({default_budget:g} steps)")
    a.plot([lossless["p99.9"]], [lossless["bytes"] / 2**20], "ks", ms=9,
           label="lossless (baseline)")
    a.set(xscale="log", xlabel="asset's display error (8-bit steps, 99.9th percentile)",
          ylabel="factor textures, level 0 (MiB)", title="bytes against image error")
    a.grid(True, which="both", alpha=0.3)
    # Labels on the decades only: a span of under two decades labels every minor tick,
    # and they overlap.
    a.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    a.legend(fontsize=8)
    for stem, candidates in trials.items():
        err = [max(c[2], 1e-3) for c in candidates]
        b.plot(err, [c[1] / 2**20 for c in candidates], ".-", lw=0.8, label=stem)
        for c, e in zip(candidates, err, strict=True):
            if c[3]:
                b.plot([e], [c[1] / 2**20], "r*", ms=9)
    b.set(xscale="log", xlabel="texture's display error alone (steps, first order)",
          ylabel="MiB", title=f"every texture's candidates (chosen: *, {default_budget:g})")
    b.grid(True, which="both", alpha=0.3)
    b.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", type=Path)
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--budgets", default="0.125,0.25,0.5,1,2,4,8")
    parser.add_argument("--out", type=Path, default=ROOT / "build" / "bench-encodings")
    parser.add_argument("--smoke", action="store_true")
    args = parser.parse_args(argv)
    if args.smoke:
        args.size, args.frames, args.budgets = 64, 6, "0.5,2"
    from pipeline.core.staf import StafModel
    from pipeline.publish.encoding import DISPLAY_BUDGET, choose_encodings

    budgets = sorted({float(b) for b in args.budgets.split(",")} | {DISPLAY_BUDGET})
    args.out.mkdir(parents=True, exist_ok=True)
    lines = []

    def say(line):
        print(line, flush=True)
        lines.append(line)

    work = Path(tempfile.mkdtemp(prefix="bench-encodings-"))
    try:
        model_dir = _model(args, work)
        model = StafModel.read(model_dir).texture_gauge()
        say(f"factor textures of a {model.shape[1]}x{model.shape[0]} model: level-0 bytes "
            "against the asset's display error (8-bit steps, p99.9 / max)")

        def measure(**options):
            t0 = time.perf_counter()
            encodings, _, display = choose_encodings(model, **options)
            seconds = time.perf_counter() - t0
            size = sum(t[1] for trials in display["trials"].values() for t in trials if t[3])
            return {"bytes": int(size), "p99.9": display["p99.9"], "max": display["max"],
                    "share": display["share"], "seconds": seconds,
                    "encodings": {f"{g}_{f}": e.name for g, d in encodings.items()
                                  for f, e in d.items()}}, display

        lossless, _ = measure(lossy=False)
        say(f"  lossless (baseline): {lossless['bytes'] / 2**20:.2f} MiB, "
            f"{lossless['p99.9']:.3f} / {lossless['max']:.2f} steps")
        rows, trials = [], {}
        for budget in budgets:
            row, display = measure(display_budget=budget)
            rows.append({"budget": budget, **row})
            if budget == DISPLAY_BUDGET:
                trials = display["trials"]
            say(f"  budget {budget:g}: {row['bytes'] / 2**20:.2f} MiB "
                f"({row['bytes'] / lossless['bytes']:.2f}x the lossless bytes), "
                f"{row['p99.9']:.3f} / {row['max']:.2f} steps, chosen in {row['seconds']:.1f} s")
        published = {}
        for name, flags in (("default", []), ("lossless", ["--lossless"])):
            root = work / f"assets-{name}"
            _staf("publish", str(model_dir), "--name", "enc", "--root", str(root), *flags)
            published[name] = _published_check(model_dir, root / "enc" / "v001")
            p = published[name]
            say(f"  published, {name}: factor textures {p['texture_bytes'] / 2**20:.2f} MiB "
                "with their MIP levels; read back, on other tiles: "
                f"{p['p99.9']:.3f} / {p['max']:.2f} steps")
        ratio = published["default"]["texture_bytes"] / published["lossless"]["texture_bytes"]
        say(f"  published bytes: default {ratio:.2f}x lossless")
        _plot(rows, lossless, DISPLAY_BUDGET, trials, args.out / "bench_encodings.png")
        (args.out / "bench_encodings.json").write_text(json.dumps(
            {"shape": list(model.shape), "lossless": lossless, "budgets": rows,
             "trials_at_default": trials, "published": published}, indent=2) + "\n")
        (args.out / "bench_encodings.md").write_text("\n".join(lines) + "\n")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
