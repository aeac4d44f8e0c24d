"""Benchmark: the BRDF fit per texel and frame, and its peak memory, today against a baseline.

Usage::

    .venv/bin/python benchmarks/bench_brdf_scale.py [--texels 32,64,128] [--frames 2]
        [--repeats 2] [--baseline REV] [--today-only 400] [--knobs-texels 64] [--out DIR]
        [--paper 400] [--paper-baseline REV] [--no-knobs] [--smoke]

For each ``--texels`` size, a simulated capture (drying sample, the paper's
dome: 16 cameras x 80 LEDs above the sample x 2 exposures, 128x96 cameras,
``--frames`` frames; made once, kept in ``--out``) is fitted by
``fit_brdf`` in a new process, from this checkout and from a ``git
worktree`` of ``--baseline`` (default: the commit before issue 20's BRDF
work), alternating, ``--repeats`` times each (``--today-only`` sizes: this
checkout alone, once: the baseline holds a frame's observations whole, 34
GB at 400x400 texels, more than the machine has). Per run: the seconds of each
frame (resampling, normalization and estimation, as the report times them),
the set-up (calibration, geometry, the white standard) and the process's
peak resident memory. The first fitted frame is compared with the
simulator's truth (relative errors of Kd, Ks and sigma where determined),
and the two fits with each other.

``--paper`` sizes: the same, end to end, with the paper's 1300x1030 cameras (the
capture, ~25 minutes and ~20 GB for 2 frames at 400x400 texels, is made once and
kept), from this checkout and from ``--paper-baseline`` (the commit before they fitted
in 4 GiB), once each: every frame's seconds, the set-up, the peak memory, errors
against the truth, and whether the two fits are identical.

Then (unless ``--no-knobs``), on the ``--knobs-texels`` capture with today's code,
the estimator's knobs against the truth: the sigma grid (``sigma_steps``) and observation
subsampling (every k-th light of each camera), the estimator's time each (the
fastest of three). ``--texels "" --today-only ""`` runs the knobs alone and
keeps the sizes of the previous run's JSON.

Writes to ``--out`` (default ``build/bench-brdf-scale``): ``bench_brdf_scale.json`` (every
size's runs, the paper sizes, the knobs) and ``bench_brdf_scale.txt`` (what it prints),
beside the captures it keeps.

``--smoke``: the same steps on one 8x8-texel capture of one frame seen by 48x36 cameras
(one white-standard shot, no calibration units: the cameras stay nominal), fitted once
from this checkout and once from ``--baseline``, then the knobs on that capture, the
fastest of one; no paper sizes (about half a minute; default ``--out``
``build/bench-brdf-scale-smoke``, so a full run's JSON is not merged with it).
"""

from __future__ import annotations

import argparse
import contextlib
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_brdf import rel_errors

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "7872972"
#: The paper's cameras (Basler, 1300x1030), and the commit before they could be fitted
#: within 4 GiB (it holds a camera's images as float32 planes and the white standard's
#: pixel masks of every camera).
PAPER_RESOLUTION = (1300, 1030)
PAPER_BASELINE = "9395fd2"
#: ``--smoke``: the cameras' image size and the capture's options besides it.
SMOKE_RESOLUTION = (48, 36)
SMOKE_CAPTURE = {"white_shots": 1, "calibration": False}

_CHILD = """
import json, resource, sys, time
import numpy as np
from pipeline.fit.brdf_fit import BrdfOptions, fit_brdf
start = time.perf_counter()
tsv, report = fit_brdf(sys.argv[1], BrdfOptions())
wall = time.perf_counter() - start
np.savez(sys.argv[2], values=tsv.values, valid=tsv.valid)
frames = [f["seconds"] for f in report["frames"]]
print(json.dumps({"wall_s": wall, "frame_s": frames, "setup_s": wall - sum(frames),
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def _capture(folder: Path, texels: int, frames: int, resolution=(128, 96),
             **options) -> Path:
    """The calibrated simulated capture of ``texels``, made in ``folder`` unless there;
    ``options``: more of :func:`run_capture`'s keywords (``--smoke``'s)."""
    from pipeline.capture.calibration import calibrate_capture
    from pipeline.capture.run import run_capture

    capture = folder / (f"capture{texels}" if tuple(resolution) == (128, 96)
                        else f"capture{texels}-{resolution[0]}x{resolution[1]}")
    if not (capture / "calibration.json").is_file():
        start = time.perf_counter()
        run_capture(capture, frames=frames, interval_s=60.0, sim="drying", texels=texels,
                    resolution=tuple(resolution), progress=True, **options)
        calibrate_capture(capture)
        print(f"captured and calibrated {capture} in {time.perf_counter() - start:.0f} s",
              flush=True)
    return capture


def _fit(code: Path, capture: Path, out: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(code)}
    done = subprocess.run([sys.executable, "-c", _CHILD, str(capture), str(out)], cwd=code,
                          env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"fit from {code} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _truth(capture: Path) -> np.ndarray:
    """``(T, 5)`` the simulator's parameters at the first frame (its time is 0)."""
    from pipeline.core.staf import StafModel

    return StafModel.read(capture / "truth" / "model").evaluate(0.0).reshape(-1, 5)


