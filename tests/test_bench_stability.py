"""benchmarks/bench_stability.py --smoke: the fit's stability sweep benchmark runs.

The centre's timescale x frames grid and the other axes, one seed, 16 x 16 pixels: the
JSON holds every point scored, the table one row per configuration, and the heat map
is written; ``--compare`` sets an earlier run (here one hand-written point) against it.
"""

import json

from pipeline.fit.stability import CENTRE, sweep_points


def _earlier_run(path):
    """A stability.json of one point, the centre, whose Ks was 2x over its extrapolated
    budget."""
    within = {"frames": 0.5, "frames_budget": 1.0, "extrapolated": 0.5,
              "extrapolated_budget": 1.0, "finite": True}
    parameters = {n: dict(within) for n in ("Kd.R", "Kd.G", "Kd.B", "Ks", "sigma")}
    parameters["Ks"]["extrapolated"] = 2.0
    path.write_text(json.dumps({"rows": [{**CENTRE, "seed": 0, "parameters": parameters}]}))
    return path


def test_the_stability_benchmark_runs_in_its_smoke_mode(benchmark_smoke, tmp_path):
    before = _earlier_run(tmp_path / "before.json")
    done = benchmark_smoke("bench_stability.py", 600, "--compare", str(before))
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
    comparison = (tmp_path / "comparison.md").read_text()
    assert f"| over budget extrapolated, of {5 * len(points)} | 1 |" in comparison
    # the centre's cell carries the earlier 2x; points the earlier run lacks show "-"
    assert "| 15 | - -> " in comparison and "**2.00** -> " in comparison
