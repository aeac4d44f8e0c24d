"""benchmarks/bench_coherence.py --smoke: the factor-map coherence benchmark runs.

The four synthetic families at 16 x 16, seed 0, 10 frames: each fitted pixel by pixel
and with the coherence step, published, checked in Mitsuba at 4 pixels per texel at
the four times, and its published MIP levels scored.
"""

import json
import math


def test_the_coherence_benchmark_runs_in_its_smoke_mode(benchmark_smoke, tmp_path):
    done = benchmark_smoke("bench_coherence.py", 600)
    rows = json.loads((tmp_path / "bench_coherence.json").read_text())
    assert [r["sample"].split()[0] for r in rows] == ["drying", "decay", "rusting", "charring"]
    for row in rows:
        assert row["size"] == [16, 16] and row["frames"] == 10
        for which in ("before", "after"):
            fit = row[which]
            assert fit["fit_s"] > 0 and math.isfinite(fit["rms"]) and fit["rms"] > 0
            assert len(fit["outside"]) == 4  # t = 0, 0.5, 1, 1.25
            assert all(0.0 <= share <= 1.0 for share in fit["outside"])
            assert fit["negative"] == 0
        # pixel by pixel, charring's Kd extrapolates below 0 at t = 1.25 on a few texels
        # (clamped: black pixels); the coherent maps do not
        assert row["after"]["black"] == 0
        # the coherence step trades a little residual for coherent maps, within its budget
        assert 0.9 < row["rms_ratio"] < 1.5
        levels = [m["shape"] for m in row["mips"]]
        assert levels and levels[0] == [8, 8]
        assert all(m["fitted_rms"] >= 0 and math.isfinite(m["box_rms"]) for m in row["mips"])
    table = (tmp_path / "table.txt").read_text()
    assert "worst share outside" in table and "MIP levels" in table
    assert "drying s0 16" in done.stdout
