"""``staf demo``: the main job on its built-in synthetic sample.

Simulated capture -> calibration -> TSV-BRDF fit -> STAF fit -> model folder
-> evaluation -> published USD asset -> Mitsuba frames of it in the lookdev
scene (and Mitsuba against MaterialX GLSL on the lookdev sphere), with a
table of error against run time per stage (against the simulator's truth)
and a picture of the fitted maps and phi curves.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .core.errors import InputError
from .core.folders import write_text_atomic
from .core.params import PARAMETER_NAMES
from .core.staf import StafModel
from .core.tsv import TsvBrdf
from .fit import FitOptions, fit_staf
from .fit.report import format_fit_table


def run_demo(out: Path, *, frames: int = 12, texels: int = 32,
             resolution: tuple[int, int] = (96, 72), process: str = "drying", seed: int = 0,
             overwrite: bool = False, progress=None, capture_progress: bool = False) -> dict:
    """The main job end to end into ``out``; returns a JSON-able summary (with a ``table``).

    Simulated capture (16 cameras, the upper-hemisphere LEDs, 2 exposures,
    ``frames`` frames) -> ``staf calibrate`` -> ``staf fit brdf`` ->
    ``staf fit staf`` -> model folder -> evaluation, each stage timed and
    checked against the simulator's truth.
    """
    import shutil

    from .capture.calibration import calibrate_capture
    from .capture.run import run_capture
    from .core.geometry import GeometricCalibration
    from .fit.brdf_fit import fit_brdf, write_brdf

    out = Path(out)
    if out.exists():
        if not overwrite:
            raise InputError(f"{out}: exists (pass --overwrite)")
        shutil.rmtree(out)
    stages = []
    clock = time.perf_counter

    t0 = clock()
    manifest = run_capture(out / "capture", frames=frames, interval_s=1800.0, sim=process,
                           seed=seed, texels=texels, resolution=resolution,
                           progress=capture_progress)
    images = sum(u["images"] for u in manifest["units"])
    seconds = clock() - t0
    stages.append(("capture (simulated dome)", seconds,
                   f"{images} images, {images / seconds:.0f} images/s"))

    t0 = clock()
    calibration = calibrate_capture(out / "capture")
    seconds = clock() - t0
    truth_geometry = GeometricCalibration.read(out / "capture" / "truth" / "calibration.json")
    centre = max(np.linalg.norm(a.center - b.center)
                 for a, b in zip(calibration.cameras, truth_geometry.cameras, strict=True))
    located = np.flatnonzero(calibration.led_located)
    led_err = _angle_deg(calibration.leds[located], truth_geometry.leds[located]).max()
    stages.append(("calibrate (board, wand, mirror ball)", seconds,
                   f"RMS {calibration.report['cameras']['rms_reprojection_px']:.3f} px, "
                   f"centres {1e3 * centre:.2f} mm, LEDs {led_err:.2f} deg"))

    t0 = clock()
    tsv, brdf_report = fit_brdf(out / "capture")
    write_brdf(tsv, brdf_report, out / "tsv")
    seconds = clock() - t0
    truth = StafModel.read(out / "capture" / "truth" / "model")
    clean = truth.evaluate_frames(tsv.time.times)
    brdf_err = median_rel_error(tsv.values, clean, tsv.valid)
    stages.append(("fit brdf (TSV-BRDF per frame)", seconds,
                   "median |rel err| " + " ".join(f"{p} {e:.1%}" for p, e in
                                                  zip(("Kd", "Ks", "sigma"), brdf_err,
                                                      strict=True))))

    t0 = clock()
    tsv = TsvBrdf.read(out / "tsv")
    model, report = fit_staf(tsv, FitOptions(seed=seed), progress=progress)
    seconds = clock() - t0
    staf_err = median_rel_error(model.evaluate_frames(tsv.time.times), clean, tsv.valid)
    stages.append(("STAF fit (all 5 parameters)", seconds,
                   "median |rel err| vs truth " + " ".join(
                       f"{p} {e:.1%}" for p, e in zip(("Kd", "Ks", "sigma"), staf_err,
                                                      strict=True))))

    t0 = clock()
    report_text = json.dumps(report.to_json(), indent=2) + "\n"
    model.write(out / "model", extra_files={"fit_report.json": report_text})
    back = StafModel.read(out / "model")
    t_mid = float(tsv.time.times[len(tsv.time.times) // 2])
    mid_err = median_rel_error(back.evaluate(t_mid)[None], truth.evaluate(t_mid)[None],
                          np.ones((1, *back.A.shape), bool))
    stages.append((f"write + read model, eval t={t_mid:.2f}", clock() - t0,
                   f"median |rel err| Kd {mid_err[0]:.1%}"))

    from .core.shading.usd_material import read_asset
    from .publish.asset import publish

    t0 = clock()
    entry = publish(out / "model", f"demo_{process}", out / "assets")
    asset_diff = float(np.abs(read_asset(entry).evaluate(t_mid) - back.evaluate(t_mid)).max())
    encoding = json.loads((entry.parent / "report.json").read_text())["encoding"]
    stages.append(("publish USD asset, eval from it", clock() - t0,
                   f"{entry.parent.name}, max |asset - model| {asset_diff:.1e} (textures' "
                   f"encoding: at most {max(encoding['evaluation_error'].values()):.2%} "
                   "of a parameter's range)"))

    from .render.shot import render

    t0 = clock()
    times = [i / 8 for i in range(9)]
    lookdev = render(entry, out / "render", times, spp=32, resolution=(320, 200))
    seconds = clock() - t0
    per_frame = np.median([f["seconds"] for f in lookdev["frames"][1:]])
    stages.append(("render lookdev frames (Mitsuba)", seconds,
                   f"{len(times)} frames t=0..1 at 320x200, 32 spp, {per_frame:.2f} s/frame "
                   f"({lookdev['renderer']})"))
    crosscheck_row = _crosscheck(entry, out / "crosscheck", t_mid, stages, clock)

    picture = out / "staf_fit.png"
    save_fit_picture(back, truth, picture)
    total = sum(s for _, s, _ in stages)
    lines = [f"staf demo: simulated '{process}' sample, {frames} frames, 16 cameras x "
             f"{len(manifest['plan']['leds'])} LEDs at {resolution[0]}x{resolution[1]}, "
             f"{texels}x{texels} texels", "",
             f"{'stage':<34}{'time [s]':>10}  error vs simulator truth", "-" * 96]
    for name, sec, err in stages:
        lines.append(f"{name:<34}{sec:>10.2f}  {err or ''}")
    lines += [f"{'total':<34}{total:>10.2f}", "", format_fit_table(report)]
    table = "\n".join(lines)
    write_text_atomic(out / "demo_report.txt", table + "\n")
    return {"out": str(out), "picture": str(picture), "table": table, "asset": str(entry),
            "frames": str(out / "render"), "contact_sheet": str(out / "render" /
                                                                 "contact_sheet.png"),
            "crosscheck": crosscheck_row,
            "stages": [{"stage": n, "seconds": s, "error": e} for n, s, e in stages],
            "brdf_median_rel_error": dict(zip(("Kd", "Ks", "sigma"), brdf_err, strict=True)),
            "staf_median_rel_error": dict(zip(("Kd", "Ks", "sigma"), staf_err, strict=True)),
            "fit": report.to_json()}


def _crosscheck(entry, out, t, stages, clock):
    """Storm and GLSL against Mitsuba on the lookdev sphere (skipped, with the reason,
    without Xvfb)."""
    import shutil

    name = "Storm, GLSL vs Mitsuba (sphere)"
    if shutil.which("Xvfb") is None:
        stages.append((name, 0.0, "skipped: Xvfb not installed"))
        return None
    from .render.crosscheck import crosscheck

    t0 = clock()
    [row] = crosscheck(entry, out, [t], resolution=(128, 128), spp=32)["times"]
    stages.append((name, clock() - t0,
                   f"mean |rel diff| Storm {row['storm']['mean']:.1%} (p95 "
                   f"{row['storm']['p95']:.1%}), GLSL {row['glsl']['mean']:.1%} at t={t:.2f}; "
                   f"exact per pixel {row['exact']['mean']:.1%}"))
    return row


def _angle_deg(a, b):
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, -1), -1.0, 1.0)))


def median_rel_error(values, truth, valid):
    """Median relative error of Kd (3 channels pooled), Ks and sigma where valid."""
    out = []
    for ks in ((0, 1, 2), (3,), (4,)):
        m = valid[..., ks]
        v, t = values[..., ks][m], truth[..., ks][m]
        keep = np.abs(t) > 1e-6
        out.append(float(np.median(np.abs(v[keep] / t[keep] - 1))) if keep.any() else np.nan)
    return out


def save_fit_picture(model: StafModel, truth: StafModel | None, path: Path) -> Path:
    """PNG of the A, D, R, O maps and phi curves of every parameter.

    Row per parameter: A, D, R, O, confidence, and phi over J (the truth's
    phi dashed when given).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(PARAMETER_NAMES), 6, figsize=(15, 12), squeeze=False)
    for k, name in enumerate(PARAMETER_NAMES):
        for c, (label, arr) in enumerate((("A", model.A), ("D", model.D), ("R", model.R),
                                          ("O", model.O), ("confidence", model.confidence))):
            ax = axes[k, c]
            im = ax.imshow(arr[..., k], cmap="viridis", interpolation="nearest")
            ax.set_title(f"{name} {label}", fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
        ax = axes[k, 5]
        ax.plot(model.phi[k].grid(), model.phi[k].samples, label="fit")
        if truth is not None:
            ax.plot(truth.phi[k].grid(), truth.phi[k].samples, "--", label="truth")
        ax.set_title(f"{name} phi(t')", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=80)
    plt.close(fig)
    tmp.replace(path)
    return path


def demo_command(out: Path, *, frames: int = 12, texels: int = 32,
                 resolution: tuple[int, int] = (96, 72), process: str = "drying",
                 seed: int = 0, overwrite: bool = False, gallery: bool = False,
                 capture_progress: bool = False):
    """``staf demo``: yields the :class:`~pipeline.core.outcome.Outcome` of
    :func:`run_demo` (its stage table, picture and frames), then, with ``gallery``,
    runs every editing application (:func:`pipeline.gallery.run_gallery`) and yields
    that one's: the table is shown before the gallery's minutes start."""
    from .core.outcome import Outcome
    from .fit.commands import fit_progress

    summary = run_demo(Path(out), frames=frames, texels=texels, resolution=resolution,
                       process=process, seed=seed, overwrite=overwrite,
                       progress=fit_progress(), capture_progress=capture_progress)
    yield Outcome(summary, f"{summary['table']}\npicture: {summary['picture']}\n"
                           f"frames: {summary['frames']} (contact sheet "
                           f"{summary['contact_sheet']})")
    if gallery:
        from .gallery import run_gallery

        shown = run_gallery(Path(out) / "model", Path(out) / "gallery", seed=seed)
        yield Outcome(shown, "\n".join(
            [f"gallery {name:<24} {info['seconds']:>6.1f} s  {info['frames']}"
             for name, info in shown["applications"].items()]
            + [f"gallery: {shown['sheet']}"]))
