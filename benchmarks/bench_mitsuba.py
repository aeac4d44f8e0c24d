"""Benchmark: the Mitsuba reference renderer with the exact time-varying BSDF.

Usage::

    .venv/bin/python benchmarks/bench_mitsuba.py [--size 256] [--frames 30] [--out DIR]
                                                 [--smoke]

One run, a synthetic rusting model (64x64 texels) on a plane seen in
perspective, lit by a directional light and a constant environment (so that
BSDF sampling matters and there is Monte Carlo noise):

1. a time-lapse of ``--frames`` frames at ``--size`` square, 64 spp, the time
   changed with ``set_time`` between frames: seconds per frame, and the JIT
   kernels compiled after the first frame (must be 0: time is ``dr.opaque``);
2. error against run time: RMSE against a 1024 spp reference at 4, 16, 64
   and 256 spp with the time of each, printed as a table and plotted
   (``--out``/mitsuba_rmse.png). RMSE should fall as 1/sqrt(spp);
3. the same time-lapse the way a user gets it, ``staf render`` of a published
   asset in the lookdev scene (sphere, teapot, ground, key and dome light; the
   USD stage translated once), with EXR + PNG written per frame: seconds per
   frame and kernels compiled after the first frame.

Writes to ``--out`` (default ``build/bench-mitsuba``): ``mitsuba.json`` (frame times,
kernels compiled, the RMSE rows, the lookdev time-lapse), ``mitsuba.md`` (the RMSE
table) and ``mitsuba_rmse.png``. Exits 1 if a kernel was compiled after a first frame.

``--smoke``: ``--size 32 --frames 3``, everything else as above (about 12 s).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def build(size: int):
    from pipeline.core.synthetic import make_truth
    from pipeline.render.mitsuba_bsdf import _mi, model_key, register

    mi = _mi()
    register()
    model = make_truth("rusting", (64, 64), seed=3)
    T = mi.ScalarTransform4f
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "path", "max_depth": 3},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, -2.2, 1.6], target=[0, 0, 0],
                                           up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": size, "height": size},
                   "sampler": {"type": "independent", "sample_count": 64}},
        "plane": {"type": "rectangle", "bsdf": {"type": "staf", "model": model_key(model)}},
        "sun": {"type": "directional", "direction": [0.4, 0.3, -1.0],
                "irradiance": {"type": "rgb", "value": 2.0}},
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 0.3}},
    })
    return mi, scene, scene.shapes()[0].bsdf()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--out", type=Path, default=Path("build/bench-mitsuba"))
    parser.add_argument("--smoke", action="store_true",
                        help="32x32, 3 frames (seconds; the suite runs it)")
    args = parser.parse_args(argv)
    if args.smoke:
        args.size, args.frames = 32, 3
    import drjit as dr

    mi, scene, bsdf = build(args.size)
    print(f"Mitsuba {mi.__version__}, variant {mi.variant()}")
    times = []
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    compiled_after_first = 0
    for k, t in enumerate(np.linspace(0.0, 1.0, args.frames)):
        bsdf.set_time(float(t))
        t0 = time.perf_counter()
        np.array(mi.render(scene, spp=64, seed=k))
        times.append(time.perf_counter() - t0)
        misses = sum(1 for h in dr.kernel_history() if h.get("type") == dr.KernelType.JIT
                     and not h.get("cache_hit", True))
        if k > 0:
            compiled_after_first += misses
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    print(f"time-lapse: {args.frames} frames at {args.size}x{args.size}, 64 spp: first "
          f"{times[0]:.2f} s (compiles), then {np.median(times[1:]):.2f} s per frame "
          f"(median); kernels compiled after the first frame: {compiled_after_first}")

    bsdf.set_time(0.5)
    reference = np.array(mi.render(scene, spp=1024, seed=999))
    rows = []
    for spp in (4, 16, 64, 256):
        t0 = time.perf_counter()
        image = np.array(mi.render(scene, spp=spp, seed=spp))
        seconds = time.perf_counter() - t0
        rmse = float(np.sqrt(np.mean((image - reference) ** 2)))
        rows.append({"spp": spp, "seconds": seconds, "rmse": rmse})
    table = [f"{'spp':>6}{'time [s]':>10}{'RMSE vs 1024 spp':>18}"]
    table += [f"{r['spp']:>6}{r['seconds']:>10.2f}{r['rmse']:>18.5f}" for r in rows]
    print("\n".join(table))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "mitsuba.md").write_text("\n".join(table) + "\n")
    results = {"size": args.size, "frames": args.frames, "frame_seconds": times,
               "compiled_after_first": compiled_after_first, "rmse": rows}
    (args.out / "mitsuba.json").write_text(json.dumps(results, indent=1))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.loglog([r["seconds"] for r in rows], [r["rmse"] for r in rows], "o-")
    for r in rows:
        ax.annotate(f"{r['spp']} spp", (r["seconds"], r["rmse"]), fontsize=8)
    ax.set_xlabel("render time [s]")
    ax.set_ylabel("RMSE vs 1024 spp")
    ax.set_title("Mitsuba, exact STAF BSDF")
    fig.tight_layout()
    fig.savefig(args.out / "mitsuba_rmse.png", dpi=90)
    print(f"plot: {args.out / 'mitsuba_rmse.png'}")

    lookdev = lookdev_timelapse(args.size, args.frames, args.out)
    print(f"staf render (lookdev scene, USD -> Mitsuba, EXR + PNG): {args.frames} frames at "
          f"{args.size}x{args.size}, 64 spp: first {lookdev['first']:.2f} s, then "
          f"{lookdev['median']:.2f} s per frame (median); kernels compiled: "
          f"{lookdev['compiled_first']} in the first frame, "
          f"{lookdev['compiled_after_first']} after it")
    results["lookdev"] = lookdev
    (args.out / "mitsuba.json").write_text(json.dumps(results, indent=1))
    ok = compiled_after_first == 0 and lookdev["compiled_after_first"] == 0
    return 0 if ok else 1


def lookdev_timelapse(size: int, frames: int, out: Path) -> dict:
    import shutil

    import drjit as dr

    from pipeline.core.synthetic import make_truth
    from pipeline.publish.asset import publish
    from pipeline.render.shot import render

    work = out / "lookdev"
    shutil.rmtree(work, ignore_errors=True)
    make_truth("rusting", (64, 64), seed=3).write(work / "model")
    layer = publish(work / "model", "bench", work / "assets")
    misses = []

    def count(done, total):
        misses.append(sum(1 for h in dr.kernel_history() if h.get("type") == dr.KernelType.JIT
                          and not h.get("cache_hit", True)))

    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        report = render(layer, work / "frames", list(np.linspace(0.0, 1.0, frames)), spp=64,
                        resolution=(size, size), progress=count, overwrite=True)
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    seconds = [f["seconds"] for f in report["frames"]]
    return {"frame_seconds": seconds, "first": seconds[0],
            "median": float(np.median(seconds[1:])),
            "compiled_first": misses[0], "compiled_after_first": sum(misses[1:])}


if __name__ == "__main__":
    sys.exit(main())
