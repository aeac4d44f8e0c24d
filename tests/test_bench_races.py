"""benchmarks/bench_races.py --smoke: the race harness's fast part (issue 37).

Two rounds of twelve racers (publish, synth, render and trim, three each, into the same
places), delayed at every commit primitive and a share killed, then three rounds with
one racer of each kind killing itself right at its commit points k = 0, 1, 2: nothing
lost, nothing wrong (the benchmark exits 1 otherwise), and every kind ran and was
counted.
"""

import json


def test_racing_publishes_synths_renders_and_trims_lose_nothing(benchmark_smoke, tmp_path):
    benchmark_smoke("bench_races.py", timeout=900)
    result = json.loads((tmp_path / "races.json").read_text())
    assert result["lost"] == [] and result["wrong"] == []
    rounds = result["rounds"] + result["commit_point_rounds"]
    assert result["commit_point_rounds"] == 3
    for kind, totals in result["totals"].items():
        assert totals["runs"] == 3 * rounds and totals["other"] == 0, (kind, totals)
        assert totals["exit0"] + totals["refused"] + totals["killed"] == 3 * rounds
        # Killed at its first commit points (a racer refused early, as a synth that lost
        # its folder to another, makes fewer primitives and is not reached at every k).
        assert 1 <= result["commit_points_killed"][kind] <= 3, result["commit_points_killed"]
        assert totals["killed"] >= result["commit_points_killed"][kind]
    assert result["totals"]["render"]["exit0"] <= rounds  # one per round at most: a claim
    assert result["versions"] >= 1 + result["totals"]["publish"]["exit0"]
    assert "Lost: 0. Wrong: 0." in (tmp_path / "races.md").read_text()
