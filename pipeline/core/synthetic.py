"""Synthetic ground truth: STAF models of named physical processes.

The simulator stands in for the physical world: it builds a known STAF model
(textured A and D, spatially structured R and O, a process-specific phi per
parameter), renders the TSV-BRDF stack from it at the frame times and adds
noise. Fits are checked against the model it returns. Everything is seeded
and deterministic.

Process families (values in white-standard-normalized units):

``drying``
    Wet wood dries: Kd lightens along a sigmoid, the wet sheen (Ks) vanishes
    earlier along a steeper sigmoid and the lobe (sigma) widens.
``decay``
    A polished coating decays: Ks falls exponentially from ~30 (HDR) while
    sigma grows from 0.03; Kd darkens slightly.
``rusting``
    Steel rusts: red diffuse first rises then falls (non-monotonic cubic
    phi), green/blue darken, specular fades and widens.
``charring``
    Wood chars: Kd falls steeply to near black, a weak glossy char appears.

Beside the families, :func:`stiff_truth` builds one point of the fit's stability sweep:
a change as fast or as slow as asked, placed before, at, between or after the frames,
on a chosen share of the pixels.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .params import N_PARAMETERS, PARAMETER_NAMES
from .phi import PhiCurve
from .processes import PROCESSES
from .staf import StafModel
from .times import TimeInfo
from .tsv import TsvBrdf


def _sigmoid(center: float, width: float) -> Callable[[np.ndarray], np.ndarray]:
    return lambda s: 1.0 / (1.0 + np.exp(-(s - center) / width))


def _exp_decay(scale: float) -> Callable[[np.ndarray], np.ndarray]:
    return lambda s: np.exp(-s / scale)


@dataclass(frozen=True)
class _Term:
    """One parameter of a process: p = base + amplitude * curve(t')."""

    curve: Callable[[np.ndarray], np.ndarray]
    base: float | tuple[float, float, float]
    amplitude: float | tuple[float, float, float]
    texture: float  # relative spatial variation of A and D (0 = uniform)


# Per process: terms for (Kd, Ks, sigma); Kd's base/amplitude are RGB.
_PROCESS_TERMS: dict[str, tuple[_Term, _Term, _Term]] = {
    "drying": (
        _Term(_sigmoid(0.45, 0.09), (0.30, 0.20, 0.11), (0.25, 0.17, 0.10), 0.35),
        _Term(_sigmoid(0.35, 0.06), 1.3, -1.15, 0.25),
        _Term(_sigmoid(0.40, 0.08), 0.06, 0.24, 0.15),
    ),
    "decay": (
        _Term(_exp_decay(0.30), (0.42, 0.40, 0.38), (0.08, 0.08, 0.07), 0.25),
        _Term(_exp_decay(0.18), 2.0, 12.0, 0.12),
        _Term(_sigmoid(0.15, 0.12), 0.03, 0.17, 0.10),
    ),
    "rusting": (
        # Red is the non-monotonic cubic of the paper's rust (Fig. 7, 9).
        # phi' = 3 (s - 0.5)(s - 1.6): a bump at 0.5, a trough at 1.6.
        _Term(lambda s: 2.4 * s - 3.15 * s**2 + s**3, (0.30, 0.38, 0.40),
              (0.30, -0.22, -0.25), 0.30),
        _Term(_exp_decay(0.35), 0.5, 7.5, 0.20),
        _Term(_sigmoid(0.5, 0.15), 0.05, 0.30, 0.15),
    ),
    "charring": (
        _Term(_sigmoid(0.5, 0.07), (0.58, 0.40, 0.24), (-0.54, -0.37, -0.22), 0.30),
        _Term(_sigmoid(0.6, 0.10), 0.10, 0.60, 0.20),
        _Term(_sigmoid(0.55, 0.10), 0.25, -0.13, 0.10),
    ),
}


def smooth_field(shape: tuple[int, int], scale: float, rng: np.random.Generator) -> np.ndarray:
    """Zero-mean, unit-variance smooth random field of correlation length ``scale`` (pixels)."""
    from scipy.ndimage import gaussian_filter  # here: every command's parser imports PROCESSES

    field = gaussian_filter(rng.standard_normal(shape), sigma=max(scale, 0.5), mode="wrap")
    field -= field.mean()
    std = field.std()
    return field / std if std > 0 else field


def wood_grain(shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """Grain-like texture in [-1, 1]: warped stripes along x."""
    h, w = shape
    y, x = np.mgrid[0:h, 0:w] / max(h, w)
    warp = smooth_field(shape, max(h, w) / 8, rng) * 0.08
    return np.sin(2 * np.pi * (7.0 * y + warp) + 1.5 * np.sin(2 * np.pi * x))


@dataclass
class SyntheticSample:
    """A simulated acquisition and the model it was made from.

    Attributes
    ----------
    truth
        The ground-truth :class:`StafModel` in the paper's gauge (Eq. 7-8).
    tsv
        The rendered, noisy TSV-BRDF stack.
    clean
        ``(F, H, W, 5)`` float32, the stack before noise.
    noise_sigma
        ``(5,)`` standard deviation of the added Gaussian noise per parameter.
    """

    truth: StafModel
    tsv: TsvBrdf
    clean: np.ndarray
    noise_sigma: np.ndarray


def make_truth(
    process: str = "drying",
    shape: tuple[int, int] = (64, 64),
    *,
    rate_spread: float = 0.3,
    offset_spread: float = 0.12,
    seed: int = 0,
    phi_samples: int = 1024,
) -> StafModel:
    """Ground-truth STAF model of a named process.

    Parameters
    ----------
    process
        One of :data:`PROCESSES`.
    shape
        ``(H, W)`` in pixels.
    rate_spread
        Standard deviation of log R (R is log-normal around 1, spatially smooth:
        a puddle pattern).
    offset_spread
        Amplitude of the offset O (a left-to-right gradient plus smooth noise).
    seed
        Random seed; equal seeds give equal models.
    """
    if process not in _PROCESS_TERMS:
        raise InputError(f"unknown process {process!r}; expected one of {', '.join(PROCESSES)}")
    h, w = shape
    if h < 1 or w < 1:
        raise InputError(f"synthetic sample: invalid size {w}x{h}")
    rng = np.random.default_rng(seed)
    grain = wood_grain(shape, rng)
    texture = 0.6 * grain + 0.4 * smooth_field(shape, max(h, w) / 20, rng)
    puddle = smooth_field(shape, max(h, w) / 6, rng)
    gradient = np.linspace(-1.0, 1.0, w)[None, :] * np.ones((h, 1))
    R_field = np.exp(rate_spread * puddle)
    O_field = offset_spread * (0.6 * gradient + 0.4 * smooth_field(shape, max(h, w) / 5, rng))

    kd, ks, sg = _PROCESS_TERMS[process]
    terms = [(kd, c) for c in range(3)] + [(ks, None), (sg, None)]
    A = np.empty((h, w, N_PARAMETERS))
    D = np.empty_like(A)
    for k, (term, c) in enumerate(terms):
        base = term.base[c] if c is not None else term.base
        amp = term.amplitude[c] if c is not None else term.amplitude
        A[..., k] = amp * (1.0 + term.texture * 0.5 * texture)
        D[..., k] = base * (1.0 + term.texture * 0.3 * texture)
    R = np.repeat(R_field[..., None], N_PARAMETERS, axis=-1)
    O = np.repeat(O_field[..., None], N_PARAMETERS, axis=-1)
    # Eq. 3: the union of the per-pixel effective-time ranges.
    domain = (float((-O).min()), float((R - O).max()))
    phi = tuple(PhiCurve.from_function(term.curve, domain, phi_samples) for term, _ in terms)
    model = StafModel(A, D, R, O, phi, TimeInfo.uniform(2),
                      metadata={"source": "synthetic", "process": process, "seed": seed})
    return model.normalized()


def render_tsv(
    truth: StafModel,
    times,
    *,
    noise: float = 0.01,
    seed: int = 0,
    duration_s: float = 0.0,
) -> SyntheticSample:
    """Render the TSV-BRDF stack of ``truth`` at normalized ``times`` and add noise.

    Parameters
    ----------
    times
        ``(F,)`` normalized global times in [0, 1] (irregular and duplicate
        times allowed).
    noise
        Gaussian noise standard deviation as a fraction of each parameter's
        peak absolute value over the clean stack (0.01 is "1% noise").
    """
    time = TimeInfo(np.asarray(times, dtype=np.float64), duration_s)
    clean = truth.evaluate_frames(time.times).astype(np.float32)
    noise_sigma = noise * _peak(clean)
    values = _noisy(clean, np.random.default_rng(seed + 1), noise_sigma)
    tsv = TsvBrdf.from_values(values, time, _noise_metadata(truth, noise, noise_sigma))
    return SyntheticSample(_retimed(truth, time), tsv, clean, noise_sigma)


def _peak(clean: np.ndarray) -> np.ndarray:
    """``(5,)`` largest magnitude of each parameter over ``(..., 5)`` clean values."""
    return np.abs(clean).reshape(-1, N_PARAMETERS).max(axis=0)


def _noisy(clean: np.ndarray, rng: np.random.Generator, noise_sigma: np.ndarray) -> np.ndarray:
    """``clean`` plus Gaussian noise of ``noise_sigma`` per parameter (float32). Drawn in
    C order, so frames drawn one after another get the numbers of the whole stack."""
    return clean + (rng.standard_normal(clean.shape) * noise_sigma).astype(np.float32)


def _retimed(truth: StafModel, time: TimeInfo) -> StafModel:
    """``truth`` with the frame times of the sample rendered from it."""
    return StafModel(truth.A, truth.D, truth.R, truth.O, truth.phi, time,
                     metadata=truth.metadata, labels=truth.labels, extra_phi=truth.extra_phi)


def two_process_truth(shape: tuple[int, int] = (48, 48), *, outer: str = "drying",
                      inner: str = "rusting", radius: float = 0.3, seed: int = 0) -> StafModel:
    """A sample with two processes (an apple's flesh and core): ``inner`` inside a disc of
    ``radius`` (a fraction of the size) at the centre, ``outer`` around it; two curve sets."""
    a = make_truth(outer, shape, seed=seed)
    b = make_truth(inner, shape, seed=seed + 1)
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w]
    core = np.hypot((yy + 0.5) / h - 0.5, (xx + 0.5) / w - 0.5) < radius
    pick = core[..., None]
    maps = {n: np.where(pick, getattr(b, n), getattr(a, n)) for n in ("A", "D", "R", "O")}
    return StafModel(**maps, phi=a.phi, time=a.time, labels=core.astype(np.uint8),
                     extra_phi=(b.phi,), metadata={"source": "synthetic",
                                                  "process": f"{outer} + {inner} core"})


def synthesize(
    process: str = "drying",
    shape: tuple[int, int] = (64, 64),
    n_frames: int = 30,
    *,
    noise: float = 0.01,
    seed: int = 0,
    times=None,
    **truth_options,
) -> SyntheticSample:
    """Ground truth of ``process`` rendered at ``n_frames`` evenly spaced times (or ``times``)."""
    truth = make_truth(process, shape, seed=seed, **truth_options)
    times = np.linspace(0.0, 1.0, n_frames) if times is None else times
    _check_noise(noise)
    return render_tsv(truth, times, noise=noise, seed=seed)


def _check_noise(noise: float) -> None:
    if not (np.isfinite(noise) and noise >= 0):
        raise InputError(f"synthetic sample: noise must be a finite level >= 0 (a fraction "
                         f"of the peak), got {noise!r}")


def write_synthetic_tsv(
    path,
    process: str = "drying",
    shape: tuple[int, int] = (64, 64),
    n_frames: int = 30,
    *,
    noise: float = 0.01,
    seed: int = 0,
    overwrite: bool = False,
) -> StafModel:
    """``synthesize(...).tsv.write(path)`` one frame at a time; returns the truth.

    The same folder, byte for byte (the noise is drawn frame after frame from
    the same generator), for samples whose stack does not fit in memory: a
    2048x2048, 30-frame stack is 3 GB, and :func:`synthesize` holds it with
    its clean twin and noise. Two passes over the frames: the noise level is
    relative to the clean stack's peak.
    """
    _check_noise(noise)
    if int(n_frames) < 1:
        raise InputError(f"synthetic sample: need at least 1 frame, got {n_frames}")
    truth = make_truth(process, shape, seed=seed)
    time = TimeInfo(np.linspace(0.0, 1.0, n_frames), 0.0)
    peak = np.max([_peak(truth.evaluate(float(t)).astype(np.float32)) for t in time.times],
                  axis=0)
    noise_sigma = noise * peak
    rng = np.random.default_rng(seed + 1)

    def frames():
        for t in time.times:
            values = _noisy(truth.evaluate(float(t)).astype(np.float32), rng, noise_sigma)
            yield values, np.isfinite(values), {}

    TsvBrdf.write_frames(path, frames(), time, _noise_metadata(truth, noise, noise_sigma),
                         shape=shape, overwrite=overwrite)
    return _retimed(truth, time)


def _noise_metadata(truth: StafModel, noise: float, noise_sigma: np.ndarray) -> dict:
    meta = dict(truth.metadata)
    meta.update({"noise": noise, "noise_sigma": dict(zip(PARAMETER_NAMES,
                                                         map(float, noise_sigma), strict=True))})
    return meta


def static_sample(params: np.ndarray, metadata: dict | None = None) -> StafModel:
    """A sample that does not change: ``(H, W, 5)`` parameters at every time.

    ``A = 0``, ``D = params``: every time evaluates to ``params`` (for tests
    of the BRDF stages, which need a known sample, not an evolving one).
    """
    params = np.asarray(params, np.float32)
    if params.ndim != 3 or params.shape[-1] != N_PARAMETERS:
        raise InputError(f"static sample: parameters must be (H, W, {N_PARAMETERS}), "
                         f"got {params.shape}")
    flat = PhiCurve.from_function(lambda t: t, (0.0, 1.0), 2)
    shape = params.shape
    return StafModel(np.zeros(shape), params, np.ones(shape), np.zeros(shape),
                     (flat,) * N_PARAMETERS, TimeInfo.uniform(2),
                     metadata={"source": "static", **(metadata or {})})


def step_and_bump_truth(shape: tuple[int, int] = (32, 32), seed: int = 0) -> StafModel:
    """A core that rises and falls back (a bump) inside flesh that only rises (a step):
    no single curve, shifted and scaled per pixel, follows both."""
    rng = np.random.default_rng(seed)
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w]
    core = np.hypot((yy + 0.5) / h - 0.5, (xx + 0.5) / w - 0.5) < 0.3
    base = 0.3 + 0.05 * rng.random(shape)
    A = np.stack([0.3 + 0 * base, 0.2 + 0 * base, 0.1 + 0 * base, 3 + 0 * base,
                  0.1 + 0 * base], -1)
    D = np.stack([base, 0.8 * base, 0.5 * base, 1 + 0 * base, 0.05 + 0 * base], -1)
    R = 1 + 0.15 * np.sin(3 * xx / w)[..., None].repeat(5, -1)
    O = 0.05 * np.cos(2 * yy / h)[..., None].repeat(5, -1)
    step = PhiCurve.from_function(lambda s: 1 / (1 + np.exp(-12 * (s - 0.5))), (-0.2, 1.3), 128)
    bump = PhiCurve.from_function(lambda s: np.exp(-((s - 0.5) / 0.18) ** 2), (-0.2, 1.3), 128)
    return StafModel(A, D, R, O, (step,) * 5, TimeInfo.uniform(2),
                     labels=core.astype(np.uint8), extra_phi=((bump,) * 5,))


