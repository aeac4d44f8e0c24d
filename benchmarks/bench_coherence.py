"""Benchmark: factor maps that filter (issue 16), before and after the coherence step.

Usage::

    .venv/bin/python benchmarks/bench_coherence.py [--out DIR] [--quick] [--capture DIR]

"Before" is ``FitOptions(coherence=0)``: every pixel solved alone, the fit of
the previous release bit for bit; "after" the default fit. Both run in this
process, on the same data, one after the other.

Samples:

- the four synthetic families x seeds 0, 1, 2 at 64x64 and 400x400, 30 frames,
  1% noise (``--quick``: 64x64 only; ``--frames 6,10,15,30``: at each frame count;
  ``--synthetic-only``: these alone);
- the demo's captured sample: the simulated dome capture of a drying sample
  (32x32 texels, 12 frames; ``--capture`` a capture folder already calibrated,
  else one is made), through ``staf fit brdf`` (whose sensor-model noise the
  STAF fit takes);
- a Columbia-format sample: a synthetic charring sample (100x100, 30 frames)
  written in the Columbia STAF database layout (``TSparamNew/`` EXRs with
  ``Sigma = 1 / sigma^2``, the info and clock-time files) and imported by
  ``staf import cave``'s reader.

Per sample and fit: the share of pixels of a Mitsuba render of the published
asset at 4 pixels per texel that fall outside their four texels' radiance
range (+-3%) at t = 0, 0.5, 1, 1.25, and its negative and black pixels
(:func:`pipeline.render.texel_check.check_filtering`); the reconstruction RMS
(overall and the largest per-parameter ratio after / before); the fit's wall
time; RMS/noise; the texels the renderers clamp. For the "after" fit, the
error of each published MIP level (fitted, what ``staf publish`` writes)
against box-filtered factors (what ``maketx`` would write), both relative to
each parameter's range (the worst parameter), at the same times. A small fit
of each kind runs first so that numba's compilation is not timed.

Fit time, separately: per family at 400x400x30 (``--quick``: 64x64), the fit
before and after alternated ``--repeats`` times (default 3) in this process after
a warm-up, medians and their ratio (``--timing-only`` runs just this part; the
rows above time one fit each, which a busy machine blurs).

Writes ``bench_coherence.json``, ``timing.json`` and ``table.txt`` /
``timing.txt`` to ``--out`` (default ``build/bench-coherence``).

``--smoke``: the four families at 16x16, seed 0, 10 frames, without the timing and the
captured and Columbia-format samples: the same fits, publish, Mitsuba check and MIP
errors (seconds each).
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np

TIMES = (0.0, 0.5, 1.0, 1.25)
FAMILIES = ("drying", "decay", "rusting", "charring")


def write_columbia(tsv, root: Path, prefix: str = "tvBTF90", name: str = "synthetic-char"):
    """Write a TSV-BRDF stack in the Columbia STAF database layout (``pipeline.core.cave``):
    hourly frames on a clock, ``Sigma = 1 / sigma^2`` (0 where sigma is not valid)."""
    from pipeline.core.exr import write_exr

    root.mkdir(parents=True)
    h, w = tsv.shape
    (root / f"{prefix}-info.txt").write_text(f"Texture Size: {h} x {w}\nSample {prefix}-{name}\n")
    # One frame an hour from 10:00, across midnight (the importer adds the 24 h back).
    (root / f"{prefix}-time.txt").write_text("".join(
        f"{f + 1}:{(10 + f) % 24:02d}:00:00\n" for f in range(tsv.n_frames)))
    (root / "TSparamNew").mkdir()
    for f in range(tsv.n_frames):
        v, ok = tsv.values[f], tsv.valid[f]
        base = root / "TSparamNew" / f"{prefix}-{f + 1:02d}-xx-TSparam"
        write_exr(f"{base}-Kd.exr", {c: np.where(ok[..., k], v[..., k], np.nan)
                                     for k, c in enumerate("RGB")})
        write_exr(f"{base}-Ks.exr", {"R": np.where(ok[..., 3], v[..., 3], np.nan)})
        with np.errstate(divide="ignore"):
            s = np.where(ok[..., 4] & (v[..., 4] > 0), 1.0 / v[..., 4].astype(np.float64) ** 2,
                         0.0)
        write_exr(f"{base}-Sigma.exr", {"R": s.astype(np.float32)})
    return root


def demo_capture_tsv(work: Path, capture: Path | None):
    """The demo's captured drying sample through ``staf fit brdf`` (capturing it first when
    no capture folder is given)."""
    from pipeline.capture.calibration import calibrate_capture
    from pipeline.capture.run import run_capture
    from pipeline.fit.brdf_fit import fit_brdf

    if capture is None:
        capture = work / "capture"
        if not (capture / "calibration.json").is_file():
            shutil.rmtree(capture, ignore_errors=True)
            run_capture(capture, frames=12, interval_s=1800.0, sim="drying", seed=0, texels=32,
                        resolution=(96, 72))
            calibrate_capture(capture)
    tsv, _ = fit_brdf(capture)
    return tsv


def measure(tsv, work: Path, label: str) -> dict:
    """Fit ``tsv`` before and after, publish both, check them in Mitsuba."""
    from pipeline.fit import FitOptions, fit_staf
    from pipeline.publish.asset import publish
    from pipeline.render.texel_check import check_filtering

    row = {"sample": label, "size": list(tsv.shape), "frames": tsv.n_frames}
    for which, options in (("before", FitOptions(coherence=0)), ("after", FitOptions())):
        t0 = time.perf_counter()
        model, report = fit_staf(tsv, options)
        seconds = time.perf_counter() - t0
        folder = work / f"{label}-{which}"
        model.write(folder / "model")
        layer = publish(folder / "model", "check", folder / "published")
        checks = check_filtering(layer, folder / "check", TIMES)
        row[which] = {
            "fit_s": round(seconds, 3), "rms": report.rms,
            "rms_parameters": {p.name: p.rms for p in report.parameters},
            "rms_over_noise": {p.name: round(p.rms_over_noise, 4) for p in report.parameters},
            "noise_source": sorted({p.noise_source for p in report.parameters}),
            "outside": [round(c["outside"], 5) for c in checks],
            "negative": sum(c["negative"] for c in checks),
            "black": sum(c["black"] for c in checks),
            "clamped": {p.name: p.values_clamped for p in report.parameters},
        }
        shutil.rmtree(folder / "check")  # the renders: large at 400x400 texels
        if which == "after":
            row["mips"] = _mip_errors(model, layer.parent / "report.json")
    b, a = row["before"], row["after"]
    row["rms_ratio"] = a["rms"] / b["rms"]
    row["rms_ratio_worst_parameter"] = max(
        a["rms_parameters"][k] / v for k, v in b["rms_parameters"].items() if v > 0)
    row["time_ratio"] = a["fit_s"] / b["fit_s"]
    return row


def _mip_errors(model, report_path: Path) -> list[dict]:
    """Per published level: its shape and the worst parameter's RMS error relative to
    the range, fitted (the publish report) and box-filtered (computed here)."""
    from pipeline.core.downsample import CHECK_TIMES, box_downsampled, downsample_error

    levels = json.loads(report_path.read_text())["mip_levels"]["levels"]
    rows = []
    for level in levels:
        box = downsample_error(model, box_downsampled(model, tuple(level["shape"])),
                               CHECK_TIMES)
        rows.append({"shape": level["shape"], "fitted_rms": level["rms"],
                     "fitted_max": level["max"],
                     "box_rms": max(e["rms"] for e in box.values()),
                     "box_max": max(e["max"] for e in box.values())})
    return rows


def _mip_table(rows) -> str:
    lines = ["", "MIP levels of the published 'after' maps: worst parameter's error relative "
             "to its range at t = 0, 0.5, 1, 1.25,", "fitted (published) / box-filtered "
             "factors, RMS and max, levels 1-4", f"{'sample':<22}{'size':>9}  " + "".join(
                 f"{'level ' + str(k) + ' rms':>18}{'max':>14}" for k in range(1, 5))]
    for r in rows:
        cells = "".join(f"{100 * m['fitted_rms']:7.2f}/{100 * m['box_rms']:<6.2f}%   "
                        f"{100 * m['fitted_max']:5.1f}/{100 * m['box_max']:<5.1f}%  "
                        for m in r["mips"][:4])
        lines.append(f"{r['sample']:<22}{'x'.join(map(str, r['size'])):>9}  {cells}")
    return "\n".join(lines)


def timing(sizes: tuple[int, ...], repeats: int) -> tuple[list[dict], str]:
    """Median fit seconds before / after per family and size, alternating runs on the same
    data (single runs swing by 20% on a shared 2-core machine)."""
    from pipeline.core.synthetic import synthesize
    from pipeline.fit import FitOptions, fit_staf

    rows = []
    for size in sizes:
        for family in FAMILIES:
            tsv = synthesize(family, (size, size), 30, noise=0.01, seed=0).tsv
            seconds = {"before": [], "after": []}
            for _ in range(repeats):
                for which, options in (("before", FitOptions(coherence=0)),
                                       ("after", FitOptions())):
                    t0 = time.perf_counter()
                    fit_staf(tsv, options)
                    seconds[which].append(time.perf_counter() - t0)
            b, a = (float(np.median(seconds[k])) for k in ("before", "after"))
            rows.append({"family": family, "size": size, "before_s": b, "after_s": a,
                         "ratio": a / b, "runs": seconds})
    lines = [f"fit time, 30 frames, median of {repeats} alternating runs",
             f"{'family':<10}{'size':>6}{'before s':>10}{'after s':>10}{'after/before':>14}"]
    lines += [f"{r['family']:<10}{r['size']:>6}{r['before_s']:>10.2f}{r['after_s']:>10.2f}"
              f"{r['ratio']:>14.2f}" for r in rows]
    lines.append(f"median ratio {np.median([r['ratio'] for r in rows]):.2f}, worst "
                 f"{max(r['ratio'] for r in rows):.2f}")
    return rows, "\n".join(lines)


def _warm_up() -> None:
    """Compile numba's kernels on a small fit of each kind before anything is timed."""
    from pipeline.core.synthetic import synthesize
    from pipeline.fit import FitOptions, fit_staf

    tsv = synthesize("rusting", (16, 16), 10, noise=0.01, seed=0).tsv
    fit_staf(tsv, FitOptions(coherence=0))
    fit_staf(tsv, FitOptions())


