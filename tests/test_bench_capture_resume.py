"""benchmarks/bench_capture_resume.py --smoke: the kill-and-resume benchmark runs.

One frame on a damaged line (fault rate 0.01), no geometric calibration (the response
and white units and the frame), two SIGKILLs: the reference is watched and timed, the
killed session resumed to its end, and every file of the two folders compared (the
benchmark exits 1 when any differs other than in a unit's controller record). The
suite checks the record and the report hold what they say was measured.
"""

import json
import math


def test_the_resume_benchmark_runs_in_its_smoke_mode(benchmark_smoke, tmp_path):
    done = benchmark_smoke("bench_capture_resume.py", 300)
    results = json.loads((tmp_path / "resume.json").read_text())
    assert [(r["fault_rate"], r["frames"], r["calibration"]) for r in results] == [
        (0.01, 1, False)]
    result = results[0]
    for key in ("reference_wall_s", "reference_startup_s"):
        assert math.isfinite(result[key]) and result[key] > 0, (key, result[key])
    assert result["reference_startup_s"] < result["reference_wall_s"]
    assert result["reference"]["units"] == result["summary"]["units"] == 3
    assert sum(a["killed"] for a in result["attempts"]) == 2
    for attempt in result["attempts"]:
        assert attempt["delay_s"] >= 0 and attempt["target"], attempt
    c = result["comparison"]
    assert c["files"] > 10
    assert c["missing"] == c["extra"] == c["differ"] == []
    assert c["identical"] + len(c["differ_in_controller_only"]) == c["files"]
    # Only JSON records of a unit's line may differ, and the images never.
    assert all(rel.endswith(".json") for rel in c["differ_in_controller_only"])
    report = (tmp_path / "resume.md").read_text()
    assert "== fault rate 0.01: 1 frames" in report and "kills landed: 2;" in report
    assert f"files: {c['files']}, identical {c['identical']}," in report
    assert report.rstrip().endswith("PASS") and done.stdout.rstrip().endswith("PASS")
