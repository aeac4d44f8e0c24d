"""Readable summaries of a STAF fit, and its error against known ground truth."""

from __future__ import annotations

import numpy as np

from ..core.params import PARAMETER_NAMES
from ..core.staf import StafModel
from .staf_fit import FitReport


def format_fit_table(report: FitReport) -> str:
    """A plain-text table of the per-parameter fit results and phase timings."""
    head = (f"{'parameter':<10}{'RMS':>11}{'noise':>11}{'RMS/noise':>10}"
            f"{'changing':>10}{'ident.':>8}{'J':>18}")
    lines = [f"STAF fit of {report.frames} frames, {report.width}x{report.height} "
             f"in {report.wall_s:.2f} s", head, "-" * len(head)]
    n_pix = report.width * report.height
    for p in report.parameters:
        j = "flat" if p.flat else f"[{p.domain[0]:.2f}, {p.domain[1]:.2f}]"
        lines.append(
            f"{p.name:<10}{p.rms:>11.4g}{p.noise_sigma:>11.4g}{p.rms_over_noise:>10.3f}"
            f"{p.pixels_changing / n_pix:>10.1%}{p.pixels_identifiable / n_pix:>8.1%}{j:>18}")
    lines.append(f"overall RMS {report.rms:.4g}  (RMS/noise: per degree of freedom)")
    measured = [p for p in report.parameters if p.noise_source == "measurement"]
    if measured:
        lines.append("noise: the capture's sensor model (from the data's residuals: " +
                     ", ".join(f"{p.name} {p.noise_sigma_residuals:.4g}" for p in measured)
                     + ")")
    cohered = [p for p in report.parameters if p.pixels_cohered]
    if cohered:
        lines.append("coherence: re-solved from their neighbours " + ", ".join(
            f"{p.name} {p.pixels_cohered / n_pix:.1%}" for p in cohered))
    for p in report.parameters:
        clamped = {t: n for t, n in p.values_clamped.items() if n}
        if clamped:
            lines.append(f"{p.name} clamped to its physical range in " + ", ".join(
                f"{n} texels at t={t}" for t, n in clamped.items()))
    lines.append("phases: " + ", ".join(f"{k} {v:.2f} s"
                                        for k, v in report.phase_timings().items()))
    excluded = [(p.name, p.excluded_nonfinite + p.excluded_impossible, p.first_excluded)
                for p in report.parameters if p.excluded_nonfinite + p.excluded_impossible]
    for name, n, first in excluded:
        lines.append(f"excluded {n} observation(s) of {name} (first: {first})")
    return "\n".join(lines)


def compare_to_truth(model: StafModel, truth: StafModel, clean: np.ndarray,
                     observed: np.ndarray, valid: np.ndarray, times) -> dict[str, dict]:
    """Errors of a fitted model against the simulator's ground truth.

    Parameters
    ----------
    model, truth
        Fitted and true models (both in the paper's gauge, Eq. 7-8).
    clean, observed, valid
        ``(F, H, W, 5)`` noise-free stack, observed stack and its mask.
    times
        ``(F,)`` normalized frame times.

    Returns
    -------
    Per parameter: ``rms_observed`` (vs the noisy data, valid entries),
    ``rms_clean`` (vs the noise-free stack), ``rate_error`` and
    ``offset_error`` (mean absolute error of R and O where the fit marks them
    identifiable; NaN when none is) and ``identifiable`` (fraction).
    """
    pred = model.evaluate_frames(times)
    out = {}
    for k, name in enumerate(PARAMETER_NAMES):
        v = valid[..., k]
        ident = model.identifiable[..., k]
        out[name] = {
            "rms_observed": float(np.sqrt(np.mean((pred[..., k] - observed[..., k])[v] ** 2))),
            "rms_clean": float(np.sqrt(np.mean((pred[..., k] - clean[..., k]) ** 2))),
            "rate_error": float(np.abs(model.R[..., k] - truth.R[..., k])[ident].mean())
            if ident.any() else float("nan"),
            "offset_error": float(np.abs(model.O[..., k] - truth.O[..., k])[ident].mean())
            if ident.any() else float("nan"),
            "identifiable": float(ident.mean()),
        }
    return out
