"""benchmarks/bench_brdf.py --smoke: the one-frame BRDF fit benchmark (the project's
estimator against per-texel scipy least squares) runs.

8x8 texels seen by 48x36 cameras, the baseline on 16 of them: the JSON holds both
methods' times, their ratio, and the relative errors of Kd, Ks and sigma against the
simulator's truth for each; the table written next to it has a row per parameter and
the ratio. Times are only checked to be measured (finite, positive), never judged.
"""

import json
import math


def _positive(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


def test_the_brdf_benchmark_runs_in_its_smoke_mode(benchmark_smoke, tmp_path):
    done = benchmark_smoke("bench_brdf.py", 300)
    result = json.loads((tmp_path / "bench_brdf.json").read_text())
    assert result["texels"] == 64 and result["baseline_texels"] == 16
    assert result["pairs"] > 100  # every camera x every LED above the sample, resampled
    assert _positive(result["project_s"]) and _positive(result["baseline_s"])
    assert math.isclose(result["ratio"], result["baseline_s"] / result["project_s"])
    for method in ("project", "baseline"):
        assert set(result[method]) == {"Kd", "Ks", "sigma"}
        for name, err in result[method].items():
            assert math.isfinite(err["median"]) and math.isfinite(err["p95"]), (method, name)
            # nominal cameras on a 48x36 image: rough, but a fit, not noise
            assert 0 <= err["median"] <= err["p95"] < 1, (method, name)
    table = (tmp_path / "bench_brdf.txt").read_text()
    assert f"ratio {result['ratio']:.0f}x" in table
    assert "measured on 16" in table
    for name in ("Kd", "Ks", "sigma"):
        assert any(line.startswith(f"{name} ") and line.count("%") == 4
                   for line in table.splitlines()), name
    assert table in done.stdout
