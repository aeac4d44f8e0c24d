"""Benchmark: the STAF fit of a large sample in-process and on local Dask clusters.

Usage::

    .venv/bin/python benchmarks/bench_scale.py [--size 2048] [--frames 30]
        [--tsv DIR] [--runs memory,folder,1,2] [--keep DIR] [--json FILE] [--out DIR]
        [--smoke]

One synthetic rusting sample (made here with ``staf synth`` unless ``--tsv``
names a TSV-BRDF folder), fitted by ``staf fit staf`` in separate processes:

- ``memory``: the whole stack read into memory (``--curves`` 1 is fitted from
  the folder, so this run is the library call ``fit_staf(TsvBrdf.read(...))``,
  the baseline: what the fit did before it worked in bands);
- ``folder``: the command line in-process, band by band from the folder;
- ``1``, ``2``: ``--workers 1`` / ``--workers 2`` local clusters (the
  scheduler and the nannies run in the client process, each worker in its
  own).

Each run's wall time and the peak resident memory of every process of its
tree (client, nanny, workers; sampled every 0.1 s through psutil) are
printed, with each run's time over the baseline's, and every model is
compared with the first one (maps and curves must be identical).

Writes to ``--out`` (default ``build/bench-scale``): ``bench_scale.json`` (per
run: wall time, peak memory per role, identical, time over the baseline) and
``bench_scale.md``, the lines it prints. ``--json FILE`` also writes the JSON
there.

``--smoke``: the same four runs (unless ``--runs``) on a 32 x 32 x 8 sample
(``--size`` / ``--frames`` unless given; about 20 s, most of it the two
clusters' start-up).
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
import psutil

MEMORY_RUN = """
import sys
from pipeline.core.tsv import TsvBrdf
from pipeline.fit import fit_staf
model, _ = fit_staf(TsvBrdf.read(sys.argv[1]))
model.write(sys.argv[2])
"""


def run_monitored(cmd: list[str]) -> dict:
    """Run ``cmd``; wall time and the peak RSS of each process in its tree."""
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    root = psutil.Process(proc.pid)
    peaks: dict[int, tuple[str, int]] = {}
    while proc.poll() is None:
        try:
            tree = [root, *root.children(recursive=True)]
        except psutil.NoSuchProcess:
            break
        for p in tree:
            try:
                rss = p.memory_info().rss
                role = _role(p, root)
            except psutil.Error:
                continue
            if rss > peaks.get(p.pid, ("", 0))[1]:
                peaks[p.pid] = (role, rss)
        time.sleep(0.1)
    out = proc.communicate()[0]
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{out[-3000:]}")
    by_role: dict[str, list[int]] = {}
    for role, rss in peaks.values():
        by_role.setdefault(role, []).append(rss)
    return {"wall_s": wall, "peak_gb": {r: [round(v / 1e9, 3) for v in sorted(vs, reverse=True)]
                                        for r, vs in by_role.items()},
            "max_process_gb": round(max(rss for _, rss in peaks.values()) / 1e9, 3)}


def _role(p: psutil.Process, root: psutil.Process) -> str:
    if p.pid == root.pid:
        return "client"
    line = " ".join(p.cmdline())
    if "resource_tracker" in line:
        return "other"
    # A local cluster's scheduler and nannies live in the client process; each worker
    # is a multiprocessing child.
    return "worker" if "spawn_main" in line or "multiprocessing" in line else "other"


def same_model(a, b) -> bool:
    keys = ("A", "D", "R", "O", "confidence", "valid", "identifiable")
    return all(np.array_equal(getattr(a, k), getattr(b, k)) for k in keys) and all(
        np.array_equal(p.samples, q.samples) and p.domain == q.domain
        for p, q in zip(a.phi, b.phi, strict=True))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int)
    ap.add_argument("--frames", type=int)
    ap.add_argument("--tsv", type=Path, help="a TSV-BRDF folder to fit (default: synthesized)")
    ap.add_argument("--runs", default="memory,folder,1,2")
    ap.add_argument("--keep", type=Path, help="keep the models in this folder")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--out", type=Path, default=Path("build/bench-scale"))
    ap.add_argument("--smoke", action="store_true",
                    help="a 32 x 32 x 8 sample, the same runs (module docstring)")
    args = ap.parse_args(argv)
    if args.size is None:
        args.size = 32 if args.smoke else 2048
    if args.frames is None:
        args.frames = 8 if args.smoke else 30
    lines: list[str] = []

    def say(line: str) -> None:
        lines.append(line)
        print(line, flush=True)

    from pipeline.core.staf import StafModel

    work = Path(tempfile.mkdtemp(prefix="bench-scale-"))
    out_dir = args.keep or work
    try:
        tsv = args.tsv
        if tsv is None:
            tsv = work / "tsv"
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "pipeline", "synth", "--process", "rusting",
                            "--size", str(args.size), "--frames", str(args.frames),
                            "--out", str(tsv)], check=True, stdout=subprocess.DEVNULL)
            say(f"synthesized {args.size}x{args.size}x{args.frames} in "
                f"{time.perf_counter() - t0:.1f} s")
        results, reference = {}, None
        for run in args.runs.split(","):
            model_dir = out_dir / f"model_{run}"
            shutil.rmtree(model_dir, ignore_errors=True)
            if run == "memory":
                cmd = [sys.executable, "-c", MEMORY_RUN, str(tsv), str(model_dir)]
            else:
                cmd = [sys.executable, "-m", "pipeline", "fit", "staf", str(tsv),
                       "--out", str(model_dir)]
                if run != "folder":
                    cmd += ["--workers", run]
            results[run] = run_monitored(cmd)
            model = StafModel.read(model_dir)
            if reference is None:
                reference = model
                results[run]["identical"] = True
            else:
                results[run]["identical"] = same_model(model, reference)
            del model
            r = results[run]
            say(f"{run:>7}: {r['wall_s']:7.1f} s  largest process {r['max_process_gb']:.2f} GB"
                f"  {r['peak_gb']}  identical to first: {r['identical']}")
        base = results.get("memory") or next(iter(results.values()))
        for run, r in results.items():
            r["time_over_baseline"] = r["wall_s"] / base["wall_s"]
            say(f"{run:>7}: {r['time_over_baseline']:.2f}x the baseline's time, "
                f"{r['max_process_gb'] / base['max_process_gb']:.2f}x its largest process")
        text = json.dumps(results, indent=2) + "\n"
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "bench_scale.json").write_text(text)
        (args.out / "bench_scale.md").write_text("\n".join(lines) + "\n")
        if args.json:
            args.json.write_text(text)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
