"""``staf demo``: the main job on its built-in synthetic sample.

Synthetic sample -> TSV-BRDF folder -> STAF fit -> model folder -> evaluation,
with a table of error against run time per stage (against simulator truth)
and a picture of the fitted maps and phi curves. Later stages (capture in
front, publish and render behind) extend it.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .core.folders import write_text_atomic
from .core.params import PARAMETER_NAMES
from .core.staf import StafModel
from .core.synthetic import synthesize
from .core.tsv import TsvBrdf
from .fit import FitOptions, fit_staf
from .fit.report import compare_to_truth, format_fit_table


def run_demo(out: Path, *, size: int = 200, frames: int = 30, process: str = "drying",
             seed: int = 0, overwrite: bool = False, progress=None) -> dict:
    """Run the demo into ``out``; returns a JSON-able summary (with a ``table``)."""
    out = Path(out)
    stages = []
    clock = time.perf_counter

    t0 = clock()
    sample = synthesize(process, (size, size), frames, noise=0.01, seed=seed)
    stages.append(("synthesize sample", clock() - t0, None))

    t0 = clock()
    sample.tsv.write(out / "tsv", overwrite=overwrite)
    tsv = TsvBrdf.read(out / "tsv")
    stages.append(("write + read TSV-BRDF", clock() - t0, None))

    t0 = clock()
    model, report = fit_staf(tsv, FitOptions(seed=seed), progress=progress)
    fit_s = clock() - t0
    errors = compare_to_truth(model, sample.truth, sample.clean, tsv.values, tsv.valid,
                              tsv.time.times)
    rel = np.mean([errors[p]["rms_observed"] / s
                   for p, s in zip(PARAMETER_NAMES, sample.noise_sigma, strict=True)])
    stages.append(("STAF fit (all 5 parameters)", fit_s, f"RMS/noise {rel:.3f}"))

    t0 = clock()
    report_text = json.dumps(report.to_json(), indent=2) + "\n"
    model.write(out / "model", overwrite=overwrite, extra_files={"fit_report.json": report_text})
    back = StafModel.read(out / "model")
    t_mid = float(tsv.time.times[frames // 2])
    mid = back.evaluate(t_mid)
    eval_err = float(np.sqrt(np.mean((mid - sample.clean[frames // 2]) ** 2 /
                                     sample.noise_sigma**2)))
    stages.append((f"write + read model, eval t={t_mid:.2f}", clock() - t0,
                   f"RMS/noise vs clean {eval_err:.3f}"))

    picture = out / "staf_fit.png"
    save_fit_picture(back, sample.truth, picture)

    lines = [f"staf demo: synthetic '{process}' sample, {size}x{size}, {frames} frames, "
             "1% noise", "", f"{'stage':<34}{'time [s]':>10}  error vs truth",
             "-" * 66]
    for name, seconds, err in stages:
        lines.append(f"{name:<34}{seconds:>10.2f}  {err or ''}")
    lines += ["", format_fit_table(report), "",
              f"{'parameter':<10}{'RMS vs data':>13}{'RMS vs clean':>14}{'noise':>10}"
              f"{'|R err|':>9}{'|O err|':>9}{'ident.':>8}"]
    for p, s in zip(PARAMETER_NAMES, sample.noise_sigma, strict=True):
        e = errors[p]
        lines.append(f"{p:<10}{e['rms_observed']:>13.4g}{e['rms_clean']:>14.4g}{s:>10.4g}"
                     f"{e['rate_error']:>9.3f}{e['offset_error']:>9.3f}"
                     f"{e['identifiable']:>8.1%}")
    table = "\n".join(lines)
    write_text_atomic(out / "demo_report.txt", table + "\n")
    return {"out": str(out), "picture": str(picture), "table": table,
            "stages": [{"stage": n, "seconds": s, "error": e} for n, s, e in stages],
            "errors": errors, "noise_sigma": dict(zip(PARAMETER_NAMES,
                                                      map(float, sample.noise_sigma),
                                                      strict=True)),
            "fit": report.to_json()}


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
