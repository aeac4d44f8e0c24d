"""benchmarks/bench_eq6.py --smoke: the Eq. 6 benchmark (the project's step against
per-pixel scipy Levenberg-Marquardt) runs.

A 32x32 sample of 12 frames, the baseline on 50 pixels per parameter: the JSON holds
both methods' times and RMS for every parameter, the speed ratio and the floors'
verdicts; the table written next to it has a row per parameter and the ratio. Times are
only checked to be measured (finite, positive), never judged.
"""

import json
import math

from pipeline.core.params import PARAMETER_NAMES


def _positive(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


def test_the_eq6_benchmark_runs_in_its_smoke_mode(benchmark_smoke, tmp_path):
    done = benchmark_smoke("bench_eq6.py", 300)
    result = json.loads((tmp_path / "eq6.json").read_text())
    assert result["config"]["size"] == [32, 32] and result["config"]["frames"] == 12
    project, baseline = result["project"], result["baseline"]
    assert set(project["parameters"]) == set(baseline["parameters"]) == set(PARAMETER_NAMES)
    assert baseline["pixels_per_parameter"] == 50
    for name in PARAMETER_NAMES:
        p, b = project["parameters"][name], baseline["parameters"][name]
        for value in (p["solve_s"], p["rms_sample"], p["rms_all"], b["measured_s"],
                      b["full_image_s"], b["rms"]):
            assert _positive(value), name
        # one noise level: both methods fit the same data about as well (1% noise)
        assert p["rms_sample"] < 0.05 and b["rms"] < 0.05, name
    assert _positive(project["full_res_s"]) and _positive(baseline["full_image_s"])
    assert math.isclose(result["speedup"], baseline["full_image_s"] / project["full_res_s"])
    assert set(result["floors"]) == {"full_res_le_10s", "speedup_ge_200x",
                                     "rms_le_1.02x_baseline", "subset_iteration_le_1s",
                                     "peak_memory_le_3x_input"}
    assert _positive(result["memory"]["tracemalloc_peak_bytes"])
    table = (tmp_path / "eq6.txt").read_text()
    for name in (*PARAMETER_NAMES, "all"):
        assert any(line.startswith(f"{name} ") and line.count("|") == 5
                   for line in table.splitlines()), name
    assert f"speed ratio baseline / project: {result['speedup']:.0f}x" in table
    assert table in done.stdout
