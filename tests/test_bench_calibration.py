"""benchmarks/bench_calibration.py --smoke: the real-lens calibration benchmark runs.

64x48 cameras, 16 LEDs, an 8x8 texel sample: the ideal-optics and the real-lens captures
are simulated (the dome on a pseudo-terminal), calibrated (the real one also as
pinholes), their response curves set against OpenCV's Debevec and Robertson, and the
BRDF fitted on all three; the spot finder against OpenCV's centroids. The suite checks
every figure the record names was measured, the project's and OpenCV's alike.
"""

import json
import math


def _positive(value) -> bool:
    return math.isfinite(value) and value > 0


def test_the_calibration_benchmark_runs_in_its_smoke_mode(benchmark_smoke, tmp_path):
    done = benchmark_smoke("bench_calibration.py", 300)
    text = (tmp_path / "bench_calibration.json").read_text()
    assert (tmp_path / "work" / "bench_calibration.json").read_text() == text
    result = json.loads(text)
    spots = result["spot_detection_rms_px"]
    assert set(spots) == {"detect_spot", "cv2.connectedComponentsWithStats", "cv2.moments"}
    assert all(_positive(v) for v in spots.values()), spots
    assert json.dumps(spots) in done.stdout
    assert len(result["smoke_leds"]) == 16
    [run] = result["resolutions"]
    assert run["resolution"] == "64x48"
    assert _positive(run["capture_ideal_s"]) and _positive(run["capture_real_s"])
    responses = run["response_error_max"]
    assert set(responses) == {"fit", "debevec", "robertson"}
    assert all(_positive(v) for v in responses.values()), responses
    calibrations = run["calibration"]
    assert set(calibrations) == {"real", "real_as_pinholes", "ideal"}
    for name, cal in calibrations.items():
        assert cal["leds_located"] == 16, name
        for key in ("rms_reprojection_px", "wand_rms_px", "distortion_error_px_max",
                    "centre_error_mm_max", "centre_error_mm_mean", "led_error_deg_max"):
            assert _positive(cal[key]), (name, key, cal[key])
    # the real lenses move pixels; the ideal ones do not
    assert calibrations["real"]["distortion_moves_px_max"] > 0.1
    assert calibrations["ideal"]["distortion_moves_px_max"] < 1e-6
    assert set(run["brdf"]) == {"ideal", "real", "real_as_pinholes"}
    for name, errors in run["brdf"].items():
        for key in ("Kd", "Ks", "sigma"):
            assert _positive(errors[key]), (name, key, errors[key])
    assert '"resolution": "64x48"' in done.stdout
