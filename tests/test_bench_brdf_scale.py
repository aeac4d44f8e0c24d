"""benchmarks/bench_brdf_scale.py --smoke: the BRDF fit's scale benchmark (this checkout
against the baseline revision, each fit in its own process) runs.

One 8x8-texel capture of one frame seen by 48x36 cameras, fitted once from this checkout
and once from a ``git worktree`` of the baseline, then the estimator's knobs on it: the
JSON holds both fits' times, peak memory and errors against the truth, how the two fits
differ and the frame-time ratio, and a row per knob; the table written next to it is
what the run printed. Times are only checked to be measured, never judged.
"""

import json
import math


def _positive(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


def _finite_errors(errors, names=("Kd", "Ks", "sigma")) -> bool:
    return all(math.isfinite(errors[n]["median"]) and math.isfinite(errors[n]["p95"])
               for n in names)


def test_the_brdf_scale_benchmark_runs_in_its_smoke_mode(benchmark_smoke, require_revision,
                                                         tmp_path):
    require_revision("7872972")
    done = benchmark_smoke("bench_brdf_scale.py", 300)
    result = json.loads((tmp_path / "bench_brdf_scale.json").read_text())
    assert result["baseline"] and result["paper"] == []  # the revision measured against
    [row] = result["sizes"]
    assert (row["texels"], row["frames"]) == (8, 1)
    for code in ("today", "baseline"):
        run = row[code]
        for key in ("wall_s", "setup_s", "frame_s", "ms_per_texel_frame", "peak_rss_mb"):
            assert _positive(run[key]), (code, key)
        assert _finite_errors(run["errors"]), code
    # the same estimator, before and after its speed-ups: the same fit
    assert row["same_valid"] and row["max_rel_difference"] < 1e-3
    assert math.isclose(row["speedup_frame"],
                        row["baseline"]["frame_s"] / row["today"]["frame_s"])
    knobs = result["knobs"]
    assert [(k["sigma_steps"], k["light_stride"]) for k in knobs] == [
        (9, 1), (17, 1), (33, 1), (65, 1), (33, 2), (33, 4), (17, 2)]
    full = knobs[0]["pairs"]
    for k in knobs:
        assert k["pairs"] * k["light_stride"] == full  # every k-th of each camera's 80
        assert _positive(k["estimate_s"]) and _positive(k["ms_per_texel"])
        assert 0 < k["determined"] <= 1
        assert _finite_errors(k["errors"], ("Kd",) if k["light_stride"] > 1 else
                              ("Kd", "Ks", "sigma"))
    table = (tmp_path / "bench_brdf_scale.txt").read_text()
    assert f"{row['speedup_frame']:.2f}x" in table and "8x8 texels: frame" in table
    assert table.count("  sigma_steps") == len(knobs)
    assert table in done.stdout
