"""The fit's stability sweep: stiffness and sparsity as axes, not cases.

A point of the sweep is a :func:`~pipeline.core.synthetic.stiff_truth` (a change of a
given timescale, placed before, at, between or after the frames, on a share of the
pixels), rendered at its frames with Gaussian noise, fitted by
:func:`~pipeline.fit.fit_staf` in this process and scored per parameter against the
noise-free truth:

- **at the frame times**: the RMS over pixels and frames of fit minus truth;
- **extrapolated**: the same at global times :data:`EXTRAPOLATED` (before the first
  frame and after the last).

The budget
----------
A fit whose factors were right would leave the noise, ``sigma``, in its residual to the
data and much less (about ``sigma sqrt(4 / F)``) in its error to the truth. The budget at
the frame times is ``1.1 sigma``, plus :data:`FLOOR` of the parameter's peak (what float32
observations and a sampled curve can carry; the whole budget when there is no noise).

Extrapolated, the data do not determine the truth everywhere: the frames show each
curve only over the effective times the changing pixels reach at them (the union of
``[R t_first - O, R t_last - O]``, Eq. 3's J of the data). A pixel whose effective time
leaves that range could go on in any way. The best any phi can do is the truth's own
factors with the truth's curve on that range, held beyond it
(:func:`best_phi_model`); its error to the truth is ``hold``. Nor does the noise stay
the noise beyond the frames: the rate and offset it leaves uncertain move a value there
along the curve's slope, by at least :func:`extrapolation_bound` times ``sigma`` (the
Cramer-Rao bound, the truth known; at a quarter of the sequence past a steep change,
2-3x). The budget there is ``hold + 1.1 sigma lever + floor``, ``lever`` the RMS over the
scored pixels of that bound, at least 1 and each pixel's at most :data:`LEVER_LIMIT`
(past it nothing in the data determines the value). It is asked only of the pixels the
fit marks ``identifiable``: where R and O are not determined, the report says so and an
extrapolation follows an arbitrary rate. The share of such pixels is reported.

A step between two frames needs no case of its own: at the frame times every
phi that steps somewhere between them fits exactly, so the budget is the noise's; between
frames nothing is scored.

The sweep
---------
:func:`sweep_points`: the grid of :data:`AXES` ``timescale`` x ``frames`` (the heat map),
then each other axis around :data:`CENTRE`, each at several seeds.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import asdict, dataclass

import numpy as np

from ..core.errors import FitError
from ..core.params import PARAMETER_NAMES
from ..core.staf import StafModel
from ..core.synthetic import ONSET_POSITIONS, render_tsv, stiff_truth
from .options import FitOptions
from .staf_fit import fit_staf

#: The axes: timescale of the fastest change (frame intervals), where the onsets lie,
#: the share of pixels each parameter's change touches, frames, noise (of the peak).
AXES = {"timescale": (0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0), "position": ONSET_POSITIONS,
        "share": (0.0, 0.1, 0.5, 1.0), "frames": (6, 10, 15, 30), "noise": (0.0, 0.01, 0.03)}
#: The point each axis is swept around.
CENTRE = {"timescale": 0.3, "position": "between", "share": 1.0, "frames": 15, "noise": 0.01}
#: The global times scored beside the frames (the sequence spans 0 .. 1).
EXTRAPOLATED = (-0.25, 1.25)
#: Budget: this multiple of the noise ...
BUDGET_FACTOR = 1.1
#: ... plus this fraction of the parameter's peak.
FLOOR = 1e-3
#: Extrapolated, the noise the frames carry to a pixel's value there
#: (:func:`extrapolation_bound`) counts up to this many times the noise: past it the
#: data do not determine the value, and a fit that marks the pixel identifiable is
#: held to it all the same.
LEVER_LIMIT = 3.0


_FAILED = {"frames": np.inf, "frames_budget": 1.0, "extrapolated": np.inf,
           "extrapolated_budget": 1.0, "extrapolated_share": 0.0, "extrapolated_noise": 1.0,
           "within": False, "finite": False,
           "identifiable_touched": None, "identifiable_untouched": None}


@dataclass(frozen=True)
class SweepPoint:
    """One configuration of :func:`~pipeline.core.synthetic.stiff_truth` and its noise."""

    timescale: float
    position: str
    share: float
    frames: int
    noise: float
    seed: int = 0


def sweep_points(seeds=(0, 1, 2), *, positions=None, axes=None, centre=None) -> list[SweepPoint]:
    """The grid ``timescale x frames`` at each of ``positions`` (default the centre's),
    then the ``position``, ``share`` and ``noise`` axes around :data:`CENTRE`, each point
    at every seed; no point twice."""
    axes, centre = axes or AXES, centre or CENTRE
    configs = []
    for position in positions or (centre["position"],):
        for timescale, frames in itertools.product(axes["timescale"], axes["frames"]):
            configs.append({**centre, "timescale": timescale, "frames": frames,
                            "position": position})
    for axis in ("position", "share", "noise"):
        configs += [{**centre, axis: value} for value in axes[axis]]
    unique = list(dict.fromkeys(tuple(sorted(c.items())) for c in configs))
    return [SweepPoint(**dict(c), seed=s) for c in unique for s in seeds]


def best_phi_model(truth, times, n_samples: int = FitOptions.phi_samples):
    """``truth`` with each curve known only where the frames saw it, as a fit stores it:
    ``n_samples`` samples (piecewise linear) over the union of the changing pixels'
    effective times at the frames (Eq. 3's J of the data), held at its ends beyond. No
    fit of these frames that stores its curve so can do better."""
    phi = []
    for k, curve in enumerate(truth.phi):
        changing = truth.A[..., k] != 0
        if not changing.any():
            phi.append(curve)
            continue
        R, O = truth.R[..., k][changing], truth.O[..., k][changing]
        low = float(np.min(R * np.min(times) - O))
        high = float(np.max(R * np.max(times) - O))
        phi.append(curve.resampled((low, max(high, low + 1e-9)), n_samples))
    return StafModel(truth.A, truth.D, truth.R, truth.O, tuple(phi), truth.time)


def extrapolation_bound(truth: StafModel, times, at) -> np.ndarray:
    """The Cramer-Rao bound of a pixel's value at ``at`` from noisy frames at ``times``,
    in units of the noise: ``sqrt(g^T (J^T J)^+ g)``, with ``J`` the derivatives of
    ``A phi(R t - O) + D`` by A, D, R, O at the frames and ``g`` at ``at`` (the truth's
    factors and curves, known exactly). No unbiased estimate of the value there does
    better, whatever its curve; at the frames it is below 1, beyond them it grows with
    the lever arm of R and O.

    ``times``: ``(F,)``; ``at``: ``(T,)`` global times. Returns ``(T, H, W, 5)``.
    """
    times, at = np.asarray(times, np.float64), np.asarray(at, np.float64)
    out = np.empty((at.size, *truth.A.shape))
    for k, curve in enumerate(truth.phi):
        A, R, O = (m[..., k].reshape(-1, 1).astype(np.float64)
                   for m in (truth.A, truth.R, truth.O))

        def derivatives(t, A=A, R=R, O=O, curve=curve):  # (P, len(t), 4)
            s = R * t[None, :] - O
            slope = A * curve.derivative(s)
            return np.stack([curve(s), np.ones_like(s), slope * t[None, :], -slope], -1)

        J, g = derivatives(times), derivatives(at)
        information = np.einsum("pfi,pfj->pij", J, J)
        covariance = np.linalg.pinv(information, rcond=1e-9, hermitian=True)
        variance = np.einsum("pti,pij,ptj->pt", g, covariance, g)
        out[..., k] = np.sqrt(np.maximum(variance, 0.0)).T.reshape(at.size, *truth.shape)
    return out


def _rms(x: np.ndarray, where: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x[where] ** 2))) if where.any() else 0.0


def score_point(point: SweepPoint, shape=(24, 24), options: FitOptions | None = None) -> dict:
    """Fit one sweep point; its per-parameter errors, budgets and masks.

    Returns a dict: the point's fields, ``seconds`` (the fit), ``error`` (where the fit
    raised :class:`~pipeline.core.errors.FitError`: its message; every parameter then
    counts as over budget), and ``parameters``: per
    name, ``frames`` and ``extrapolated`` (RMS errors; extrapolated over the pixels the
    fit marks identifiable, ``extrapolated_share`` of them; ``extrapolated_noise``: the
    lever of the budget there, in noise sigmas), their budgets, ``within``
    (both within), ``finite`` (every factor and evaluation finite), ``identifiable_touched``
    and ``identifiable_untouched`` (the share of the pixels the change touches, and does
    not touch, that the fit marks identifiable).
    """
    truth = stiff_truth(shape, point.frames, timescale=point.timescale,
                        position=point.position, share=point.share, seed=point.seed)
    times = np.linspace(0.0, 1.0, point.frames)
    sample = render_tsv(truth, times, noise=point.noise, seed=point.seed)
    start = time.perf_counter()
    try:
        model, _report = fit_staf(sample.tsv, options)
    except FitError as exc:  # a finding of the sweep, not the end of it
        return {**asdict(point), "seconds": time.perf_counter() - start, "error": str(exc),
                "parameters": {name: dict(_FAILED) for name in PARAMETER_NAMES}}
    seconds = time.perf_counter() - start
    peak = np.abs(sample.clean).reshape(-1, len(PARAMETER_NAMES)).max(axis=0)
    sigma = np.broadcast_to(np.asarray(sample.noise_sigma, np.float64), peak.shape)
    noise = BUDGET_FACTOR * sigma + FLOOR * peak
    best = best_phi_model(truth, times, max(phi.n_samples for phi in model.phi))
    fitted = model.evaluate_frames(times, clamp=False)
    frames_error = (fitted - sample.clean).reshape(-1, len(peak))
    # what the best phi these frames allow misses of the truth, at the frames and beyond
    frames_best = (truth.evaluate_frames(times, clamp=False)
                   - best.evaluate_frames(times, clamp=False)).reshape(-1, len(peak))
    truth_beyond = truth.evaluate_frames(EXTRAPOLATED, clamp=False)
    extra = model.evaluate_frames(EXTRAPOLATED, clamp=False) - truth_beyond
    hold = truth_beyond - best.evaluate_frames(EXTRAPOLATED, clamp=False)
    # the noise carried beyond the frames: at least the noise itself
    lever = np.clip(extrapolation_bound(truth, times, EXTRAPOLATED), 1.0, LEVER_LIMIT)
    far = model.evaluate_frames((-10.0, 10.0), clamp=False)
    touched = truth.A != 0
    parameters = {}
    for k, name in enumerate(PARAMETER_NAMES):
        ident = model.identifiable[..., k]
        scored = np.broadcast_to(ident, extra.shape[:-1])
        extra_rms, extra_budget = _rms(extra[..., k], scored), _rms(hold[..., k], scored)
        carried = max(_rms(lever[..., k], scored), 1.0)
        extra_budget += float(BUDGET_FACTOR * sigma[k] * carried + FLOOR * peak[k])
        frames_rms = float(np.sqrt(np.mean(frames_error[:, k] ** 2)))
        frames_budget = float(np.sqrt(np.mean(frames_best[:, k] ** 2)) + noise[k])
        finite = bool(np.isfinite(fitted[..., k]).all() and np.isfinite(far[..., k]).all())
        parameters[name] = {
            "frames": frames_rms, "frames_budget": frames_budget,
            "extrapolated": extra_rms, "extrapolated_budget": extra_budget,
            "extrapolated_share": float(ident.mean()), "extrapolated_noise": carried,
            "within": bool(finite and frames_rms <= frames_budget and extra_rms <= extra_budget),
            "finite": finite,
            "identifiable_touched": float(ident[touched[..., k]].mean())
            if touched[..., k].any() else None,
            "identifiable_untouched": float(ident[~touched[..., k]].mean())
            if (~touched[..., k]).any() else None}
    return {**asdict(point), "seconds": seconds, "parameters": parameters}


def budget_ratio(p: dict, place: str) -> float:
    """A scored parameter's (:func:`score_point`) error over its budget at ``place``,
    ``"frames"`` or ``"extrapolated"``: over 1 is over budget."""
    return p[place] / p[f"{place}_budget"]


def over_budget(rows) -> list[str]:
    """Every point and parameter over its budget, one line each."""
    lines = []
    for row in rows:
        if "error" in row:
            lines.append(f"{_label(row)}: the fit failed: {row['error']}")
            continue
        for name, p in row["parameters"].items():
            if not p["within"]:
                lines.append(f"{_label(row)}: {name} "
                             f"{budget_ratio(p, 'frames'):.2f}x at the frames, "
                             f"{budget_ratio(p, 'extrapolated'):.2f}x extrapolated")
    return lines


def _label(row: dict) -> str:
    return (f"timescale {row['timescale']:g}, {row['position']}, share {row['share']:g}, "
            f"{row['frames']} frames, noise {row['noise']:g}, seed {row['seed']}")
