"""benchmarks/bench_staf_command.py --smoke: the whole-command benchmark runs.

One 16 x 16 x 8 rusting stack fitted by ``staf fit staf`` from this checkout and from a
worktree of the baseline revision, cold (an empty numba cache) and warm, once each: both
are timed, the ratios are written and printed, and both fits are compared with each
other and with the synthetic truth. (``--smoke`` leaves out ``compile-kernels`` and the
first fit after it.)
"""

import json
import math

from pipeline.core.params import PARAMETER_NAMES


def _finite(value, positive=True):
    return math.isfinite(value) and (value > 0 if positive else value >= 0)


def test_the_staf_command_benchmark_runs_in_its_smoke_mode(benchmark_smoke, require_revision,
                                                           tmp_path):
    require_revision("cdf9a4f")
    done = benchmark_smoke("bench_staf_command.py", 300)
    result = json.loads((tmp_path / "bench_staf_command.json").read_text())
    assert result["baseline"] == "cdf9a4f"
    (row,) = result["rows"]
    assert (row["size"], row["frames"], row["process"]) == (16, 8, "rusting")
    for name in ("today", "baseline"):
        for kind in ("cold", "warm"):
            assert _finite(row[f"{name}_{kind}_s"]), (name, kind, row)
        errors = row[f"{name}_error_rms"]
        assert set(errors) == set(PARAMETER_NAMES)
        assert all(_finite(v) for v in errors.values()), (name, errors)
    assert row["speedup_warm"] == row["baseline_warm_s"] / row["today_warm_s"]
    assert row["speedup_cold"] == row["baseline_cold_s"] / row["today_cold_s"]
    assert set(row["max_difference"]) == set("ADRO")
    assert all(_finite(v, positive=False) for v in row["max_difference"].values())
    assert set(row["evaluation_difference_rms"]) == set(PARAMETER_NAMES)
    assert all(_finite(v, positive=False) for v in row["evaluation_difference_rms"].values())
    assert "compile_kernels_s" not in row and "today_after_setup_s" not in row
    line = (tmp_path / "bench_staf_command.md").read_text().strip()
    assert line in done.stdout
    assert line.startswith(f"16x16x8: today {row['today_warm_s']:.2f} s warm ")
    assert f"baseline cdf9a4f {row['baseline_warm_s']:.2f} s " in line
    assert f"{row['speedup_warm']:.2f}x warm, {row['speedup_cold']:.2f}x cold" in line
    assert "error against the truth (RMS) today / baseline: " in line