#: Where :func:`stiff_truth` places the changes: onsets before the first frame, on frame
#: times, half-way between frames, after the last frame.
ONSET_POSITIONS = ("before", "at", "between", "after")
#: The sweep's values (:func:`stiff_truth`): Kd darkens (RGB), Ks decays, sigma widens.
_STIFF_BASE = (0.45, 0.35, 0.25, 0.3, 0.08)
_STIFF_AMPLITUDE = (-0.25, -0.2, -0.15, 2.0, 0.12)


def stiff_truth(
    shape: tuple[int, int] = (24, 24),
    n_frames: int = 15,
    *,
    timescale: float = 0.3,
    position: str = "between",
    share: float = 1.0,
    spread: float = 0.25,
    seed: int = 0,
    phi_samples: int = 8192,
) -> StafModel:
    """One point of the stability sweep: a change of ``timescale`` frame intervals.

    Ks decays exponentially from its onset (e-fold time ``timescale`` frame intervals);
    Kd darkens and sigma widens along logistic steps of that width. The onsets lie
    within ``spread`` (normalized time) of each other across the pixels, quantized by
    ``position``: ``before`` the first frame, ``at`` frame times, ``between`` frames
    (half-way), ``after`` the last frame; a step is half-way at its onset. Each
    parameter changes on its own random region of ``share`` of the pixels (smooth
    blobs; the rest stays constant).

    Parameters
    ----------
    shape
        ``(H, W)`` pixels.
    n_frames
        Frames at evenly spaced times over [0, 1] the timescale is counted in (the
        frame interval is ``1 / (n_frames - 1)``); render at those times.
    timescale
        > 0, frame intervals.
    share
        In [0, 1], the fraction of pixels each parameter's change touches.
    phi_samples
        Samples of each curve: enough to resolve ``timescale`` (checked).

    Returns
    -------
    StafModel
        Not normalized (Eq. 7): A is 0 where a parameter does not change. Its curves
        cover global times -0.5 .. 1.5.
    """
    if n_frames < 2:
        raise InputError(f"stiff sample: need at least 2 frames, got {n_frames}")
    if not timescale > 0:
        raise InputError(f"stiff sample: timescale must be > 0 frame intervals, got {timescale}")
    if not 0.0 <= share <= 1.0:
        raise InputError(f"stiff sample: share must be in [0, 1], got {share}")
    if position not in ONSET_POSITIONS:
        raise InputError(f"stiff sample: unknown position {position!r}; expected one of "
                         f"{', '.join(ONSET_POSITIONS)}")
    rng = np.random.default_rng(seed)
    h, w = shape
    interval = 1.0 / (n_frames - 1)
    texture = smooth_field(shape, max(h, w) / 8, rng)
    R = np.exp(0.1 * smooth_field(shape, max(h, w) / 4, rng))
    u = (np.clip(smooth_field(shape, max(h, w) / 5, rng), -2.0, 2.0) + 2.0) / 4.0  # [0, 1]
    onset = {"before": -interval / 2 - spread * (1.0 - u),
             "at": interval * np.round((1 / 3 + spread * u) / interval),
             "between": interval * (np.floor((1 / 3 + spread * u) / interval) + 0.5),
             "after": 1.0 + interval / 2 + spread * u}[position]
    A = np.empty((h, w, N_PARAMETERS))
    for k in range(N_PARAMETERS):
        region = smooth_field(shape, max(h, w) / 6, rng)
        touched = region <= np.quantile(region, share) if share < 1 else np.ones(shape, bool)
        if share == 0:
            touched[:] = False
        A[..., k] = np.where(touched, _STIFF_AMPLITUDE[k] * (1.0 + 0.2 * texture), 0.0)
    D = np.asarray(_STIFF_BASE) * (1.0 + 0.1 * texture[..., None])
    R = np.repeat(R[..., None], N_PARAMETERS, axis=-1)
    O = R * onset[..., None]  # the change starts at s = R t - O = 0
    domain = (float((-0.5 * R - O).min()), float((1.5 * R - O).max()))
    width = timescale * interval * float(R.min())  # the narrowest feature, in s
    if (domain[1] - domain[0]) / (phi_samples - 1) > width / 4:
        raise InputError(f"stiff sample: {phi_samples} curve samples do not resolve a "
                         f"timescale of {timescale} frame intervals at {n_frames} frames")
    scale = timescale * interval
    decay = lambda s: np.exp(-np.maximum(s, 0.0) / scale)  # noqa: E731
    step = lambda s: 1.0 / (1.0 + np.exp(-s / scale))  # noqa: E731
    curves = (step, step, step, decay, step)
    phi = tuple(PhiCurve.from_function(c, domain, phi_samples) for c in curves)
    return StafModel(A, D, R, O, phi, TimeInfo.uniform(2),
                     metadata={"source": "synthetic", "process": "stiff", "seed": seed,
                               "timescale_frames": timescale, "position": position,
                               "share": share})
