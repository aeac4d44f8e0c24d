"""benchmarks/bench_publish.py --smoke: the lean-assets benchmark runs.

One 16 x 16 model (``staf synth``, ``staf fit staf``) published once each from this
checkout and from a ``git worktree`` of the baseline revision: both measured, the
ratios written and printed; and every texture encoding's bytes and evaluation error.
"""

import json
import math

import pytest


def _positive(value) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value) and value > 0


def test_the_publish_benchmark_runs_in_its_smoke_mode(benchmark_smoke, require_revision, tmp_path):
    require_revision("1adc459")
    done = benchmark_smoke("bench_publish.py", 300)
    result = json.loads((tmp_path / "bench_publish.json").read_text())
    assert result["repeats"] == 1
    assert list(result["sizes"]) == ["16"]
    row = result["sizes"]["16"]
    for label in ("today", "baseline"):
        for key in ("seconds", "bytes", "second_publish_adds"):
            assert _positive(row[label][key]), (label, key)
    assert row["ratio_seconds"] == row["baseline"]["seconds"] / row["today"]["seconds"]
    assert row["ratio_bytes"] == row["baseline"]["bytes"] / row["today"]["bytes"]
    assert _positive(row["ratio_seconds"]) and _positive(row["ratio_bytes"])
    *encodings, choose = result["encodings"]
    assert len(encodings) == 10 and _positive(choose["choose_seconds"])
    assert sum(e["encoding"] == "chosen by publish (lossless)" for e in encodings) == 1
    for e in encodings:
        assert _positive(e["bytes"])
        assert all(math.isfinite(v) and 0 <= v < 0.01 for v in e["max_error"].values())
    lossless = next(e for e in encodings if e["encoding"] == "float32" and e["gauge"] == "paper")
    assert max(lossless["max_error"].values()) < 1e-5  # float32 stores the model as fitted
    table = (tmp_path / "bench_publish.md").read_text()
    assert f"{row['ratio_seconds']:.2f}x); version" in table
    assert table.count(" MB  write ") == 10 and "choosing the encodings:" in table
    assert f"{row['ratio_seconds']:.2f}x); version" in done.stdout


def test_a_baseline_revision_missing_from_the_clone_skips_with_its_reason(require_revision):
    with pytest.raises(pytest.skip.Exception, match=r"0{40} is not in this clone"):
        require_revision("0" * 40)
    require_revision("HEAD")  # present: nothing happens
