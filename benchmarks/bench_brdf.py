"""Benchmark: the TSV-BRDF fit of one frame vs. per-texel scipy least squares.

Usage::

    .venv/bin/python benchmarks/bench_brdf.py [--capture DIR] [--texels 32]
        [--baseline-texels 150] [--json FILE] [--out DIR] [--smoke]

One run, one simulated capture (made here unless ``--capture`` names a
calibrated one: a drying sample, 16 cameras x 80 LEDs, 96x72, one frame), the
same observations for both methods (:class:`CaptureObservations`: every
light/view pair resampled to the texel grid, normalized by the white
standard, with its variance):

1. the project: :func:`estimate_frame` on every texel (exhaustive sigma
   search with the closed-form weighted (Kd, Ks) solve, vectorized over
   texels; frontal Kd);
2. the baseline: ``scipy.optimize.least_squares`` (trust region, bounds
   ``Ks >= 0``, ``0.005 <= sigma <= 2``) per texel over all of its usable
   observations with the same inverse-variance weights, on
   ``--baseline-texels`` random texels, best of three starts
   (sigma 0.03, 0.1, 0.3; Kd the median observation, Ks 1); its time per
   texel is scaled to all texels;
3. errors of both against the simulator's truth on the baseline's texels
   (median and 95th percentile of the relative error of Kd, Ks and sigma,
   where the project's mask says determined) and the ratio of times.

Writes to ``--out`` (default ``build/bench-brdf``): ``bench_brdf.json`` (times, ratio,
errors; what ``--json FILE`` also writes) and ``bench_brdf.txt`` (the printed table).

``--smoke``: the same steps on 8x8 texels seen by 48x36 cameras (one white-standard
shot, no calibration units: the cameras stay nominal), the baseline on 16 texels
(seconds; ignores ``--texels`` and ``--baseline-texels``).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from pipeline.capture.calibration import calibrate_capture
from pipeline.capture.run import run_capture
from pipeline.core.staf import StafModel
from pipeline.fit.brdf_fit import BrdfOptions, CaptureObservations, estimate_frame


def baseline_texel(rho, var, usable, theta, inv4cc):
    """Per-texel weighted nonlinear least squares for (Kd RGB, Ks, sigma)."""
    ok = usable & np.isfinite(var).all(-1)
    r, w = rho[ok].astype(np.float64), 1.0 / np.sqrt(var[ok].astype(np.float64))
    th2, inv = theta[ok].astype(np.float64) ** 2, inv4cc[ok].astype(np.float64)

    def residuals(p):
        lobe = p[3] * np.exp(-th2 / p[4] ** 2) * inv
        return ((r - p[:3] - lobe[:, None]) * w).ravel()

    best = None
    kd0 = np.median(r, axis=0)
    for s0 in (0.03, 0.1, 0.3):
        fit = least_squares(residuals, [*kd0, 1.0, s0],
                            bounds=([-np.inf] * 3 + [0.0, 0.005], [np.inf] * 3 + [np.inf, 2.0]))
        if best is None or fit.cost < best.cost:
            best = fit
    return best.x


def rel_errors(values, truth, mask):
    out = {}
    for name, ks in (("Kd", [0, 1, 2]), ("Ks", [3]), ("sigma", [4])):
        m = mask[:, ks]
        v, t = values[:, ks][m], truth[:, ks][m]
        keep = np.abs(t) > 1e-6
        e = np.abs(v[keep] / t[keep] - 1)
        out[name] = {"median": float(np.median(e)), "p95": float(np.percentile(e, 95))}
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--capture", type=Path, help="a calibrated capture folder to use")
    parser.add_argument("--texels", type=int, default=32,
                        help="texture side of the simulated sample and the fit (default 32)")
    parser.add_argument("--baseline-texels", type=int, default=150,
                        help="random texels the baseline fits (default 150)")
    parser.add_argument("--json", type=Path, help="also write the JSON to this file")
    parser.add_argument("--out", type=Path, default=Path("build/bench-brdf"),
                        help="folder for bench_brdf.json and bench_brdf.txt "
                             "(default build/bench-brdf)")
    parser.add_argument("--smoke", action="store_true",
                        help="8x8 texels, 48x36 cameras, baseline on 16 texels (seconds)")
    args = parser.parse_args(argv)
    capture_options = {"resolution": (96, 72)}
    if args.smoke:
        args.texels, args.baseline_texels = 8, 16
        capture_options = {"resolution": (48, 36), "white_shots": 1, "calibration": False}
    tmp = None
    capture = args.capture
    if capture is None:
        tmp = Path(tempfile.mkdtemp(prefix="bench-brdf-"))
        capture = tmp / "capture"
        print("simulating a capture (one frame) and calibrating it ...", flush=True)
        run_capture(capture, frames=1, interval_s=60.0, sim="drying", texels=args.texels,
                    **capture_options)
        calibrate_capture(capture)
    try:
        options = BrdfOptions(texels=args.texels)
        t0 = time.perf_counter()
        obs = CaptureObservations(capture, options)
        unit = obs.frames[0]
        rho, var, usable, _ = obs.frame(unit)
        geometry = obs.geometry()
        prep = time.perf_counter() - t0
        t0 = time.perf_counter()
        values, valid, _, _ = estimate_frame(rho, var, usable, geometry, options)
        project_s = time.perf_counter() - t0
        T = rho.shape[0]
        rng = np.random.default_rng(0)
        texels = rng.choice(T, size=min(args.baseline_texels, T), replace=False)
        t0 = time.perf_counter()
        base = np.array([baseline_texel(rho[t], var[t], usable[t], geometry.theta_h[t],
                                        geometry.inv4cc[t]) for t in texels])
        base_s = (time.perf_counter() - t0) / len(texels) * T
        truth_model = StafModel.read(capture / "truth" / "model")
        truth = truth_model.evaluate(0.0).reshape(T, 5)  # the first frame is at time 0
        mask = valid[texels]
        project_err = rel_errors(values[texels], truth[texels], mask)
        baseline_err = rel_errors(base, truth[texels], mask)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    ratio = base_s / project_s
    lines = [f"{T} texels x {rho.shape[1]} light/view pairs, one frame "
             f"(observations prepared in {prep:.1f} s, shared by both)",
             f"project : {project_s:8.2f} s for all texels",
             f"baseline: {base_s:8.2f} s for all texels (scipy least_squares per texel, best "
             f"of 3 starts; measured on {len(texels)})   ratio {ratio:.0f}x",
             f"{'':10}{'project median / p95':>26}{'baseline median / p95':>26}"]
    for name in ("Kd", "Ks", "sigma"):
        p, b = project_err[name], baseline_err[name]
        lines.append(f"{name:<10}{p['median']:>15.2%} / {p['p95']:<8.2%}"
                     f"{b['median']:>15.2%} / {b['p95']:.2%}")
    print("\n".join(lines))
    result = json.dumps({"texels": T, "pairs": rho.shape[1], "baseline_texels": len(texels),
                         "project_s": project_s, "baseline_s": base_s, "ratio": ratio,
                         "project": project_err, "baseline": baseline_err}, indent=1)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_brdf.json").write_text(result + "\n")
    (args.out / "bench_brdf.txt").write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out / 'bench_brdf.json'}, {args.out / 'bench_brdf.txt'}")
    if args.json:
        args.json.write_text(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
