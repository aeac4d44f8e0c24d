"""benchmarks/bench_mitsuba.py --smoke: the Mitsuba reference renderer benchmark runs.

32 x 32, 3 frames: the time-lapse through ``set_time`` and through ``staf render`` of a
published asset compile no kernel after their first frame (the script exits 1 if they
do), and the error-against-time table has every spp count against the 1024 spp
reference, its RMSE falling as the samples grow.
"""

import json
import math


def test_the_mitsuba_benchmark_runs_in_its_smoke_mode(benchmark_smoke, tmp_path):
    done = benchmark_smoke("bench_mitsuba.py", 300)
    result = json.loads((tmp_path / "mitsuba.json").read_text())
    assert result["size"] == 32 and result["frames"] == 3
    assert len(result["frame_seconds"]) == 3
    assert all(math.isfinite(s) and s > 0 for s in result["frame_seconds"])
    assert result["compiled_after_first"] == 0
    rows = result["rmse"]
    assert [r["spp"] for r in rows] == [4, 16, 64, 256]
    for r in rows:
        assert math.isfinite(r["rmse"]) and r["rmse"] > 0
        assert math.isfinite(r["seconds"]) and r["seconds"] > 0
    # Monte Carlo noise: 64x the samples is well under half the error
    assert rows[-1]["rmse"] < 0.5 * rows[0]["rmse"]
    lookdev = result["lookdev"]
    assert len(lookdev["frame_seconds"]) == 3
    assert all(math.isfinite(s) and s > 0 for s in lookdev["frame_seconds"])
    assert lookdev["compiled_after_first"] == 0
    table = (tmp_path / "mitsuba.md").read_text()
    for r in rows:
        assert f"{r['spp']:>6}{r['seconds']:>10.2f}{r['rmse']:>18.5f}" in table
    assert (tmp_path / "mitsuba_rmse.png").stat().st_size > 5_000
    assert "kernels compiled after the first frame: 0" in done.stdout
    assert "RMSE vs 1024 spp" in done.stdout
