"""benchmarks/bench_glsl.py --smoke: the GLSL readback benchmark runs (Xvfb, llvmpipe).

A published rusting sample rendered in the lookdev scene at 16 x 16 over 2 times three
ways: GLSL with today's numpy readback, GLSL with the per-pixel baseline readback, and
Mitsuba for scale. Both GLSL paths are timed and give the same pixels, and their ratio
is written and printed.
"""

import json
import math


def test_the_glsl_benchmark_runs_in_its_smoke_mode(benchmark_smoke, tmp_path):
    done = benchmark_smoke("bench_glsl.py", 300)
    result = json.loads((tmp_path / "bench_glsl.json").read_text())
    assert (result["size"], result["frames"]) == (16, 2)
    for key in ("glsl_s", "glsl_command_s", "glsl_per_pixel_s", "glsl_per_pixel_command_s",
                "mitsuba_s", "speedup"):
        assert math.isfinite(result[key]) and result[key] > 0, key
    assert result["same_pixels"] is True
    assert result["speedup"] == result["glsl_per_pixel_s"] / result["glsl_s"]
    line = (tmp_path / "bench_glsl.md").read_text().strip()
    assert line in done.stdout
    assert line.startswith("16x16 lookdev frame, median of 1: GLSL ")
    assert f"(per-pixel readback {result['glsl_per_pixel_s']:.3f} s, " \
           f"{result['speedup']:.1f}x)" in line
    assert line.endswith("same pixels: True")


def test_one_frame_is_refused_before_anything_renders():
    """The first frame is not timed (shader compilation): one frame leaves no median."""
    import subprocess
    import sys
    from pathlib import Path

    bench = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_glsl.py"
    done = subprocess.run([sys.executable, str(bench), "--frames", "1"], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 2 and "--frames must be at least 2" in done.stderr
