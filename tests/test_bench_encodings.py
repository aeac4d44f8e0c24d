"""benchmarks/bench_encodings.py --smoke: bytes against display error for a small model,
per budget and lossless, and the published files checked on other tiles."""

import json


def test_the_encodings_benchmark_runs_in_its_smoke_mode(benchmark_smoke, tmp_path):
    done = benchmark_smoke("bench_encodings.py", 300)
    result = json.loads((tmp_path / "bench_encodings.json").read_text())
    assert result["shape"] == [64, 64]
    rows = result["budgets"]
    assert [r["budget"] for r in rows] == [0.5, 2.0]
    for row in rows:  # each budget holds, as publish measured it
        assert 0 < row["p99.9"] <= row["budget"] and row["bytes"] > 0
    # A looser budget never costs bytes; lossless costs the most.
    assert rows[1]["bytes"] <= rows[0]["bytes"] <= result["lossless"]["bytes"]
    published = result["published"]
    assert published["default"]["texture_bytes"] < published["lossless"]["texture_bytes"]
    assert published["default"]["p99.9"] <= 2 * 0.5  # other tiles than the choice's
    assert (tmp_path / "bench_encodings.png").stat().st_size > 10_000
    md = (tmp_path / "bench_encodings.md").read_text()
    assert "lossless (baseline)" in md and md in done.stdout + "\n"
