"""benchmarks/bench_scale.py --smoke: the large-sample fit benchmark runs.

A 32 x 32 x 8 rusting sample fitted four ways (the in-memory library call, the
baseline; the command from the folder; one- and two-worker local clusters): every
run is timed and its memory sampled, every model is identical to the baseline's,
and each run's time over the baseline's is written and printed.
"""

import json
import math

RUNS = ("memory", "folder", "1", "2")


def test_the_scale_benchmark_runs_in_its_smoke_mode(benchmark_smoke, tmp_path):
    done = benchmark_smoke("bench_scale.py", 300)
    result = json.loads((tmp_path / "bench_scale.json").read_text())
    assert tuple(result) == RUNS
    for run, r in result.items():
        assert math.isfinite(r["wall_s"]) and r["wall_s"] > 0, run
        assert r["max_process_gb"] > 0 and r["peak_gb"]["client"], run
        assert r["identical"] is True, run
        assert math.isfinite(r["time_over_baseline"]) and r["time_over_baseline"] > 0, run
    assert result["memory"]["time_over_baseline"] == 1.0  # the baseline is the memory run
    for run in ("1", "2"):  # the clusters' workers are processes of the tree, measured
        assert len(result[run]["peak_gb"]["worker"]) == int(run), result[run]["peak_gb"]
    table = (tmp_path / "bench_scale.md").read_text()
    assert table.startswith("synthesized 32x32x8 in ")
    for run in RUNS:
        assert f"{run:>7}: {result[run]['time_over_baseline']:.2f}x the baseline's time" in table
        assert f"{run:>7}: " in done.stdout and "identical to first: True" in done.stdout
