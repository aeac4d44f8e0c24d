"""Benchmark: MaterialX GLSL frames read back through numpy, against the per-pixel loop (issue 20).

Usage::

    .venv/bin/python benchmarks/bench_glsl.py [--size N] [--frames N] [--out DIR] [--smoke]

A synthetic rusting sample (64x64, published) rendered in the built-in lookdev
scene (``staf render ASSET --renderer glsl``'s path: ``pipeline.render.shot.render``)
at ``--size`` square over ``--frames`` global times, three ways in the same run:

- **glsl**: today's readback (:func:`pipeline.render.glsl.image_pixels`, the
  captured image's buffer viewed by numpy) and texture upload through the same;
- **glsl, per-pixel baseline**: the readback as it was, one ``getTexelColor``
  call per pixel (``GlslRender.draw`` swapped for it);
- **mitsuba** at 64 spp, the reference renderer, for scale.

Prints seconds per frame (median after the first) and the ratios, and checks that
both GLSL paths give the same pixels (exit 1 when they do not). The GL context is the
renderer's own: an Xvfb display (Mesa llvmpipe) started by :mod:`pipeline.render.display`,
as the tests get it.

Writes to ``--out`` (default ``build/bench-glsl``): ``bench_glsl.json`` (the seconds,
the ratio, ``same_pixels``) and ``bench_glsl.md``, the line printed.

``--smoke``: 16 x 16 over 2 global times (``--size`` / ``--frames`` unless given), the
same three renders and the same check (about 20 s, most of it shader compilation).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _per_pixel_draw(self, material, width: int, height: int) -> np.ndarray:
    """The readback before issue 20: one binding call per pixel."""
    self._run(material, self.renderer.render)
    image = self.renderer.captureImage(None)
    return np.array([[list(image.getTexelColor(x, y))[:3] for x in range(width)]
                     for y in range(height)], np.float64)


def _frames(asset: Path, out: Path, renderer: str, times, size: int) -> tuple[float, list]:
    from pipeline.core.exr import read_exr_channels
    from pipeline.render.shot import render

    report = render(asset, out, list(times), renderer=renderer, spp=64, resolution=(size, size),
                    overwrite=True)
    seconds = [f["seconds"] for f in report["frames"]]
    images = [read_exr_channels(out / f["file"], tuple("RGB")) for f in report["frames"]]
    return float(np.median(seconds[1:])), images


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int)
    parser.add_argument("--frames", type=int)
    parser.add_argument("--out", type=Path, default=Path("build/bench-glsl"))
    parser.add_argument("--smoke", action="store_true",
                        help="16 x 16 over 2 times (module docstring)")
    args = parser.parse_args(argv)
    if args.size is None:
        args.size = 16 if args.smoke else 256
    if args.frames is None:
        args.frames = 2 if args.smoke else 5
    if args.frames < 2 or args.size < 1:
        parser.error(f"--frames must be at least 2 (the first is not timed) and --size at "
                     f"least 1; got {args.frames} and {args.size}")
    from pipeline.core.synthetic import make_truth
    from pipeline.publish.asset import publish
    from pipeline.render import glsl

    times = np.linspace(0.0, 1.0, args.frames)
    results = {"size": args.size, "frames": args.frames}
    with tempfile.TemporaryDirectory(prefix="bench-glsl-") as tmp:
        tmp = Path(tmp)
        make_truth("rusting", (64, 64), seed=20).write(tmp / "model")
        asset = publish(tmp / "model", "rust", tmp / "assets")
        start = time.perf_counter()
        results["glsl_s"], fast = _frames(asset, tmp / "glsl", "glsl", times, args.size)
        results["glsl_command_s"] = time.perf_counter() - start
        today = glsl.GlslRender.draw
        glsl.GlslRender.draw = _per_pixel_draw
        try:
            start = time.perf_counter()
            results["glsl_per_pixel_s"], slow = _frames(asset, tmp / "slow", "glsl", times,
                                                        args.size)
            results["glsl_per_pixel_command_s"] = time.perf_counter() - start
        finally:
            glsl.GlslRender.draw = today
        results["mitsuba_s"], _ = _frames(asset, tmp / "mitsuba", "mitsuba", times, args.size)
    results["same_pixels"] = bool(all(np.array_equal(a, b) for a, b in zip(fast, slow,
                                                                          strict=True)))
    results["speedup"] = results["glsl_per_pixel_s"] / results["glsl_s"]
    line = (f"{args.size}x{args.size} lookdev frame, median of {args.frames - 1}: GLSL "
          f"{results['glsl_s']:.3f} s (per-pixel readback {results['glsl_per_pixel_s']:.3f} s, "
          f"{results['speedup']:.1f}x), Mitsuba 64 spp {results['mitsuba_s']:.3f} s; "
            f"same pixels: {results['same_pixels']}")
    print(line)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_glsl.json").write_text(json.dumps(results, indent=1) + "\n")
    (args.out / "bench_glsl.md").write_text(line + "\n")
    return 0 if results["same_pixels"] else 1


if __name__ == "__main__":
    sys.exit(main())
