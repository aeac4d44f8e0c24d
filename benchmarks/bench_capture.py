"""Benchmark: simulated capture throughput and peak memory vs. a straightforward simulator.

Usage::

    .venv/bin/python benchmarks/bench_capture.py [--resolution 128x96] [--frames 3]
        [--workers 2] [--json FILE] [--out DIR] [--smoke]

One run, the paper's dome (16 cameras, the 80 upper-hemisphere LEDs, 2 and
82 ms exposures merged to HDR), a drying sample, no wand/mirror-ball units
(their cost is a fixed one-off), one shot of the white standard:

1. the project's session, ``--frames`` frames, through the real driver, the
   pseudo-terminal and the simulated controller: images per second (raw
   exposures delivered by the cameras, saved as merged HDR EXR), wall time
   per frame, and the peak traced memory (:mod:`tracemalloc`; numpy's
   allocations are traced) of a 1-frame and of the ``--frames``-frame
   session: one frame is held at a time, so the two must be about equal
   (floor: the longer session's peak is within half a frame's images of the
   shorter one's);
2. the baseline: the same session with a straightforward simulator - every
   image rendered from scratch (no per-camera geometry cache, no reuse of
   the radiance between the two exposures of a pair), exact Poisson noise on
   every pixel, the cameras exposed one after another - and the project's
   capture code unchanged; its images per second and the ratio;
3. the project's session with ``--workers`` local Dask workers doing the HDR
   merges while the dome shoots (images per second against in-process, and
   that the EXR files are byte-identical).

The paper's hardware took 4,800 photographs in 22 s plus 90 s to save them
(43 images/s sustained); printed for scale only, it is not measured here.

Writes to ``--out`` (default ``build/bench-capture``): ``capture.json`` (every
session's figures, the ratio, the Dask run, the memory verdict; ``--json FILE``
writes the same record there too) and ``capture.md`` (the table printed). Exits 1
when the memory is not bounded.

``--smoke``: 16x12 cameras, 2 frames, 8 of the upper-hemisphere LEDs (every tenth),
1 Dask worker: the same sessions (the real driver, the pseudo-terminal and the
simulated controller; project, baseline, Dask) and the same ratio, in seconds.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
import tracemalloc
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from pipeline.capture.camera import FlatSample, SimulatedCamera
from pipeline.capture.clock import SimulatedClock
from pipeline.capture.controller import SerialController
from pipeline.capture.run import SIM_START
from pipeline.capture.session import CapturePlan, CaptureSession
from pipeline.capture.sim_dome import SimulatedDome
from pipeline.core.synthetic import make_truth


class StraightforwardCamera(SimulatedCamera):
    """The baseline camera: renders every image from scratch, exact Poisson noise."""

    def radiance(self, lights):
        if isinstance(self.scene, FlatSample):
            self.scene._geometry.clear()
        return self.scene.radiance(self, lights)

    def expose(self, trigger_id, lights, exposure_s=None, *, noise_key=None):
        if not self._open:
            return
        t = self.exposure_s if exposure_s is None else exposure_s
        rng = np.random.default_rng([self.seed, self.index, *noise_key])
        signal = np.clip(self.sensor.gain * t * self.radiance(lights), 0, None)
        counts = rng.poisson(signal) + rng.normal(0.0, self.read_noise, signal.shape)
        self._frame = np.clip(np.round(counts + self.sensor.black_level), 0, 4095).astype(
            np.uint16)
        self._trigger_id = trigger_id
        self._ready.set()


def _images(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.glob("*/**/*.exr"))}


def run_session(out: Path, frames: int, resolution, *, baseline: bool, trace: bool,
                client=None, led_step: int = 1):
    clock = SimulatedClock(SIM_START)
    truth = make_truth("drying", (64, 64))
    world = SimulatedDome(truth, clock, start=SIM_START, duration_s=3600.0 * (frames - 1 or 1),
                          width=resolution[0], height=resolution[1])
    if baseline:
        for cam in world.cameras:
            cam.__class__ = StraightforwardCamera
        world._pool.shutdown()
        world._pool = ThreadPoolExecutor(max_workers=1)
    leds = tuple(int(i) for i in world.design.upper_hemisphere_leds()[::led_step])
    plan = CapturePlan(frames=frames, interval_s=3600.0, leds=leds, cameras=tuple(range(16)),
                       white_shots=1, mirror_ball=None)
    if trace:
        tracemalloc.start()
    t0 = time.perf_counter()
    with world, world.controller() as sim, SerialController(sim.port) as ctl:
        manifest = CaptureSession(out, ctl, world.cameras, world, clock, plan, dome=world.design,
                                  nominal_cameras=world.nominal_cameras, client=client).run()
    wall = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1] if trace else None
    if trace:
        tracemalloc.stop()
    images = sum(u["images"] for u in manifest["units"])
    frame_images = 16 * len(leds) * 3 * resolution[0] * resolution[1] * 4
    return {"frames": frames, "leds": len(leds), "images": images, "wall_s": wall,
            "images_per_s": images / wall,
            "peak_traced_mb": None if peak is None else peak / 2**20,
            "frame_bytes_mb": frame_images / 2**20}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", default="128x96")
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2,
                        help="also time the session merging on N local Dask workers (0: not)")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--out", type=Path, default=Path("build/bench-capture"))
    parser.add_argument("--smoke", action="store_true",
                        help="16x12, 2 frames, 8 LEDs, 1 Dask worker")
    args = parser.parse_args(argv)
    step = 1
    if args.smoke:
        args.resolution, args.frames, args.workers = "16x12", 2, min(args.workers, 1)
        step = 10
    resolution = tuple(int(v) for v in args.resolution.split("x"))
    root = Path(tempfile.mkdtemp(prefix="bench-capture-"))
    try:
        one = run_session(root / "one", 1, resolution, baseline=False, trace=True, led_step=step)
        many = run_session(root / "many", args.frames, resolution, baseline=False, trace=True,
                           led_step=step)
        fast = run_session(root / "fast", 1, resolution, baseline=False, trace=False,
                           led_step=step)
        base = run_session(root / "base", 1, resolution, baseline=True, trace=False, led_step=step)
        dask = None
        if args.workers:
            from pipeline.core.cluster import dask_client

            with dask_client(workers=args.workers) as client:
                dask = run_session(root / "dask", 1, resolution, baseline=False, trace=False,
                                   client=client, led_step=step)
            dask["same_bytes"] = _images(root / "dask") == _images(root / "fast")
    finally:
        shutil.rmtree(root, ignore_errors=True)
    ratio = fast["images_per_s"] / base["images_per_s"]
    bounded = many["peak_traced_mb"] < one["peak_traced_mb"] + 0.5 * one["frame_bytes_mb"]
    lines = [f"simulated dome: 16 cameras x {fast['leds']} LEDs x 2 exposures, "
             f"{args.resolution} RGB",
             f"project   : {fast['images_per_s']:7.0f} images/s "
             f"({fast['images']} images in {fast['wall_s']:.1f} s: white standard + 1 frame)",
             f"baseline  : {base['images_per_s']:7.0f} images/s "
             f"({base['wall_s']:.1f} s)   ratio {ratio:.1f}x"]
    if dask is not None:
        lines.append(f"on {args.workers} Dask workers (HDR merges as tasks): "
                     f"{dask['images_per_s']:7.0f} images/s ({dask['wall_s']:.1f} s), "
                     f"{dask['images_per_s'] / fast['images_per_s']:.2f}x in-process; "
                     f"same bytes: {dask['same_bytes']}")
    lines += ["paper's hardware, for scale: 4800 images in 22 s + 90 s saving = 43 images/s",
              f"peak traced memory: {one['peak_traced_mb']:.1f} MB (1 frame), "
              f"{many['peak_traced_mb']:.1f} MB ({args.frames} frames); one frame of float32 "
              f"images is {one['frame_bytes_mb']:.1f} MB -> "
              f"{'bounded' if bounded else 'NOT bounded'}"]
    print("\n".join(lines))
    record = json.dumps({"resolution": args.resolution, "smoke": args.smoke,
                         "project": fast, "baseline": base, "ratio": ratio, "dask": dask,
                         "memory": {"one": one, "many": many, "bounded": bounded}}, indent=1)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "capture.json").write_text(record + "\n")
    (args.out / "capture.md").write_text("\n".join(lines) + "\n")
    if args.json:
        args.json.write_text(record)
    return 0 if bounded else 1


if __name__ == "__main__":
    sys.exit(main())