def _table(rows) -> str:
    head = (f"{'sample':<22}{'size':>9}{'F':>4}  {'outside before (t=0,.5,1,1.25)':<32}"
            f"{'outside after':<30}{'neg/black':>10}{'RMS a/b':>9}{'worst p':>8}"
            f"{'fit s b':>9}{'fit s a':>9}{'a/b':>6}")
    lines = [head, "-" * len(head)]
    for r in rows:
        b, a = r["before"], r["after"]

        def pct(xs):
            return " ".join(f"{100 * x:5.1f}" for x in xs)

        lines.append(
            f"{r['sample']:<22}{'x'.join(map(str, r['size'])):>9}{r['frames']:>4}  "
            f"{pct(b['outside']):<32}{pct(a['outside']):<30}"
            f"{str(a['negative']) + '/' + str(a['black']):>10}{r['rms_ratio']:>9.3f}"
            f"{r['rms_ratio_worst_parameter']:>8.3f}{b['fit_s']:>9.2f}{a['fit_s']:>9.2f}"
            f"{r['time_ratio']:>6.2f}")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("build/bench-coherence"))
    parser.add_argument("--quick", action="store_true", help="64x64 synthetic samples only")
    parser.add_argument("--capture", type=Path, help="a calibrated capture folder")
    parser.add_argument("--repeats", type=int, default=3, help="timing runs per fit")
    parser.add_argument("--no-timing", action="store_true", help="leave out the fit timing")
    parser.add_argument("--timing-only", action="store_true", help="only the fit timing")
    parser.add_argument("--frames", default="30",
                        help="frame counts of the synthetic samples, comma-separated "
                             "(e.g. 6,10,15,30)")
    parser.add_argument("--synthetic-only", action="store_true",
                        help="leave out the demo capture and the Columbia-format sample")
    parser.add_argument("--smoke", action="store_true",
                        help="the four families at 16x16, seed 0, 10 frames, no timing")
    args = parser.parse_args()
    if args.smoke:
        args.synthetic_only, args.no_timing, args.frames = True, True, "10"
    sizes = (16,) if args.smoke else (64,) if args.quick else (64, 400)
    seeds = (0,) if args.smoke else (0, 1, 2)
    frame_counts = [int(f) for f in args.frames.split(",")]
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    _warm_up()
    import os

    if not args.no_timing:
        print(f"load average before timing: {os.getloadavg()[0]:.2f}")
        timing_rows, timing_text = timing((64,) if args.quick else (64, 400), args.repeats)
        print(timing_text, flush=True)
        (out / "timing.txt").write_text(timing_text + "\n")
        (out / "timing.json").write_text(json.dumps(timing_rows, indent=1) + "\n")
    if args.timing_only:
        return 0

    from pipeline.core.cave import read_cave_sample
    from pipeline.core.synthetic import synthesize

    work = out / "work"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    rows = []

    def record(tsv, label):
        rows.append(measure(tsv, work, label))
        print(_table(rows[-1:]).splitlines()[-1], flush=True)

    print(_table([]), flush=True)
    if not args.synthetic_only:
        record(demo_capture_tsv(out, args.capture), "demo capture")
        charring = synthesize("charring", (100, 100), 30, noise=0.01, seed=7)
        cave = read_cave_sample(write_columbia(charring.tsv, work / "tvBTF90"))
        record(cave.tsv, "Columbia-format char")
    for size in sizes:
        for frames in frame_counts:
            for family in FAMILIES:
                for seed in seeds:
                    label = f"{family} s{seed} {size}" + (
                        f" F{frames}" if len(frame_counts) > 1 else "")
                    record(synthesize(family, (size, size), frames, noise=0.01,
                                      seed=seed).tsv, label)
    shutil.rmtree(work, ignore_errors=True)
    table = _table(rows)
    worst = max(max(r["after"]["outside"]) for r in rows)
    big_ratios = [r["time_ratio"] for r in rows if r["size"][0] == 400]
    summary = (f"\nafter: worst share outside {100 * worst:.2f}% (goal <= 1%), negative or "
               f"black pixels {sum(r['after']['negative'] + r['after']['black'] for r in rows)}"
               f"; RMS after/before worst {max(r['rms_ratio'] for r in rows):.3f} overall, "
               f"{max(r['rms_ratio_worst_parameter'] for r in rows):.3f} per parameter; "
               f"fit time after/before median {np.median([r['time_ratio'] for r in rows]):.2f},"
               f" at 400x400 {np.median(big_ratios or [np.nan]):.2f}")
    mip_ratio = [m["box_rms"] / max(m["fitted_rms"], 1e-12) for r in rows for m in r["mips"]]
    summary += (f"\nMIP levels: fitted better than box on {sum(x > 1 for x in mip_ratio)} of "
                f"{len(mip_ratio)} levels; box/fitted RMS median {np.median(mip_ratio):.2f}")
    print(summary)
    print(_mip_table(rows))
    (out / "table.txt").write_text(table + summary + "\n" + _mip_table(rows) + "\n")
    (out / "bench_coherence.json").write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
