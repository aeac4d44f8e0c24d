"""benchmarks/bench_storm.py --smoke: the benchmark behind the README's renderer figures runs.

One configuration of each part (the lobe sweep, a fitted asset on the lookdev sphere and
on a hand-written shot, run times, the contact sheet, the bytes): the script works end
to end with every path (Storm library and portable, MaterialX GLSL with the standard
library only, Cycles through Blender's importer and through OSL).
"""

import json


def test_the_renderer_benchmark_runs_in_its_smoke_mode(benchmark_smoke, tmp_path):
    benchmark_smoke("bench_storm.py", timeout=1200)
    result = json.loads((tmp_path / "bench_storm.json").read_text())
    [row] = result["lobe_sweep"]
    paths = ("storm", "storm_portable", "glsl_portable", "cycles", "cycles_osl")
    for key in (*paths, "portable_lobe", "floor", "exact"):
        assert {"mean_ratio", "mean", "p95", "over_25", "pixels"} <= set(row[key]), key
        assert row[key]["pixels"] > 20
    # One uniform tile (sigma 0.2, Ks 1): Storm without the project's files within its
    # lobe's floor, as the goal counts it.
    assert result["sweep_goal"] == {"configurations": 1, "within": 1, "outside": []}
    sample = result["textured"]["drying"]["rows"]
    assert len(sample["sphere"]) == len(sample["shot"]) == 2
    seconds = result["seconds_per_frame"]
    assert {"mitsuba", "storm", "storm_portable", "storm_portable_nearest", "cycles"} \
        <= set(seconds)
    assert seconds["storm"]["to_storm_library"] == 1.0
    assert all(s["to_storm_library"] > 0 for s in seconds.values())
    assert (tmp_path / "contact_sheet.png").stat().st_size > 1000
    size = result["bytes"]["drying"]
    assert 0 < size["preview"] <= size["asset"] / 4  # the fallback: at most a quarter
    assert "ShaderNodeBsdfPrincipled" in result["blender_import"]["materials"]["STAF"]["nodes"]
    assert "Storm portable" in (tmp_path / "table.txt").read_text()
