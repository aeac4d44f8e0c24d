"""Leaving out what a shot does not need (``staf publish --for-scene``).

A shot drives a published material through a range of global times (the
time samples of its ``inputs:staf:time`` over the shot's frames). Each
texel's effective time ``R t - O`` then stays within a sub-range of every
curve's domain J; :func:`trim_model` keeps only the curve samples that range
touches (snapped outward to whole samples, so the kept curve interpolates
exactly as the full one there), folds parameters whose kept curve is
constant into plain maps (``A = 0``, ``D`` = the value), and optionally
brings the maps down to the resolution the shot needs, each coarse texel
fitted to what its fine texels average to over the shot's times
(:func:`pipeline.fit.downsample.fit_downsampled`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..core.errors import InputError
from ..core.params import PARAMETER_GROUPS as GROUPS
from ..core.params import PARAMETER_NAMES
from ..core.phi import PhiCurve
from ..core.staf import StafModel

TIME_INPUT = "inputs:staf:time"


def scene_times(scene: str | os.PathLike) -> np.ndarray:
    """Global times a shot drives its STAF materials through, one per frame.

    Reads every ``inputs:staf:time`` in the scene (composed or only authored
    as an ``over``) at each integer frame from the stage's start to end
    time code (or at its time samples when no range is authored).

    Raises
    ------
    InputError
        When the scene does not open or drives no STAF material's time.
    """
    from ..core.usd_stage import open_stage

    scene = Path(scene)
    if not scene.is_file():
        raise InputError(f"{scene}: no such scene")
    stage = open_stage(scene, load_all=False)
    attrs = [p.GetAttribute(TIME_INPUT) for p in stage.Traverse()
             if p.HasAttribute(TIME_INPUT)]
    attrs = [a for a in attrs if a.HasAuthoredValue()]
    if not attrs:
        raise InputError(f"{scene}: drives no {TIME_INPUT} (no STAF material is animated)")
    if stage.HasAuthoredTimeCodeRange():
        frames = np.arange(np.floor(stage.GetStartTimeCode()),
                           np.ceil(stage.GetEndTimeCode()) + 1)
    else:
        frames = np.unique(np.concatenate([a.GetTimeSamples() or [0.0] for a in attrs]))
    values = np.array([[a.Get(float(f)) for f in frames] for a in attrs], np.float64)
    return values.reshape(-1)


def trim_model(model: StafModel, times, *, resolution: int | None = None):
    """The model restricted to global ``times``; and what was left out.

    Returns
    -------
    (trimmed, report) : a :class:`StafModel` that evaluates like ``model`` at
    every time in ``[min(times), max(times)]`` (exactly, at full resolution),
    and a JSON-ready report per parameter.
    """
    times = np.asarray(times, np.float64)
    if times.size == 0 or not np.isfinite(times).all():
        raise InputError("trim: the scene's times must be finite and at least one")
    if model.n_curves > 1:
        raise InputError(f"trim: the model has {model.n_curves} curve sets; trimming those "
                         "is not supported yet (publish without --for-scene/--resolution)")
    t0, t1 = float(times.min()), float(times.max())
    A, D, R, O = (np.array(m, np.float64) for m in (model.A, model.D, model.R, model.O))
    phi = list(model.phi)
    report = {"time_range": [t0, t1], "parameters": {}}
    for ks in GROUPS.values():
        ranges = {k: _reached_samples(phi[k], R[..., k], O[..., k], t0, t1) for k in ks}
        # A colour's channels share one curve texture: equal sample counts.
        count = max(k1 - k0 for k0, k1 in ranges.values())
        for k, (k0, k1) in ranges.items():
            n = len(phi[k].samples)
            k1 = min(k0 + count, n - 1)
            ranges[k] = (k1 - count, k1)
        kept = {k: np.asarray(phi[k].samples, np.float64)[k0:k1 + 1]
                for k, (k0, k1) in ranges.items()}
        constant = all(np.ptp(kept[k]) <= 1e-7 * max(float(np.abs(phi[k].samples).max()), 1e-30)
                       for k in ks)
        for k in ks:
            name, curve = PARAMETER_NAMES[k], phi[k]
            j0, j1 = curve.domain
            n = len(curve.samples)
            step = (j1 - j0) / (n - 1)
            entry = {"J": [j0, j1], "samples": n}
            if constant:
                # Constant over what the shot reaches: the value is A phi + D, a plain map.
                D[..., k] = A[..., k] * float(kept[k].mean()) + D[..., k]
                A[..., k], R[..., k], O[..., k] = 0.0, 1.0, 0.0
                phi[k] = PhiCurve((0.0, 1.0), np.zeros(2))
                entry.update(folded=True, kept_samples=2)
            else:
                k0, k1 = ranges[k]
                phi[k] = PhiCurve((j0 + k0 * step, j0 + k1 * step), kept[k])
                entry.update(folded=False, J_kept=list(phi[k].domain), kept_samples=k1 - k0 + 1)
            report["parameters"][name] = entry
    trimmed = StafModel(A, D, R, O, tuple(phi), model.time,
                        metadata={**(model.metadata or {}), "trimmed_for": [t0, t1]})
    if resolution is not None:
        if resolution < 1:
            raise InputError(f"trim: resolution must be positive, got {resolution}")
        factor = int(np.ceil(max(A.shape[:2]) / resolution))
        if factor > 1:
            # Coarse texels fitted to what the fine ones average to over the shot's times
            # (pipeline.fit.downsample), not averaged factors through the curve.
            from ..fit import fit_downsampled

            shape = (-(-A.shape[0] // factor), -(-A.shape[1] // factor))
            span = np.linspace(t0, t1, 33) if t1 - t0 > 1e-6 else t0 + np.array([-1e-3, 1e-3])
            trimmed = fit_downsampled(trimmed, [shape], span)[0]
            report["downsampled_by"] = factor
            report["downsampling"] = "fitted over the shot's times"
    report["shape"] = list(trimmed.A.shape[:2])
    report["error_against_full"] = shot_error(model, trimmed, times)
    return trimmed, report


#: Most of a shot's frame times the trim report's error is measured at.
ERROR_TIMES = 64


def shot_error(model: StafModel, trimmed: StafModel, times) -> dict:
    """How far ``trimmed`` is from ``model`` on the shot's frames: per parameter the RMS
    and largest difference against the full model's average over each trimmed texel
    (itself at full resolution), relative to the parameter's range, at up to
    :data:`ERROR_TIMES` of the distinct ``times``."""
    from ..fit import downsample_error

    check = np.unique(np.asarray(times, np.float64))
    if check.size > ERROR_TIMES:
        check = check[np.linspace(0, check.size - 1, ERROR_TIMES).round().astype(int)]
    return {"times": int(check.size), "parameters": downsample_error(model, trimmed, check)}


def _reached_samples(curve: PhiCurve, R, O, t0: float, t1: float) -> tuple[int, int]:
    """First and last curve sample index the effective times ``R t - O`` reach."""
    j0, j1 = curve.domain
    n = len(curve.samples)
    step = (j1 - j0) / (n - 1)
    reached = np.stack([R * t0 - O, R * t1 - O])  # R > 0: the extremes are at t0, t1
    lo = float(np.clip(reached.min(), j0, j1))
    hi = float(np.clip(reached.max(), j0, j1))
    k0 = int(np.clip(np.floor((lo - j0) / step + 1e-9), 0, n - 2))
    k1 = int(np.clip(np.ceil((hi - j0) / step - 1e-9), k0 + 1, n - 1))
    return k0, k1
