"""``staf demo --gallery``: each editing application rendered, like the paper's Fig. 10-14.

From a model (the demo's fitted one), every edit of :mod:`pipeline.edit` is
made, published as its own asset and rendered in the lookdev scene at a few
global times (frames, contact sheet and animation per application, in
``OUT/gallery/<application>/``); a two-process sample is fitted with one and
with two curve sets and both are rendered the same way. ``gallery.png`` puts
one row per application side by side, times left to right.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .core.folders import write_text_atomic
from .core.staf import StafModel


def _footprints(shape) -> np.ndarray:
    """A trail of elliptical footprints across the sample (Fig. 12's wet feet)."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w] / np.array([h, w])[:, None, None]
    mask = np.zeros(shape, bool)
    for k in range(4):
        cx, cy = 0.18 + 0.21 * k, 0.35 + 0.3 * (k % 2)
        mask |= ((xx - cx) / 0.07) ** 2 + ((yy - cy) / 0.12) ** 2 < 1
    return mask


def _photograph(shape) -> np.ndarray:
    """A stand-in for a new photograph (no image ships with the project): brick courses,
    linear RGB, at twice the model's size (transfer resizes it)."""
    h, w = 2 * shape[0], 2 * shape[1]
    yy, xx = np.mgrid[0:h, 0:w]
    course = (yy // max(h // 6, 1)) % 2
    mortar = ((yy % max(h // 6, 1)) < 2) | (((xx + course * (w // 8)) % max(w // 4, 1)) < 2)
    brick = np.array([0.45, 0.18, 0.12])
    grey = np.array([0.6, 0.6, 0.58])
    rng = np.random.default_rng(0)
    image = np.where(mortar[..., None], grey, brick) * rng.uniform(0.85, 1.15, (h, w, 1))
    return image


def _two_process_models(seed: int):
    from .core.synthetic import render_tsv, two_process_truth
    from .fit import fit_staf
    from .fit.multi import fit_staf_curves

    truth = two_process_truth((40, 40), outer="rusting", inner="drying", seed=seed + 2)
    sample = render_tsv(truth, np.linspace(0, 1, 20), noise=0.01, seed=seed + 3)
    one, _ = fit_staf(sample.tsv)
    two, report = fit_staf_curves(sample.tsv, 2)

    def error(model):
        pred = model.evaluate_frames(sample.tsv.time.times)
        e = np.sqrt(((pred - sample.clean) ** 2).reshape(-1, 5).mean(0)) / sample.noise_sigma
        return float(np.sqrt(np.mean(e**2)))

    return one, two, {"rms_error_over_noise": {"1 curve": error(one), "2 curves": error(two)},
                      "pixels_per_set": report["tried"]["2"]["pixels_per_set"]}


def run_gallery(model_dir: Path, out: Path, *, times=(0.0, 0.25, 0.5, 0.75, 1.0),
                resolution=(240, 150), spp: int = 16, seed: int = 0) -> dict:
    """Make, publish and render every application; returns the summary (also gallery.json)."""
    from .edit import edits
    from .edit.quilting import synthesize
    from .publish.asset import publish
    from .render.shot import render

    out = Path(out)
    model = StafModel.read(model_dir)
    applications: dict[str, tuple[StafModel, dict]] = {"original": (model, {})}
    applications["normalize"] = (edits.normalize(model), {})
    wide, report = edits.extrapolate(model, -0.5, 1.5)
    applications["extrapolate"] = (wide, {"t0": -0.5, "t1": 1.5, "clamped": {
        k: v for k, v in report["parameters"].items()}})
    field = edits.rates_from_mask(_footprints(model.shape), scale=2.0)
    applications["control_footprints"] = (edits.control_rates(model, field, min_rate=0.3,
                                                              max_rate=2.5), {})
    heat = edits.rates_from_heat_source(model.shape, 0.3, 0.6, 0.2)
    applications["control_heat_source"] = (edits.control_rates(model, heat, min_rate=0.2,
                                                               max_rate=3.0), {})
    transferred, report = edits.transfer(model, _photograph(model.shape))
    applications["transfer"] = (transferred, report)
    big, report = synthesize(model, (2 * model.shape[0], 3 * model.shape[1]), seed=seed)
    applications["synthesize"] = (big, report)
    one, two, report = _two_process_models(seed)
    applications["two_processes_1_curve"] = (one, {})
    applications["two_processes_2_curves"] = (two, report)

    summary: dict = {"times": list(times), "resolution": list(resolution), "spp": spp,
                     "applications": {}}
    rows = []
    for name, (edited, notes) in applications.items():
        t0 = time.perf_counter()
        folder = out / "models" / name
        edited.write(folder, overwrite=True)
        layer = publish(folder, name, out / "assets")
        frames = render(layer, out / name, times, spp=spp, resolution=resolution,
                        overwrite=True)
        rows.append([out / name / f["png"] for f in frames["frames"]])
        summary["applications"][name] = {**notes, "asset": str(layer),
                                         "frames": str(out / name),
                                         "seconds": round(time.perf_counter() - t0, 2)}
    _sheet(rows, list(applications), times, out / "gallery.png")
    summary["sheet"] = str(out / "gallery.png")
    write_text_atomic(out / "gallery.json", json.dumps(summary, indent=1, default=str) + "\n")
    return summary


def _sheet(rows, names, times, path: Path) -> None:
    from PIL import Image, ImageDraw

    first = Image.open(rows[0][0])
    w, h = first.size
    label_w, head = 150, 16
    sheet = Image.new("RGB", (label_w + w * len(times), head + h * len(rows)), (24, 24, 24))
    draw = ImageDraw.Draw(sheet)
    for j, t in enumerate(times):
        draw.text((label_w + j * w + 4, 2), f"t = {t:g}", fill=(220, 220, 220))
    for i, (files, name) in enumerate(zip(rows, names, strict=True)):
        draw.text((4, head + i * h + h // 2 - 6), name.replace("_", " "), fill=(220, 220, 220))
        for j, file in enumerate(files):
            with Image.open(file) as image:
                sheet.paste(image.convert("RGB"), (label_w + j * w, head + i * h))
    sheet.save(path)
