"""Speed/accuracy benchmarks of the STAF fit (library side of ``staf bench fit``).

Two things live here:

* the **baseline** the project is measured against: the paper's step 2
  (Eq. 6) solved per pixel by a general-purpose Levenberg-Marquardt solver,
  :func:`scipy.optimize.least_squares` with ``method="lm"`` (the paper used
  Matlab's ``lsqnonlin`` with LM), one Python call per pixel, with phi
  evaluated by the very :class:`~pipeline.core.phi.PhiCurve` the project's
  solver uses. :func:`lm_baseline` solves given pixels, :func:`baseline_point`
  times it on a random pixel sample of a stack and scales the time to the
  full image. ``benchmarks/bench_eq6.py`` imports both;
* :func:`run_fit_sweep`, which sweeps the speed/accuracy knobs of
  :class:`~pipeline.fit.staf_fit.FitOptions` one at a time around the
  defaults on synthetic data and writes ``fit_sweep.json``, ``fit_sweep.md``
  and ``fit_sweep.png``.

Baseline conventions
--------------------
Residual of pixel i at frame j: ``sqrt(w_ij) (p_ij - A phi(R t_j - O) - D)``
(zero-weight frames contribute nothing), unknowns ``(A, D, R, O)`` optimized
directly as in the paper. The start is the paper's initialization
``A = 1, D = 0, R = 1, O = 0`` (section 5.3), which in the normalized gauge
of a fitted model (Eq. 7: <A> = 1, <D> = 0, <R> = 1, <O> = 0) is "every
pixel starts as the average pixel"; ``start="linear"`` instead keeps
``R = 1, O = 0`` and takes A and D from the linear least-squares fit of the
pixel to ``phi(t_j)``. The Jacobian is analytic by default (a stronger
baseline than ``lsqnonlin``'s finite differences, so the reported speed
ratio is conservative); ``jac="2-point"`` gives finite differences.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from ..core.params import PARAMETER_NAMES
from ..core.phi import PhiCurve
from ..core.synthetic import synthesize
from ..core.tsv import TsvBrdf
from .staf_fit import FitOptions, fit_staf

#: Knobs the sweep varies, in order, with the :class:`FitOptions` field they set.
SWEEP_KNOBS: tuple[str, ...] = ("subset_size", "iterations", "solver_iterations", "resolution")

Progress = Callable[[str, int, int], None]


# --------------------------------------------------------------------------- helpers
def parameter_series(stack: np.ndarray, k: int, pixels: np.ndarray | None = None) -> np.ndarray:
    """Pixel-major ``(P, F)`` float64 series of parameter ``k`` of an ``(F, H, W, 5)`` stack.

    Parameters
    ----------
    stack
        ``(F, H, W, 5)`` array (values, clean values or validity).
    k
        Parameter index.
    pixels
        Optional flat pixel indices (``y * W + x``) to keep; default all.
    """
    n_frames = stack.shape[0]
    series = stack[..., k].reshape(n_frames, -1).T
    if pixels is not None:
        series = series[np.asarray(pixels)]
    return np.ascontiguousarray(series, dtype=np.float64)


def eq6_predict(times, phi: PhiCurve, A, D, R, O) -> np.ndarray:
    """``(P, F)`` model values ``A phi(clamp_J(R t_j - O)) + D`` of per-pixel factors ``(P,)``."""
    t = np.asarray(times, np.float64)[None, :]
    col = [np.asarray(m, np.float64)[:, None] for m in (A, D, R, O)]
    return col[0] * phi(col[2] * t - col[3]) + col[1]


def squared_errors(times, phi: PhiCurve, A, D, R, O, values, weights,
                   clean=None) -> dict[str, float]:
    """Weighted squared errors of per-pixel factors against data (and clean data).

    Parameters
    ----------
    times
        ``(F,)`` normalized frame times.
    phi
        The curve the factors refer to.
    A, D, R, O
        ``(P,)`` factors.
    values, weights
        ``(P, F)`` observations and non-negative weights (zero: ignored,
        the value may be NaN).
    clean
        Optional ``(P, F)`` noise-free values (synthetic data).

    Returns
    -------
    dict
        ``sse`` (vs ``values``), ``sse_clean`` (vs ``clean``, NaN without it)
        and ``n`` (number of observations with positive weight). Pool several
        with :func:`pooled_rms`.
    """
    w = np.asarray(weights, np.float64)
    ok = w > 0
    pred = eq6_predict(times, phi, A, D, R, O)
    r = np.where(ok, np.asarray(values, np.float64) - pred, 0.0)
    out = {"sse": float((w * r * r).sum()), "sse_clean": float("nan"), "n": int(ok.sum())}
    if clean is not None:
        rc = np.where(ok, np.asarray(clean, np.float64) - pred, 0.0)
        out["sse_clean"] = float((w * rc * rc).sum())
    return out


def pooled_rms(errors: Sequence[dict[str, float]], key: str = "sse") -> float:
    """RMS pooled over :func:`squared_errors` results (``key``: ``sse`` or ``sse_clean``)."""
    n = sum(e["n"] for e in errors)
    return float(np.sqrt(sum(e[key] for e in errors) / n)) if n else float("nan")


def random_pixels(n_pixels: int, n: int, seed: int = 0) -> np.ndarray:
    """``min(n, n_pixels)`` distinct flat pixel indices, sorted, reproducible by ``seed``."""
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n_pixels, size=min(int(n), int(n_pixels)), replace=False))


# --------------------------------------------------------------------------- baseline
@dataclass
class BaselineResult:
    """Per-pixel solution of Eq. 6 by per-pixel scipy LM, arrays of shape ``(P,)``.

    Attributes
    ----------
    A, D, R, O
        The fitted factors (R is unconstrained, as in the paper's LM).
    cost
        Weighted residual sum of squares at the solution.
    n_obs
        Observations with positive weight.
    nfev
        Residual evaluations the solver used.
    success
        The solver's convergence flag.
    wall_s
        Wall time of the whole per-pixel loop.
    """

    A: np.ndarray
    D: np.ndarray
    R: np.ndarray
    O: np.ndarray
    cost: np.ndarray
    n_obs: np.ndarray
    nfev: np.ndarray
    success: np.ndarray
    wall_s: float


def _residual(x, t, p, sw, phi):
    return sw * (p - x[0] * phi(x[2] * t - x[3]) - x[1])


def _jacobian(x, t, p, sw, phi):
    s = x[2] * t - x[3]
    g = phi(s)
    dg = phi.derivative(s)
    jac = np.empty((t.size, 4))
    jac[:, 0] = -g
    jac[:, 1] = -1.0
    jac[:, 2] = -x[0] * dg * t
    jac[:, 3] = x[0] * dg
    return jac * sw[:, None]


def lm_baseline(
    times: np.ndarray,
    values: np.ndarray,
    weights: np.ndarray,
    phi: PhiCurve,
    *,
    start: str = "paper",
    jac: str = "analytic",
    max_nfev: int | None = None,
) -> BaselineResult:
    """Solve Eq. 6 pixel by pixel with ``scipy.optimize.least_squares(method="lm")``.

    Parameters
    ----------
    times
        ``(F,)`` normalized frame times, ``F >= 4`` (LM needs at least as
        many residuals as unknowns).
    values, weights
        ``(P, F)`` observations and non-negative weights; zero-weight entries
        are ignored (they may be NaN).
    phi
        The fixed temporal characteristic curve (clamped linear interpolant).
    start
        ``"paper"``: ``A = 1, D = 0, R = 1, O = 0`` (section 5.3);
        ``"linear"``: ``R = 1, O = 0`` and A, D from the linear fit of the
        pixel to ``phi(t_j)``.
    jac
        ``"analytic"`` or a scipy finite-difference scheme (``"2-point"``).
    max_nfev
        Evaluation cap per pixel (scipy's default when None).

    Returns
    -------
    BaselineResult
    """
    t = np.ascontiguousarray(times, np.float64).reshape(-1)
    w = np.asarray(weights, np.float64)
    values = np.asarray(values)
    if values.shape != w.shape or values.ndim != 2 or values.shape[1] != t.size:
        raise ValueError(f"values {values.shape}, weights {w.shape} and times {t.shape} disagree")
    if t.size < 4:
        raise ValueError(f"the LM baseline needs at least 4 frames, got {t.size}")
    if start not in ("paper", "linear"):
        raise ValueError(f"start must be 'paper' or 'linear', got {start!r}")
    if not np.all(w >= 0):
        raise ValueError("weights must be non-negative")
    p_all = np.where(w > 0, values, 0.0).astype(np.float64)
    sw_all = np.sqrt(w)
    g0 = phi(t)
    n_pix = values.shape[0]
    out = np.zeros((4, n_pix))
    out[2] = 1.0
    cost = np.zeros(n_pix)
    n_obs = (w > 0).sum(axis=1)
    nfev = np.zeros(n_pix, np.int64)
    success = np.zeros(n_pix, bool)
    jac_arg = _jacobian if jac == "analytic" else jac
    t0 = time.perf_counter()
    for i in range(n_pix):
        p, sw = p_all[i], sw_all[i]
        if n_obs[i] == 0:
            continue
        x0 = np.array([1.0, 0.0, 1.0, 0.0])
        if start == "linear":
            design = np.stack([g0, np.ones_like(g0)], axis=1) * sw[:, None]
            (x0[0], x0[1]), *_ = np.linalg.lstsq(design, sw * p, rcond=None)
        res = least_squares(_residual, x0, jac=jac_arg, method="lm", args=(t, p, sw, phi),
                            max_nfev=max_nfev)
        out[:, i] = res.x
        cost[i] = 2.0 * res.cost
        nfev[i] = res.nfev
        success[i] = res.success
    wall = time.perf_counter() - t0
    return BaselineResult(out[0], out[1], out[2], out[3], cost, n_obs, nfev, success, wall)


def baseline_point(
    tsv: TsvBrdf,
    phis: Sequence[PhiCurve],
    pixels: np.ndarray,
    *,
    clean: np.ndarray | None = None,
    parameters: Sequence[str] = PARAMETER_NAMES,
    start: str = "paper",
    jac: str = "analytic",
    progress: Progress | None = None,
) -> tuple[dict, dict[str, BaselineResult]]:
    """Time the LM baseline on a pixel sample and scale it to the full image.

    Parameters
    ----------
    tsv
        The input stack.
    phis
        One fixed phi per parameter (in :data:`PARAMETER_NAMES` order), e.g.
        a fitted model's ``phi``.
    pixels
        Flat pixel indices of the sample (the same for every parameter).
    clean
        Optional ``(F, H, W, 5)`` noise-free stack for RMS vs. clean.
    parameters
        Names of the parameters to run.
    start, jac
        See :func:`lm_baseline`.
    progress
        Called as ``progress(parameter, done, total)`` after each parameter.

    Returns
    -------
    summary, results
        ``summary`` (JSON-ready): per parameter ``measured_s``,
        ``per_pixel_s``, ``full_image_s`` (per-pixel time times H*W),
        ``rms``, ``rms_clean``, ``nfev_mean``, ``not_converged``, ``errors``
        (squared-error sums for pooling); overall ``measured_s``,
        ``full_image_s`` (sum over parameters), pooled ``rms`` and
        ``rms_clean``. ``results`` maps parameter name to its
        :class:`BaselineResult`.
    """
    h, w = tsv.shape
    times = np.asarray(tsv.time.times, np.float64)
    pixels = np.asarray(pixels)
    per, results, errors = {}, {}, []
    for done, name in enumerate(parameters, 1):
        k = PARAMETER_NAMES.index(name)
        values = parameter_series(tsv.values, k, pixels)
        weights = parameter_series(tsv.valid, k, pixels)
        res = lm_baseline(times, values, weights, phis[k], start=start, jac=jac)
        err = squared_errors(times, phis[k], res.A, res.D, res.R, res.O, values, weights,
                             None if clean is None else parameter_series(clean, k, pixels))
        per_pixel = res.wall_s / max(pixels.size, 1)
        per[name] = {
            "measured_s": res.wall_s,
            "per_pixel_s": per_pixel,
            "full_image_s": per_pixel * h * w,
            "rms": pooled_rms([err]),
            "rms_clean": pooled_rms([err], "sse_clean"),
            "nfev_mean": float(res.nfev.mean()) if res.nfev.size else 0.0,
            "not_converged": int((~res.success & (res.n_obs > 0)).sum()),
            "errors": err,
        }
        results[name] = res
        errors.append(err)
        if progress:
            progress(f"baseline {name}", done, len(parameters))
    summary = {
        "method": "scipy.optimize.least_squares(method='lm'), one call per pixel",
        "start": start,
        "jac": jac,
        "pixels_per_parameter": int(pixels.size),
        "image": [h, w],
        "frames": tsv.n_frames,
        "measured_s": sum(p["measured_s"] for p in per.values()),
        "full_image_s": sum(p["full_image_s"] for p in per.values()),
        "rms": pooled_rms(errors),
        "rms_clean": pooled_rms(errors, "sse_clean"),
        "parameters": per,
    }
    return summary, results


# --------------------------------------------------------------------------- sweep
def sweep_grid(size: int, quick: bool = False) -> dict[str, tuple[int, ...]]:
    """Values of every knob of :data:`SWEEP_KNOBS` (the defaults are among them)."""
    if quick:
        return {"subset_size": (100, 400), "iterations": (1, 5),
                "solver_iterations": (6, 20), "resolution": (max(size // 2, 8), size)}
    return {"subset_size": (100, 400, 1600), "iterations": (1, 3, 5, 8),
            "solver_iterations": (3, 6, 12, 20),
            "resolution": (max(size // 2, 8), size, 2 * size)}


def _model_rms_clean(model, tsv: TsvBrdf, clean: np.ndarray) -> float:
    """RMS of a fitted model against the noise-free stack, over valid observations."""
    pred = model.evaluate_frames(tsv.time.times)
    diff = np.where(tsv.valid, pred.astype(np.float64) - clean, 0.0)
    n = int(tsv.valid.sum())
    return float(np.sqrt((diff * diff).sum() / n)) if n else float("nan")


def _model_errors_on_pixels(model, tsv: TsvBrdf, clean: np.ndarray, pixels,
                            parameters: Sequence[str]) -> list[dict[str, float]]:
    times = np.asarray(tsv.time.times, np.float64)
    errors = []
    for name in parameters:
        k = PARAMETER_NAMES.index(name)
        factors = [m[..., k].reshape(-1)[pixels] for m in (model.A, model.D, model.R, model.O)]
        errors.append(squared_errors(times, model.phi[k], *factors,
                                     parameter_series(tsv.values, k, pixels),
                                     parameter_series(tsv.valid, k, pixels),
                                     parameter_series(clean, k, pixels)))
    return errors


def _write_markdown(path: Path, result: dict) -> None:
    cfg = result["config"]
    lines = [
        f"# STAF fit sweep: {cfg['process']}, {cfg['size']}x{cfg['size']}, "
        f"{cfg['frames']} frames, {cfg['noise']:.0%} noise",
        "",
        "One knob varied at a time around the defaults "
        f"(subset_size={cfg['defaults']['subset_size']}, "
        f"iterations={cfg['defaults']['iterations']}, "
        f"solver_iterations={cfg['defaults']['solver_iterations']}, "
        f"resolution={cfg['size']}). Wall time of `fit_staf` (all 5 parameters); "
        "RMS over all observations vs. the noisy input and vs. the clean stack.",
        "",
        "| knob | value | resolution | subset | iterations | solver iter. | wall s | RMS "
        "| RMS vs clean |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["rows"]:
        if r["knob"] == "baseline":
            continue
        lines.append(f"| {r['knob']} | {r['value']}{' (default)' if r['is_default'] else ''} "
                     f"| {r['resolution']} | {r['subset_size']} | {r['iterations']} "
                     f"| {r['solver_iterations']} | {r['wall_s']:.2f} | {r['rms']:.5f} "
                     f"| {r['rms_clean']:.5f} |")
    b = result["baseline"]
    lines += [
        "",
        "## Baseline",
        "",
        f"Per-pixel `scipy.optimize.least_squares(method='lm')` on Eq. 6 with the default fit's "
        f"phi, start {b['start']!r}, Jacobian {b['jac']!r}, on {b['pixels']} random pixels per "
        f"parameter; time scaled to the full {b['resolution']}x{b['resolution']} image "
        "(Eq. 6 step only, no subset iteration).",
        "",
        "| method | measured s | full image s (est.) | RMS (sample) | RMS vs clean (sample) |",
        "|---|---|---|---|---|",
        f"| scipy LM baseline | {b['measured_s']:.2f} | {b['wall_s']:.1f} | {b['rms']:.5f} "
        f"| {b['rms_clean']:.5f} |",
        f"| project (default fit) | - | {b['project_wall_s']:.2f} "
        f"| {b['project_rms_same_pixels']:.5f} | {b['project_rms_clean_same_pixels']:.5f} |",
        "",
    ]
    path.write_text("\n".join(lines))


def _write_plot(path: Path, result: dict) -> None:
    # The object-oriented Agg canvas: renders without touching pyplot's global backend.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 5.5), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    markers = dict(zip(SWEEP_KNOBS, ("o", "s", "^", "D"), strict=True))
    for knob in SWEEP_KNOBS:
        rows = sorted((r for r in result["rows"] if r["knob"] == knob), key=lambda r: r["value"])
        if not rows:
            continue
        x = [r["wall_s"] for r in rows]
        y = [r["rms"] for r in rows]
        ax.plot(x, y, marker=markers[knob], linestyle="-", alpha=0.8, label=knob)
        for r in rows:
            ax.annotate(str(r["value"]), (r["wall_s"], r["rms"]), textcoords="offset points",
                        xytext=(4, 4), fontsize=7)
    b = result["baseline"]
    ax.plot([b["wall_s"]], [b["rms"]], marker="*", markersize=14, color="black", linestyle="none",
            label=f"scipy LM baseline (Eq. 6 only, {b['pixels']} px/param, scaled)")
    ax.annotate("baseline", (b["wall_s"], b["rms"]), textcoords="offset points", xytext=(6, -10),
                fontsize=8)
    # The baseline's RMS is over its pixel sample; the default fit on the same pixels:
    ax.plot([b["project_wall_s"]], [b["project_rms_same_pixels"]], marker="*", markersize=12,
            markerfacecolor="none", color="black", linestyle="none",
            label="default fit, RMS on the baseline's pixels")
    ax.set_xscale("log")
    ax.set_xlabel("wall time for the full image [s] (log)")
    ax.set_ylabel("RMS reconstruction error vs. noisy input")
    cfg = result["config"]
    ax.set_title(f"STAF fit speed/accuracy: {cfg['process']}, {cfg['size']}x{cfg['size']}, "
                 f"{cfg['frames']} frames")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


def run_fit_sweep(
    out_dir,
    *,
    size: int = 200,
    frames: int = 30,
    process: str = "drying",
    quick: bool = False,
    progress: Progress | None = None,
    noise: float = 0.01,
    seed: int = 0,
    baseline_pixels: int | None = None,
) -> dict:
    """Sweep the fit's speed/accuracy knobs on synthetic data and write the results.

    Each knob of :data:`SWEEP_KNOBS` (``subset_size``, ``iterations``,
    ``solver_iterations`` and the image ``resolution``) is varied on its own
    while the others keep their defaults (:class:`FitOptions` defaults and
    ``size``); every distinct configuration is fitted once and the default
    configuration is shared by all series. Each run records the wall time of
    :func:`fit_staf`, its overall RMS (``report.rms``) and the RMS vs. the
    clean stack. The baseline point is :func:`baseline_point` on a few hundred
    random pixels of the default-size stack, with the default fit's phi.

    Parameters
    ----------
    out_dir
        Folder for ``fit_sweep.json``, ``fit_sweep.md`` and ``fit_sweep.png``
        (created when missing; existing files are replaced).
    size
        Default image side in pixels (the resolution knob varies around it).
    frames
        Frames of the synthetic acquisition.
    process
        Synthetic process (see :data:`pipeline.core.synthetic.PROCESSES`).
    quick
        Small grid for tests: side 48 unless ``size`` is smaller, two values
        per knob, 50 baseline pixels per parameter.
    progress
        Optional ``progress(label, done, total)`` callback, once per run.
    noise
        Synthetic noise level (fraction of each parameter's peak).
    seed
        Seed of the synthetic sample and of the baseline's pixel sample.
    baseline_pixels
        Pixels per parameter for the baseline (default 300, quick 50).

    Returns
    -------
    dict
        What was written to ``fit_sweep.json``: ``config``, ``rows`` (one per
        knob value, plus a final ``knob == "baseline"`` row) and ``baseline``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if quick:
        size = min(size, 48)
    n_baseline = baseline_pixels or (50 if quick else 300)
    grid = sweep_grid(size, quick)
    defaults = FitOptions()
    center = {"subset_size": defaults.subset_size, "iterations": defaults.iterations,
              "solver_iterations": defaults.solver_iterations, "resolution": size}
    configs = []
    for knob in SWEEP_KNOBS:
        for value in grid[knob]:
            cfg = dict(center, **{knob: int(value)})
            if cfg not in configs:
                configs.append(cfg)
    total = len(configs) + 1
    # Warm-up on a tiny stack: numba compilation (or cache loading) stays out of the timings.
    fit_staf(synthesize(process, (16, 16), frames, noise=noise, seed=seed).tsv,
             FitOptions(subset_size=64, iterations=1, seed=seed))
    samples: dict[int, object] = {}
    runs: dict[tuple, dict] = {}
    default_model, default_wall = None, 0.0
    for i, cfg in enumerate(configs, 1):
        res = cfg["resolution"]
        if res not in samples:
            samples[res] = synthesize(process, (res, res), frames, noise=noise, seed=seed)
        sample = samples[res]
        options = FitOptions(subset_size=cfg["subset_size"], iterations=cfg["iterations"],
                             solver_iterations=cfg["solver_iterations"], seed=seed)
        t0 = time.perf_counter()
        model, report = fit_staf(sample.tsv, options)
        wall = time.perf_counter() - t0
        runs[tuple(cfg.values())] = dict(
            cfg, wall_s=wall, rms=report.rms,
            rms_clean=_model_rms_clean(model, sample.tsv, sample.clean),
            timings_s=report.phase_timings())
        if cfg == center:
            default_model, default_wall = model, wall
        if progress:
            progress(f"fit {cfg}", i, total)

    rows = []
    for knob in SWEEP_KNOBS:
        for value in grid[knob]:
            run = runs[tuple(dict(center, **{knob: int(value)}).values())]
            rows.append({"knob": knob, "value": int(value), "is_default": value == center[knob],
                         "method": "staf-fit", **run})

    sample = samples[size]
    pixels = random_pixels(size * size, n_baseline, seed)
    summary, _ = baseline_point(sample.tsv, default_model.phi, pixels, clean=sample.clean)
    project = _model_errors_on_pixels(default_model, sample.tsv, sample.clean, pixels,
                                      PARAMETER_NAMES)
    baseline = {
        "knob": "baseline", "value": "scipy-lm", "is_default": False, "method": summary["method"],
        "resolution": size, "subset_size": None, "iterations": None, "solver_iterations": None,
        "wall_s": summary["full_image_s"], "measured_s": summary["measured_s"],
        "rms": summary["rms"], "rms_clean": summary["rms_clean"], "pixels": int(pixels.size),
        "start": summary["start"], "jac": summary["jac"],
        "project_wall_s": default_wall,
        "project_rms_same_pixels": pooled_rms(project),
        "project_rms_clean_same_pixels": pooled_rms(project, "sse_clean"),
        "parameters": {k: {f: v for f, v in p.items() if f != "errors"}
                       for k, p in summary["parameters"].items()},
    }
    rows.append(baseline)
    if progress:
        progress("baseline", total, total)

    result = {
        "config": {"size": size, "frames": frames, "process": process, "noise": noise,
                   "seed": seed, "quick": quick, "grid": {k: list(v) for k, v in grid.items()},
                   "defaults": center},
        "rows": rows,
        "baseline": baseline,
    }
    (out / "fit_sweep.json").write_text(json.dumps(result, indent=2))
    _write_markdown(out / "fit_sweep.md", result)
    _write_plot(out / "fit_sweep.png", result)
    return result
