"""benchmarks/bench_sigterm.py --smoke: SIGTERM acts at once (issue 37).

Three commands (synth, publish, a Mitsuba render), each run once to its end and once
more sent SIGTERM half-way: the benchmark exits 1 when a run exits other than 0 or 143,
leaves a staging folder, a temporary file or a process of its group behind, or exits
143 with its output there (its seconds are reported, not judged: the full run holds
them to 1 s). The suite checks the report holds what it says it measured.
"""

import json


def test_synth_publish_and_render_stop_on_sigterm_and_leave_nothing(benchmark_smoke,
                                                                    tmp_path):
    benchmark_smoke("bench_sigterm.py", timeout=900)
    result = json.loads((tmp_path / "sigterm.json").read_text())
    assert result["problems"] == []
    assert set(result["commands"]) == {"synth", "publish", "render mitsuba"}
    for name, command in result["commands"].items():
        full, stopped = command["runs"][0], command["runs"][1:]
        assert full["exit"] == 0 and "latency" not in full, (name, full)
        assert len(stopped) == 1 and stopped[0]["exit"] in (0, 143), (name, stopped)
        assert not stopped[0]["orphans"] and not stopped[0]["leftovers"]
    assert "Problems: 0." in (tmp_path / "sigterm.md").read_text()
