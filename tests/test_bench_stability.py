"""benchmarks/bench_stability.py --smoke: the fit's stability sweep benchmark runs.

The centre's timescale x frames grid and the other axes, one seed, 16 x 16 pixels: the
JSON holds every point scored, the table one row per configuration, and the heat map
is written.
"""

import json

from pipeline.fit.stability import sweep_points


def test_the_stability_benchmark_runs_in_its_smoke_mode(benchmark_smoke, tmp_path):
    done = benchmark_smoke("bench_stability.py", timeout=600)
    result = json.loads((tmp_path / "stability.json").read_text())
    points = sweep_points(seeds=(0,))
    assert len(result["rows"]) == len(points)
    for row in result["rows"]:
        assert set(row["parameters"]) == {"Kd.R", "Kd.G", "Kd.B", "Ks", "sigma"}
        for p in row["parameters"].values():
            assert p["frames_budget"] > 0 and p["extrapolated_budget"] > 0
    table = (tmp_path / "stability.md").read_text()
    assert table.count("\n| between |") == len({(p.timescale, p.frames, p.share, p.noise)
                                                 for p in points if p.position == "between"})
    assert "## Over budget:" in table
    assert (tmp_path / "stability.png").stat().st_size > 10_000
    assert "fits in" in done.stdout