def _errors(npz: Path, truth: np.ndarray) -> dict:
    """Errors of the first fitted frame against the truth."""
    with np.load(npz) as d:
        return rel_errors(d["values"][0].reshape(-1, 5), truth, d["valid"][0].reshape(-1, 5))


def _median(rows, key):
    return float(np.median([r[key] for r in rows]))


def _subsample(obs, rho, var, usable, geometry, stride):
    """The observations and geometry of every ``stride``-th light of each camera."""
    from pipeline.fit.brdf_fit import _Geometry

    n_leds = len(obs.leds)
    keep = np.flatnonzero(np.arange(len(geometry.pairs)) % n_leds % stride == 0)
    frontal_keep = np.isin(geometry.frontal, keep)
    position = {p: i for i, p in enumerate(keep)}
    sub = _Geometry([geometry.pairs[p] for p in keep], geometry.theta_h[:, keep],
                    geometry.inv4cc[:, keep], geometry.usable[:, keep],
                    np.array([position[p] for p in geometry.frontal[frontal_keep]]),
                    geometry.frontal_allowed[:, frontal_keep])
    return rho[:, keep], var[:, keep], usable[:, keep], sub


def knobs(capture: Path, truth: np.ndarray, repeats: int = 3) -> list[dict]:
    """Error against the estimator's time for the sigma grid and light subsampling."""
    from pipeline.fit.brdf_fit import BrdfOptions, CaptureObservations, estimate_frame

    rows = []
    with CaptureObservations(capture, BrdfOptions()) as obs:
        o = obs.frame(obs.frames[0])
        geometry = obs.geometry()
        estimate_frame(o.rho[:8], o.variance[:8], o.usable[:8],
                       dataclasses.replace(geometry, theta_h=geometry.theta_h[:8],
                                           inv4cc=geometry.inv4cc[:8],
                                           usable=geometry.usable[:8],
                                           frontal_allowed=geometry.frontal_allowed[:8]),
                       BrdfOptions(), o.noise_variance[:8])  # compiled before timing
        for steps, stride in ((9, 1), (17, 1), (33, 1), (65, 1), (33, 2), (33, 4), (17, 2)):
            options = BrdfOptions(sigma_steps=steps)
            rho, var, usable, g = _subsample(obs, o.rho, o.variance, o.usable, geometry,
                                             stride)
            _, nv, _, _ = _subsample(obs, o.rho, o.noise_variance, o.usable, geometry, stride)
            times = []
            for _ in range(repeats):  # the fastest of a few: the machine's noise is one-sided
                start = time.perf_counter()
                values, valid, _, _ = estimate_frame(rho, var, usable, g, options, nv)
                times.append(time.perf_counter() - start)
            seconds = min(times)
            err = rel_errors(values, truth, valid)
            rows.append({"sigma_steps": steps, "light_stride": stride, "pairs": len(g.pairs),
                         "estimate_s": seconds, "ms_per_texel": 1e3 * seconds / len(values),
                         "determined": float(valid[:, 3].mean()), "errors": err})
            print(f"  sigma_steps {steps:3d}, every {stride} light ({len(g.pairs)} pairs): "
                  f"{1e3 * seconds / len(values):.3f} ms/texel, determined "
                  f"{valid[:, 3].mean():.1%}, Kd p95 {err['Kd']['p95']:.2%}, Ks p95 "
                  f"{err['Ks']['p95']:.2%}, sigma p95 {err['sigma']['p95']:.2%}")
    return rows


