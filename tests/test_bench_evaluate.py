"""benchmarks/bench_evaluate.py --smoke: the evaluation kernel timed against NumPy, and
the two bit for bit the same."""

import json


def test_the_evaluate_benchmark_runs_in_its_smoke_mode(benchmark_smoke, tmp_path):
    done = benchmark_smoke("bench_evaluate.py", 120)
    result = json.loads((tmp_path / "bench_evaluate.json").read_text())
    assert result["size"] == 160
    assert [r["time"] for r in result["rows"]] == [-0.25, 0.5, 1.25]
    for row in result["rows"]:
        assert row["identical"] and row["kernel_s"] > 0 and row["numpy_s"] > 0
    md = (tmp_path / "bench_evaluate.md").read_text()
    assert "the baseline" in md and md in done.stdout + "\n"
