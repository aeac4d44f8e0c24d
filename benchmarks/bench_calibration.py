"""Capture with real lenses: calibration and the BRDF fit against the simulator's truth.

Issue 21's "Must show", at 128x96 and 640x480 per camera (``--resolutions``):

* the calibration of a capture whose cameras have real lenses and sensors
  (``sim_dome.Optics``: distortion, vignetting, a compressive response) against
  the simulator's truth: reprojection RMS (all, the wand's spots, the board's
  corners), the largest error of each lens's distortion over its whole frame
  (the pixel minus where a pinhole would image its ray), camera centres, LED
  directions, and each camera's response curve over the used range (the codes
  from 2% of full scale above black to saturation, the scale divided out: a
  bracket measures the response up to a factor);
* OpenCV's ``CalibrateDebevec`` and ``CalibrateRobertson`` on the same
  brackets (8-bit inputs: the 12-bit codes square-root encoded), for the same
  comparison;
* the BRDF fit's median relative errors (Kd, Ks, sigma) on that capture, on a
  capture of the same sample with ideal optics (pinholes, linear sensors: the
  dome before lenses were modelled), and on the real-lens capture calibrated
  as pinholes (its distortion ignored), to show what modelling it is worth.

Each capture is simulated once and kept under ``--work`` (default
``build/bench-calibration``); the output is ``bench_calibration.json`` there, and
in ``--out`` (default ``build/bench-calibration``, the same folder).

``--smoke``: 64x48 only, every fifth upper-hemisphere LED (16: fewer leave no pixel
whose Ks and sigma the fit can call identifiable), 8x8 texels, one white shot, 30
spots for the spot finder, OpenCV's two calibrations on the first 4 cameras only
(they are a third of the time), the captures kept under ``OUT/work`` (not the full
run's, whose cache they would pass for): the same captures (the simulated dome on a
pseudo-terminal), calibrations, comparisons and BRDF fits, in seconds. (Smaller frames
leave OpenCV's Debevec too few pixels for its 200 samples.)
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.capture.calibration import calibrate_capture  # noqa: E402
from pipeline.capture.hdr import ResponseCurve  # noqa: E402
from pipeline.capture.run import run_capture  # noqa: E402
from pipeline.capture.sim_dome import Optics  # noqa: E402
from pipeline.core.capture_folder import CaptureFolder  # noqa: E402
from pipeline.core.geometry import GeometricCalibration, undistort  # noqa: E402
from pipeline.core.staf import StafModel  # noqa: E402
from pipeline.demo import median_rel_error  # noqa: E402
from pipeline.fit.brdf_fit import fit_brdf  # noqa: E402


def distortion_field(camera, step: float = 2.0) -> np.ndarray:
    """``(N, 2)`` the lens's displacement of a grid over the whole frame (pixels)."""
    g = np.stack(np.meshgrid(np.arange(0, camera.width + step / 2, step),
                             np.arange(0, camera.height + step / 2, step)), -1).reshape(-1, 2)
    xy = undistort((g - np.asarray(camera.principal)) / camera.focal_px, camera.distortion)
    return g - (xy * camera.focal_px + np.asarray(camera.principal))


def angle_deg(a, b):
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, -1), -1, 1)))


def response_error(linear: np.ndarray, truth: np.ndarray, black: float, saturation: float):
    """Largest relative error of a recovered inverse response over the used range, its
    scale (not measurable from a bracket) divided out at saturation."""
    codes = np.arange(linear.size)
    used = (codes >= black + 0.02 * (saturation - black)) & (codes <= saturation)
    ratio = (linear[used] - black) / (truth[used] - black)
    return float(np.abs(ratio / ratio[-1] - 1).max())