class _Tee:
    """Writes to each of ``streams``: what is printed, also into the table file."""

    def __init__(self, *streams):
        self.streams = streams

    def write(self, text: str) -> int:
        for stream in self.streams:
            stream.write(text)
        return len(text)

    def flush(self) -> None:
        for stream in self.streams:
            stream.flush()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--texels", default="32,64,128",
                        help="texture sides, fitted by both (default 32,64,128)")
    parser.add_argument("--frames", type=int, default=2, help="frames per capture (default 2)")
    parser.add_argument("--repeats", type=int, default=2,
                        help="fits per size and checkout (default 2)")
    parser.add_argument("--baseline", default=BASELINE,
                        help=f"the baseline's git revision (default {BASELINE})")
    parser.add_argument("--today-only", default="",
                        help="texture sides fitted by this checkout alone, once")
    parser.add_argument("--knobs-texels", type=int, default=64,
                        help="texture side of the knobs' capture (default 64)")
    parser.add_argument("--paper", default="",
                        help="texture sides seen by the paper's 1300x1030 cameras")
    parser.add_argument("--paper-baseline", default=PAPER_BASELINE,
                        help=f"the paper sizes' baseline revision (default {PAPER_BASELINE})")
    parser.add_argument("--no-knobs", action="store_true", help="skip the knobs")
    parser.add_argument("--out", type=Path,
                        help="folder for the captures, bench_brdf_scale.json and .txt "
                             "(default build/bench-brdf-scale, -smoke with --smoke)")
    parser.add_argument("--smoke", action="store_true",
                        help="8x8 texels, 48x36 cameras, one fit each, no paper sizes")
    args = parser.parse_args(argv)
    resolution, options, knob_repeats = (128, 96), {}, 3
    if args.smoke:
        args.texels, args.today_only, args.paper, args.knobs_texels = "8", "", "", 8
        args.frames, args.repeats = 1, 1
        resolution, options, knob_repeats = SMOKE_RESOLUTION, SMOKE_CAPTURE, 1
    if args.out is None:
        args.out = Path("build/bench-brdf-scale" + ("-smoke" if args.smoke else ""))
    args.out = args.out.resolve()
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "bench_brdf_scale.txt", "w") as table, \
            contextlib.redirect_stdout(_Tee(sys.stdout, table)):
        return _run(args, resolution, options, knob_repeats)


def _run(args, resolution, options, knob_repeats) -> int:
    work = Path(tempfile.mkdtemp(prefix="bench-brdf-"))
    baseline = work / "baseline"
    subprocess.run(["git", "worktree", "add", "--detach", str(baseline), args.baseline],
                   cwd=ROOT, check=True, capture_output=True)
    rows = []
    try:
        alone = [int(s) for s in args.today_only.split(",") if s]
        for n in [int(s) for s in args.texels.split(",") if s] + alone:
            capture = _capture(args.out, n, args.frames, resolution, **options)
            truth = _truth(capture)
            codes = (("today", ROOT),) if n in alone else (("today", ROOT), ("baseline",
                                                                            baseline))
            runs = {name: [] for name, _ in codes}
            for rep in range(1 if n in alone else args.repeats):
                for name, code in codes:
                    runs[name].append(_fit(code, capture, work / f"{name}-{n}-{rep}.npz"))
            row = {"texels": n, "frames": args.frames}
            for name in runs:
                # The first frame of a process loads (or compiles) the kernels: the
                # steady state is the later frames.
                later = [r["frame_s"][-1] for r in runs[name]]
                row[name] = {"wall_s": _median(runs[name], "wall_s"),
                             "setup_s": _median(runs[name], "setup_s"),
                             "frame_s": float(np.median(later)),
                             "ms_per_texel_frame": 1e3 * float(np.median(later)) / n**2,
                             "peak_rss_mb": _median(runs[name], "peak_rss_mb"),
                             "errors": _errors(work / f"{name}-{n}-0.npz", truth)}
            if n in alone:
                t = row["today"]
                rows.append(row)
                print(f"{n}x{n} texels (today only): frame {t['frame_s']:.2f} s "
                      f"({t['ms_per_texel_frame']:.3f} ms/texel-frame), set-up "
                      f"{t['setup_s']:.2f} s, peak RSS {t['peak_rss_mb']:.0f} MB; Kd p95 "
                      f"{t['errors']['Kd']['p95']:.2%}")
                continue
            with np.load(work / f"today-{n}-0.npz") as a, \
                    np.load(work / f"baseline-{n}-0.npz") as b:
                both = a["valid"] & b["valid"]
                row["same_valid"] = bool(np.array_equal(a["valid"], b["valid"]))
                row["max_rel_difference"] = float(np.max(
                    np.abs(a["values"][both] - b["values"][both])
                    / np.maximum(np.abs(b["values"][both]), 1e-12)))
            t, b = row["today"], row["baseline"]
            row["speedup_frame"] = b["frame_s"] / t["frame_s"]
            rows.append(row)
            print(f"{n}x{n} texels: frame {t['frame_s']:.2f} s ({t['ms_per_texel_frame']:.3f} "
                  f"ms/texel-frame) vs {b['frame_s']:.2f} s ({b['ms_per_texel_frame']:.3f}): "
                  f"{row['speedup_frame']:.2f}x; set-up {t['setup_s']:.2f} vs "
                  f"{b['setup_s']:.2f} s; peak RSS {t['peak_rss_mb']:.0f} vs "
                  f"{b['peak_rss_mb']:.0f} MB; same masks {row['same_valid']}, largest "
                  f"difference {row['max_rel_difference']:.1e}; Kd p95 "
                  f"{t['errors']['Kd']['p95']:.2%} / {b['errors']['Kd']['p95']:.2%}")
        paper = [_paper_row(args, n, work) for n in (int(s) for s in args.paper.split(",") if s)]
        result = {"baseline": args.baseline, "machine_cpus": os.cpu_count(), "sizes": rows,
                  "paper": paper}
        previous = args.out / "bench_brdf_scale.json"
        if previous.is_file():  # parts not run this time: keep what was measured before
            before = json.loads(previous.read_text())
            result = {**before, **result, "sizes": rows or before.get("sizes", []),
                      "paper": paper or before.get("paper", [])}
        _write(args.out, result)
        if args.no_knobs:
            return 0
        capture = _capture(args.out, args.knobs_texels, args.frames, resolution, **options)
        print(f"knobs at {args.knobs_texels}x{args.knobs_texels} texels (today's code):")
        result["knobs"] = knobs(capture, _truth(capture), knob_repeats)
        _write(args.out, result)
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(baseline)], cwd=ROOT,
                       capture_output=True)
        shutil.rmtree(work, ignore_errors=True)
    return 0


