"""Several temporal curves: the paper's stated limitation removed (its section 7).

A sample with more than one process (an apple's flesh and core, paint over
rust) breaks the single-phi assumption: no one curve, however its pixels are
shifted and scaled, follows both. :func:`fit_staf_curves` fits K curve sets
with a per-pixel assignment by alternation (a K-means in the model's own
terms):

1. the one-curve fit; its per-pixel misfit (residual over the noise, summed
   over the five parameters) splits the pixels in two by a 1-D two-means on
   its logarithm (the worst-explained pixels seed the second process);
2. each group is fitted alone (``fit_staf`` with the other pixels masked out)
   to get its five curves;
3. every pixel is solved against every curve set (Eq. 6, all pixels) and
   takes the set that explains it best; 2-3 are repeated until under 0.5% of
   the pixels move (pixels either set explains, flat ones, may keep swapping).

K is chosen by a criterion when asked for ``"auto"``: nothing is added when
the one-curve fit already explains the data to its noise (RMS/noise at most
``1.2``); otherwise K = 2, 3, ... (up to ``max_curves``) are fitted, stopping
once one explains the data, and the fewest sets whose RMS/noise is within a
factor ``1 / (1 - min_gain)`` of the best (or at most 1.2) are kept: a middle
K that pays little does not hide a larger one that pays a lot. Sets of fewer
than ``min_pixels`` pixels are dropped.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..core.eq6 import solve_eq6
from ..core.errors import FitError, InputError
from ..core.params import N_PARAMETERS, PARAMETER_NAMES
from ..core.staf import StafModel
from ..core.tsv import TsvBrdf
from .staf_fit import FitOptions, fit_staf, full_resolution_settings

EXPLAINED = 1.2  # RMS/noise at which one curve set already explains the data


def _series(tsv: TsvBrdf, k: int):
    f = tsv.values.shape[0]
    values = tsv.values[..., k].reshape(f, -1).T
    weights = tsv.valid[..., k].reshape(f, -1).T.astype(np.float32)
    return values, weights


def _rms(model: StafModel, tsv: TsvBrdf) -> np.ndarray:
    """``(5,)`` RMS of the model against the valid observations, per parameter."""
    pred = model.evaluate_frames(tsv.time.times)
    ok = tsv.valid & np.isfinite(tsv.values)
    sq = np.where(ok, (pred - np.where(ok, tsv.values, 0.0)) ** 2, 0.0)
    return np.sqrt(sq.sum((0, 1, 2)) / np.maximum(ok.sum((0, 1, 2)), 1))


def _masked(tsv: TsvBrdf, member: np.ndarray) -> TsvBrdf:
    return replace(tsv, valid=tsv.valid & member[None, :, :, None])


def _two_means(x: np.ndarray, iterations: int = 50) -> np.ndarray:
    """Boolean split of 1-D values into a low and a high group (Lloyd's algorithm)."""
    lo, hi = np.percentile(x, 25), np.percentile(x, 75)
    high = x > (lo + hi) / 2
    for _ in range(iterations):
        if high.all() or not high.any():
            break
        lo, hi = x[~high].mean(), x[high].mean()
        new = x > (lo + hi) / 2
        if (new == high).all():
            break
        high = new
    return high


def _solve_all(tsv: TsvBrdf, curves, options, noise_var, value_range):
    """Every pixel against one curve set: factors ``(H, W, 5)`` each and the misfit
    ``(H, W)`` (residual sum of squares over each parameter's noise variance)."""
    h, w = tsv.shape
    maps = {n: np.empty((h, w, N_PARAMETERS)) for n in ("A", "D", "R", "O")}
    misfit = np.zeros(h * w)
    for k in range(N_PARAMETERS):
        values, weights = _series(tsv, k)
        settings = full_resolution_settings(curves[k], options, value_range[k], noise_var[k])
        res = solve_eq6(np.asarray(tsv.time.times, np.float64), values, weights, curves[k],
                        **settings)
        for n in maps:
            maps[n][..., k] = getattr(res, n).reshape(h, w)
        misfit += res.cost / noise_var[k]
    return maps, misfit.reshape(h, w)


def fit_staf_curves(tsv: TsvBrdf, curves: int | str = "auto", options: FitOptions | None = None,
                    *, min_gain: float = 0.25, min_pixels: int = 16, iterations: int = 4,
                    max_curves: int = 3, progress=None) -> tuple[StafModel, dict]:
    """Fit a STAF model with ``curves`` curve sets (an int >= 1, or ``"auto"``: 1 to
    ``max_curves``, each further set kept only while it pays).

    Returns the model (``labels`` and ``extra_phi`` set when K > 1) and a
    report: ``fit`` (the one-curve :class:`FitReport`), the RMS per parameter
    for each K tried, the K chosen and why, the pixels per curve set, the
    alternation's moves per iteration (:func:`curves_json` makes it JSON).

    Raises
    ------
    InputError
        For a bad ``curves``.
    FitError
        When a fit fails (see :func:`fit_staf`).
    """
    if curves != "auto" and not (isinstance(curves, int) and 1 <= curves <= 8):
        raise InputError(f"curves must be 'auto' or an integer 1-8, got {curves!r}")
    options = options or FitOptions()
    one, one_report = fit_staf(tsv, options, progress=progress)
    noise_var = np.array([max(p.noise_sigma, p.noise_floor, 1e-12) ** 2
                          for p in one_report.parameters])
    rms_one = _rms(one, tsv)
    report = {"fit": one_report,  # the one-curve FitReport (not JSON; see curves_json)
              "tried": {"1": {"rms": dict(zip(PARAMETER_NAMES, rms_one.tolist(),
                                                strict=True)),
                              "rms_over_noise": float(np.mean(rms_one / np.sqrt(noise_var)))}}}
    if curves == 1:
        report.update(curves=1, reason="one curve set asked for")
        return one, report
    overall_one = float(np.sqrt(np.mean(rms_one**2 / noise_var)))
    if curves == "auto" and overall_one <= EXPLAINED:
        report.update(curves=1, reason=f"one curve set explains the data to the noise "
                                       f"(RMS/noise {overall_one:.2f} <= {EXPLAINED})")
        return one, report
    ok = tsv.valid & np.isfinite(tsv.values)
    value_range = np.array([float(np.ptp(tsv.values[..., k][ok[..., k]]))
                            if ok[..., k].any() else 1.0 for k in range(N_PARAMETERS)])
    _, misfit = _solve_all(tsv, one.phi, options, noise_var, value_range)
    fits = {1: (one, overall_one)}
    for target in (range(2, max_curves + 1) if curves == "auto" else [curves]):
        model, details = _fit_sets(tsv, target, one, options, noise_var, value_range, misfit,
                                   min_pixels, iterations)
        if model is None:
            break
        rms = _rms(model, tsv)
        overall = float(np.sqrt(np.mean(rms**2 / noise_var)))
        fits[model.n_curves] = (model, overall)
        report["tried"][str(model.n_curves)] = {
            "rms": dict(zip(PARAMETER_NAMES, rms.tolist(), strict=True)),
            "rms_over_noise": float(np.mean(rms / np.sqrt(noise_var))), **details}
        if overall <= EXPLAINED:
            break
    if curves != "auto":
        chosen = max(fits)
    else:
        # The fewest sets within (1 - min_gain) of the best fit (or explaining the data):
        # a middle K that pays little does not stop a larger one that pays a lot.
        target = max(EXPLAINED, min(o for _, o in fits.values()) / (1 - min_gain))
        chosen = min(k for k, (_, o) in fits.items() if o <= target)
    model, overall = fits[chosen]
    if chosen == 1 and len(fits) == 1:
        reason = f"a second curve set would hold fewer than {min_pixels} pixels"
    elif chosen == 1:
        reason = "more curve sets cut RMS/noise from {:.2f} only to {}".format(
            overall_one, ", ".join(f"{o:.2f} ({k})" for k, (_, o) in fits.items() if k > 1))
    else:
        reason = f"RMS/noise {overall_one:.2f} with one curve set, {overall:.2f} with {chosen}"
    report.update(curves=chosen, reason=reason)
    return model, report


def _fit_sets(tsv, target, one, options, noise_var, value_range, misfit, min_pixels,
              iterations):
    """The alternation for ``target`` sets; ``(model, details)``, model None when a set
    would hold fewer than ``min_pixels`` pixels."""
    labels = np.zeros(tsv.shape, np.int64)
    # Split the worst-explained group again until there are ``target`` sets.
    for c in range(1, target):
        scores = np.where(labels == labels[np.unravel_index(np.argmax(misfit), misfit.shape)],
                          misfit, -np.inf)
        member = np.isfinite(scores)
        split = np.zeros_like(member)
        split[member] = _two_means(np.log(np.maximum(scores[member], 1e-12)))
        labels[split] = c
    moves = []
    sets, solved = [], []
    for _ in range(iterations):
        sets, solved, kept = [], [], []
        for c in range(target):
            member = labels == c
            if member.sum() < min_pixels:
                continue
            model_c, _ = fit_staf(_masked(tsv, member), options)
            sets.append(model_c.phi)
            kept.append(c)
        if len(sets) < 2:
            return None, {}
        solved = [_solve_all(tsv, s, options, noise_var, value_range) for s in sets]
        new = np.argmin(np.stack([m for _, m in solved]), axis=0)
        moved = int((new != labels).sum()) if len(kept) == target else -1
        moves.append(moved)
        labels = new
        target = len(sets)
        # Pixels that either set explains equally (flat ones) may keep swapping.
        if 0 <= moved <= 0.005 * labels.size:
            break
    maps = {n: np.take_along_axis(np.stack([s[0][n] for s in solved]), labels[None, ..., None],
                                  0)[0] for n in ("A", "D", "R", "O")}
    if (maps["R"] <= 0).any():
        raise FitError("multi-curve fit: a rate came out non-positive")
    counts = np.bincount(labels.ravel(), minlength=len(sets))
    model = StafModel(maps["A"], maps["D"], maps["R"], maps["O"], sets[0], tsv.time,
                      valid=one.valid, metadata={**one.metadata, "curves": len(sets)},
                      labels=labels, extra_phi=tuple(sets[1:]))
    return model, {"pixels_per_set": counts.tolist(), "moves_per_iteration": moves}


def curves_json(report: dict) -> dict:
    """The report of :func:`fit_staf_curves` as JSON-able data."""
    return {"fit": report["fit"].to_json(), **{k: v for k, v in report.items() if k != "fit"}}