def opencv_responses(folder: CaptureFolder, cam: int, entry: dict, truth: np.ndarray,
                     black: float, saturation: float) -> dict:
    """OpenCV's two calibrations on camera ``cam``'s bracket, against the truth."""
    import cv2

    images = folder.images("calibration/response", cam)
    exposures = folder.plan["response_exposures_us"]
    frames = np.stack([np.stack([images[f"t{us:08d}.{ch}"] for ch in "RGB"], -1)
                       for us in exposures])
    lit = frames[len(exposures) * 2 // 3].min(-1) > black + 500
    rows, cols = np.nonzero(lit)
    crop = frames[:, rows.min():rows.max() + 1, cols.min():cols.max() + 1]

    def encode(raw):
        return 255.0 * np.sqrt(np.clip(raw, 0, 4095) / 4095.0)

    eight = [np.ascontiguousarray(np.round(encode(f)).astype(np.uint8)) for f in crop]
    times = np.asarray(exposures, np.float32) * 1e-6
    out = {}
    for name, calibrator in (("debevec", cv2.createCalibrateDebevec(samples=200)),
                             ("robertson", cv2.createCalibrateRobertson())):
        crf = calibrator.process(eight, times)[:, 0, :].astype(np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            g = np.log(crf).mean(axis=1)
        ok = np.isfinite(g)
        codes = np.arange(4096.0)
        exposure = np.exp(np.interp(encode(codes), np.arange(256.0)[ok], g[ok]))
        out[name] = response_error(black + exposure, truth, black, saturation)
    return out


def spot_detection(n: int = 300, seed: int = 0) -> dict:
    """The wand's and the mirror ball's spot finder against OpenCV's blob centroids, on
    spots of known centre (a Gaussian PSF of 1 px, integrated over the pixels, peak
    about 200 noise deviations): RMS error in pixels of each."""
    import cv2

    from pipeline.capture.calibration import detect_spot
    from pipeline.capture.camera import render_spots
    from pipeline.core.geometry import PinholeCamera

    pin = PinholeCamera.look_at((0, 0, 1.0), width=40, height=30)
    rng = np.random.default_rng(seed)
    errors = {"detect_spot": [], "cv2.connectedComponentsWithStats": [], "cv2.moments": []}
    for _ in range(n):
        uv = rng.uniform([8, 8], [32, 22])
        image = render_spots(pin, uv[None], 1000.0, 1.0) + rng.normal(0, 0.5, (30, 40))
        errors["detect_spot"].append(np.subtract(detect_spot(image, min_peak=20.0), uv))
        # OpenCV's: the blob above a threshold (its connected component's centroid), and
        # the intensity moments of that blob's pixels.
        mask = (image > 10.0).astype(np.uint8)
        count, labels, _, centroids = cv2.connectedComponentsWithStats(mask)
        biggest = 1 + int(np.argmax(np.bincount(labels.ravel())[1:])) if count > 1 else 0
        errors["cv2.connectedComponentsWithStats"].append(centroids[biggest] + 0.5 - uv)
        m = cv2.moments(np.where(labels == biggest, image, 0.0).astype(np.float32))
        errors["cv2.moments"].append(np.array([m["m10"], m["m01"]]) / m["m00"] + 0.5 - uv)
    return {k: float(np.sqrt(np.mean(np.sum(np.square(v), -1)))) for k, v in errors.items()}


def calibration_figures(capture: Path, distortion: bool = True) -> dict:
    t0 = time.perf_counter()
    cal = calibrate_capture(capture, distortion=distortion)
    seconds = time.perf_counter() - t0
    truth = GeometricCalibration.read(capture / "truth" / "calibration.json")
    field = [float(np.linalg.norm(distortion_field(a) - distortion_field(b), axis=-1).max())
             for a, b in zip(cal.cameras, truth.cameras, strict=True)]
    moved = [float(np.linalg.norm(distortion_field(b), axis=-1).max()) for b in truth.cameras]
    centres = [float(np.linalg.norm(a.center - b.center) * 1e3)
               for a, b in zip(cal.cameras, truth.cameras, strict=True)]
    leds = np.flatnonzero(cal.led_located)
    cams = cal.report["cameras"]
    return {"seconds": round(seconds, 1),
            "rms_reprojection_px": cams["rms_reprojection_px"],
            "wand_rms_px": cams["wand_rms_px"], "board_rms_px": cams["board_rms_px"],
            "distortion_error_px_max": max(field), "distortion_moves_px_max": max(moved),
            "centre_error_mm_max": max(centres), "centre_error_mm_mean": float(np.mean(centres)),
            "led_error_deg_max": float(angle_deg(cal.leds[leds], truth.leds[leds]).max()),
            "leds_located": int(leds.size)}


def brdf_errors(capture: Path) -> dict:
    t0 = time.perf_counter()
    tsv, _ = fit_brdf(capture)
    seconds = time.perf_counter() - t0
    truth = StafModel.read(capture / "truth" / "model").evaluate_frames(tsv.time.times)
    kd, ks, sigma = median_rel_error(tsv.values, truth, tsv.valid)
    return {"seconds": round(seconds, 1), "Kd": kd, "Ks": ks, "sigma": sigma}


def run(resolution: tuple[int, int], work: Path, frames: int, texels: int, seed: int,
        white_shots: int, leds: list[int] | None = None,
        opencv_cameras: int | None = None) -> dict:
    tag = f"{resolution[0]}x{resolution[1]}"
    result = {"resolution": tag}
    captures = {}
    for name, optics in (("ideal", Optics.ideal()), ("real", Optics())):
        out = work / f"{tag}-{name}"
        if not (out / "truth" / "model").is_dir():
            shutil.rmtree(out, ignore_errors=True)
            t0 = time.perf_counter()
            run_capture(out, frames=frames, interval_s=1800.0, sim="drying", seed=seed,
                        texels=texels, resolution=resolution, optics=optics,
                        white_shots=white_shots, leds=leds)
            result[f"capture_{name}_s"] = round(time.perf_counter() - t0, 1)
        captures[name] = out
    real = captures["real"]
    folder = CaptureFolder(real)
    optics = json.loads((real / "truth" / "optics.json").read_text())
    entry = folder.unit("calibration/response")
    responses = []
    for k, (cam_truth, cam) in enumerate(zip(optics["cameras"], folder.camera_indices,
                                             strict=True)):
        sensor = folder.manifest["cameras"][cam]["sensor"]
        black, saturation = float(sensor["black_level"]), float(sensor["saturation"])
        truth = ResponseCurve.knee(cam_truth["response"]["strength"], black).linear
        fitted = ResponseCurve.polynomial(entry["response"][str(cam)]["coefficients"], black,
                                          saturation).linear
        responses.append({"fit": response_error(fitted, truth, black, saturation)})
        if opencv_cameras is None or k < opencv_cameras:
            responses[-1].update(opencv_responses(folder, cam, entry, truth, black, saturation))
    result["response_error_max"] = {key: max(r[key] for r in responses if key in r)
                                    for key in ("fit", "debevec", "robertson")}
    # The real-lens capture calibrated as pinholes is fitted from a copy.
    pinhole = work / f"{tag}-real-as-pinholes"
    shutil.rmtree(pinhole, ignore_errors=True)
    shutil.copytree(real, pinhole)
    result["calibration"] = {"real": calibration_figures(real),
                             "real_as_pinholes": calibration_figures(pinhole, False),
                             "ideal": calibration_figures(captures["ideal"])}
    result["brdf"] = {"ideal": brdf_errors(captures["ideal"]), "real": brdf_errors(real),
                      "real_as_pinholes": brdf_errors(pinhole)}
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--resolutions", default="128x96,640x480")
    parser.add_argument("--frames", type=int, default=1)
    parser.add_argument("--white-shots", type=int, default=2)
    parser.add_argument("--texels", type=int, default=32)
    parser.add_argument("--seed", type=int, default=4)
    parser.add_argument("--work", type=Path)
    parser.add_argument("--out", type=Path, default=ROOT / "build" / "bench-calibration")
    parser.add_argument("--smoke", action="store_true",
                        help="64x48, 16 LEDs, 8x8 texels, one white shot, 30 spots, "
                             "OpenCV on 4 cameras")
    args = parser.parse_args(argv)
    leds, spots, opencv_cameras = None, 300, None
    if args.smoke:
        from pipeline.capture.dome import default_dome

        args.resolutions, args.texels, args.white_shots, spots = "64x48", 8, 1, 30
        opencv_cameras = 4
        leds = [int(i) for i in default_dome().upper_hemisphere_leds()[::5]]
    if args.work is None:
        args.work = args.out / "work" if args.smoke else ROOT / "build" / "bench-calibration"
    args.work.mkdir(parents=True, exist_ok=True)
    args.out.mkdir(parents=True, exist_ok=True)
    results = {"spot_detection_rms_px": spot_detection(spots), "resolutions": []}
    if args.smoke:
        results["smoke_leds"] = leds
    print(json.dumps(results["spot_detection_rms_px"]), flush=True)
    for text in args.resolutions.split(","):
        w, h = (int(v) for v in text.lower().split("x"))
        results["resolutions"].append(run((w, h), args.work, args.frames, args.texels,
                                          args.seed, args.white_shots, leds,
                                          opencv_cameras))
        print(json.dumps(results["resolutions"][-1], indent=1), flush=True)
        for folder in {args.work, args.out}:
            (folder / "bench_calibration.json").write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