def _paper_row(args, n: int, work: Path) -> dict:
    """An ``n`` x ``n``-texel frame seen by cameras at the paper's resolution, fitted by this
    checkout and by ``--paper-baseline`` (each once: minutes per run), end to end."""
    capture = _capture(args.out, n, args.frames, PAPER_RESOLUTION)
    truth = _truth(capture)
    code = {"today": ROOT}
    if args.paper_baseline:
        code["baseline"] = work / "paper-baseline"
        subprocess.run(["git", "worktree", "add", "--detach", str(code["baseline"]),
                        args.paper_baseline], cwd=ROOT, check=True, capture_output=True)
    row = {"texels": n, "resolution": list(PAPER_RESOLUTION), "frames": args.frames,
           "paper_baseline": args.paper_baseline}
    try:
        for name, path in code.items():
            npz = work / f"paper-{name}-{n}.npz"
            run = _fit(path, capture, npz)
            row[name] = {**run, "errors": _errors(npz, truth)}
            print(f"{n}x{n} texels, {PAPER_RESOLUTION[0]}x{PAPER_RESOLUTION[1]} cameras "
                  f"({name}): frames {', '.join(f'{s:.1f}' for s in run['frame_s'])} s, "
                  f"set-up {run['setup_s']:.1f} s, peak RSS {run['peak_rss_mb']:.0f} MB; "
                  f"Kd / Ks / sigma p95 {row[name]['errors']['Kd']['p95']:.2%} / "
                  f"{row[name]['errors']['Ks']['p95']:.2%} / "
                  f"{row[name]['errors']['sigma']['p95']:.2%}", flush=True)
        if "baseline" in row:
            with np.load(work / f"paper-today-{n}.npz") as a, \
                    np.load(work / f"paper-baseline-{n}.npz") as b:
                row["same_valid"] = bool(np.array_equal(a["valid"], b["valid"]))
                row["identical"] = bool(np.array_equal(a["values"], b["values"],
                                                       equal_nan=True))
            print(f"  same masks {row['same_valid']}, identical values {row['identical']}")
    finally:
        if "baseline" in code:
            subprocess.run(["git", "worktree", "remove", "--force", str(code["baseline"])],
                           cwd=ROOT, capture_output=True)
    return row


def _write(out: Path, result: dict) -> None:
    (out / "bench_brdf_scale.json").write_text(json.dumps(result, indent=1) + "\n")
    print(f"written {out / 'bench_brdf_scale.json'}")


if __name__ == "__main__":
    sys.exit(main())
