"""benchmarks/bench_cli_help.py --smoke: the start-up benchmark runs.

``staf --help`` from this checkout and from a worktree of the baseline revision, three
times each: both medians and their ratio are written and printed, the help texts are
compared, and the worktree is gone afterwards.
"""

import json
import math
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _worktrees() -> set[str]:
    listed = subprocess.run(["git", "worktree", "list", "--porcelain"], cwd=ROOT,
                            capture_output=True, text=True, check=True).stdout
    return {line.split(" ", 1)[1] for line in listed.splitlines() if line.startswith("worktree ")}


def test_the_cli_help_benchmark_runs_in_its_smoke_mode(benchmark_smoke, require_revision,
                                                       tmp_path):
    require_revision("7ebb809")
    before = _worktrees()
    done = benchmark_smoke("bench_cli_help.py", 120)
    result = json.loads((tmp_path / "cli_help.json").read_text())
    assert (result["baseline"], result["runs"]) == ("7ebb809", 3)
    for name in ("today", "baseline"):
        runs = result[f"{name}_runs_s"]
        assert len(runs) == 3 and all(math.isfinite(s) and s > 0 for s in runs), (name, runs)
        assert result[f"{name}_s"] == sorted(runs)[1]  # the median of three
    assert result["ratio"] == result["baseline_s"] / result["today_s"]
    # The package offers what the module offered (its help says more: what the tool is,
    # the exit statuses).
    assert result["same_commands"] is True and result["same_help"] is False
    assert {"fit", "render", "publish", "view", "demo"} <= set(result["commands"])
    line = (tmp_path / "cli_help.md").read_text().strip()
    assert line in done.stdout
    assert line.startswith(f"staf --help: today {result['today_s']:.3f} s, baseline 7ebb809 "
                           f"{result['baseline_s']:.3f} s ")
    assert f"ratio {result['ratio']:.2f} (baseline / today)" in line
    assert _worktrees() == before  # its worktree removed
