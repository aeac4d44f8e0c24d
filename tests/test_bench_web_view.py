"""benchmarks/bench_web_view.py --smoke: the browser lookdev benchmark runs.

A 32 x 32 asset served by ``staf view``'s server and opened in headless Chromium: one
page load with its steps, milliseconds a frame of the shaded and the unlit view at
64 x 64, and Storm's seconds a frame of the same view at 64 x 64 as the baseline, with
the ratio of the two written and printed.
"""

import json
import math


def _positive(value) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value) and value > 0


def test_the_web_view_benchmark_runs_in_its_smoke_mode(benchmark_smoke, tmp_path):
    done = benchmark_smoke("bench_web_view.py", 300)
    result = json.loads((tmp_path / "bench_web_view.json").read_text())
    assert result["texels"] == 32
    assert result["views"] > 1
    assert _positive(result["bytes"]["textures"]) and _positive(result["bytes"]["shaders"])
    assert _positive(result["server_prepare_s"]) and _positive(result["read_one_texture_s"])
    (load,) = result["load"]
    for key in ("navigation_s", "page_load_ms", "firstFrameMs"):
        assert _positive(load[key]), key
    assert set(result["frames"]) == {"shaded@64", "Kd@64"}
    for frame in result["frames"].values():
        assert _positive(frame["ms_per_frame"]) and _positive(frame["fps"])
    storm = result["storm_64"]
    assert storm["renderer"].startswith("storm")
    assert len(storm["seconds_per_frame"]) == 3
    assert all(_positive(s) for s in storm["seconds_per_frame"])
    page_ms = result["frames"]["shaded@64"]["ms_per_frame"]
    assert result["storm_over_page"] == round(min(storm["seconds_per_frame"]) * 1000 / page_ms,
                                              2)
    assert _positive(result["storm_over_page"])
    assert '"storm_over_page": ' in done.stdout
