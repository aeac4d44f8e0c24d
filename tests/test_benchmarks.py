"""Nothing rots: every script in benchmarks/ has a --smoke mode that the suite runs."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_benchmark_has_a_smoke_test():
    scripts = sorted(p.name for p in (ROOT / "benchmarks").glob("bench_*.py"))
    assert len(scripts) >= 19
    missing = []
    for script in scripts:
        test = ROOT / "tests" / f"test_{script}"
        text = test.read_text() if test.is_file() else ""
        if not re.search(rf"benchmark_smoke\(\s*\"{re.escape(script)}\"", text):
            missing.append(f"{script} (no benchmark_smoke({script!r}, ...) in {test.name})")
        if "--smoke" not in (ROOT / "benchmarks" / script).read_text():
            missing.append(f"{script} (no --smoke option)")
    assert not missing, "benchmarks the suite does not run: " + "; ".join(missing)
