"""benchmarks/bench_synthesize.py --smoke: one small synthesis from this checkout and
from a worktree of the baseline revision, each timed and measured, and judged alike."""

import json
import math


def test_the_synthesize_benchmark_runs_in_its_smoke_mode(benchmark_smoke, require_revision,
                                                         tmp_path):
    require_revision("7ebb809")
    done = benchmark_smoke("bench_synthesize.py", 300)
    result = json.loads((tmp_path / "bench_synthesize.json").read_text())
    assert result["baseline"] == "7ebb809" and result["smoke"]
    (row,) = result["rows"]
    assert (row["input"], row["output"], row["frames"]) == (32, 96, 6)
    for name in ("today", "baseline"):
        measured = row[name]
        assert measured["seconds"] > 0 and measured["peak_rss_mib"] > 50, measured
        for key in ("seam_jump_ratio", "mean_off", "spread_off"):
            assert math.isfinite(measured[key]) and measured[key] >= 0, (name, key)
        published = measured["publish"]  # --smoke publishes too
        assert published["seconds"] > 0 and published["peak_rss_mib"] > 50
        assert published["bytes"] > 96 * 96  # twelve factor textures and the rest
    # Both quilt the same way: seams of the same kind, statistics alike.
    assert abs(row["today"]["seam_jump_ratio"] - row["baseline"]["seam_jump_ratio"]) < 0.5
    assert row["speedup"] == row["baseline"]["seconds"] / row["today"]["seconds"]
    md = (tmp_path / "bench_synthesize.md").read_text()
    assert "32^2 -> 96^2: today" in md and "baseline" in md and md in done.stdout + "\n"
