"""benchmarks/bench_capture.py --smoke: the capture throughput benchmark runs.

16x12 cameras, 2 frames, 8 LEDs, one Dask worker: the project's session, the
straightforward baseline and the Dask session are each run through the driver, the
pseudo-terminal and the simulated controller, and measured; the ratio is printed and
recorded, the Dask run's EXR files are the in-process run's bytes, and the memory
verdict is recorded (the benchmark exits 1 when it is not bounded).
"""

import json
import math


def test_the_capture_benchmark_runs_in_its_smoke_mode(benchmark_smoke, tmp_path):
    done = benchmark_smoke("bench_capture.py", 300)
    result = json.loads((tmp_path / "capture.json").read_text())
    assert result["smoke"] and result["resolution"] == "16x12"
    sessions = {"project": result["project"], "baseline": result["baseline"],
                "dask": result["dask"], "one": result["memory"]["one"],
                "many": result["memory"]["many"]}
    for name, session in sessions.items():
        assert session["leds"] == 8, name
        # white standard + frames, 16 cameras x 8 LEDs x 2 exposures each
        assert session["images"] == 16 * 8 * 2 * (1 + session["frames"]), (name, session)
        for key in ("wall_s", "images_per_s"):
            assert math.isfinite(session[key]) and session[key] > 0, (name, key, session)
    assert result["memory"]["many"]["frames"] == 2
    for name in ("one", "many"):
        assert result["memory"][name]["peak_traced_mb"] > 0
    assert result["dask"]["same_bytes"] is True
    assert result["memory"]["bounded"] is True
    ratio = result["project"]["images_per_s"] / result["baseline"]["images_per_s"]
    assert math.isclose(result["ratio"], ratio)
    table = (tmp_path / "capture.md").read_text()
    assert f"ratio {ratio:.1f}x" in table and f"ratio {ratio:.1f}x" in done.stdout
    assert "16 cameras x 8 LEDs" in table
    assert "on 1 Dask workers" in table and "same bytes: True" in table
    assert "-> bounded" in table
