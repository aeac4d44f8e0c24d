"""Benchmark: ``staf --help``, the command line's start-up, against a baseline revision
(issue 38, part 4: the CLI as a package).

Usage::

    .venv/bin/python benchmarks/bench_cli_help.py [--runs 21] [--baseline REV]
        [--out DIR] [--smoke]

Times what a user waits for before the first line of help: ``python -m pipeline
--help`` as a new process, from this checkout and from a ``git worktree`` of
``--baseline`` (default 7ebb809, the single-module ``pipeline/cli.py``) in a temporary
folder, run with the same interpreter and ``PYTHONPATH`` pointing at that checkout,
so each one's own code is timed. One untimed run of each first writes its bytecode
caches (a user's second command finds them); then the two alternate, ``--runs``
times each: the medians and their ratio (baseline / today: above 1, today starts
faster). Each checkout is checked to import its own ``pipeline.cli``, and the two
help texts are compared (the package must show what the module showed).

Writes to ``--out`` (default ``build/bench-cli-help``): ``cli_help.json`` (the
baseline, both medians and every run, the ratio, whether the help texts and the commands
they offer are the same)
and ``cli_help.md``, the line printed. The worktree is removed afterwards.

``--smoke``: 3 runs each (``--runs`` unless given): the same processes, checks and
files, in a few seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "7ebb809"
#: What ``staf --help`` should take at most (the issue's budget), said beside the figures.
BUDGET_S = 0.3


def _env(code: Path) -> dict[str, str]:
    # Bytecode caches written and used, as in a user's shell (some sandboxes set
    # PYTHONDONTWRITEBYTECODE, which makes every run compile every module); a fixed
    # width, so both checkouts wrap the help text alike.
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    return {**env, "PYTHONPATH": str(code), "COLUMNS": "100"}


def _help(code: Path) -> tuple[float, str]:
    """Seconds of one ``python -m pipeline --help`` from ``code``, and what it printed."""
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "pipeline", "--help"], cwd=code,
                          env=_env(code), capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"staf --help from {code} failed:\n{done.stderr[-2000:]}")
    return seconds, done.stdout


def _imports_its_own(code: Path) -> None:
    """Refuse a timing of the wrong code: ``pipeline.cli`` must come from ``code`` (not
    from the environment's editable install of this checkout)."""
    done = subprocess.run([sys.executable, "-c", "import pipeline.cli; "
                           "print(pipeline.cli.__file__)"], cwd=code, env=_env(code),
                          capture_output=True, text=True, check=True)
    found = Path(done.stdout.strip()).resolve()
    if not found.is_relative_to(code.resolve()):
        raise SystemExit(f"{code}: python imports pipeline.cli from {found}, not from there")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, help="timed runs of each checkout (default 21)")
    parser.add_argument("--baseline", default=BASELINE)
    parser.add_argument("--out", type=Path, default=Path("build/bench-cli-help"))
    parser.add_argument("--smoke", action="store_true", help="3 runs each (module docstring)")
    args = parser.parse_args(argv)
    if args.runs is None:
        args.runs = 3 if args.smoke else 21
    if args.runs < 1:
        parser.error("--runs: at least 1")
    work = Path(tempfile.mkdtemp(prefix="bench-cli-help-"))
    baseline = work / "baseline"
    subprocess.run(["git", "worktree", "add", "--detach", str(baseline), args.baseline],
                   cwd=ROOT, check=True, capture_output=True)
    try:
        checkouts = {"today": ROOT, "baseline": baseline}
        texts = {}
        for name, code in checkouts.items():
            _imports_its_own(code)
            _, texts[name] = _help(code)  # untimed: writes the bytecode caches
        runs = {name: [] for name in checkouts}
        for _ in range(args.runs):
            for name, code in checkouts.items():  # alternating: the machine's load is shared
                runs[name].append(_help(code)[0])
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(baseline)], cwd=ROOT,
                       capture_output=True)
        shutil.rmtree(work, ignore_errors=True)
    medians = {name: statistics.median(values) for name, values in runs.items()}
    ratio = medians["baseline"] / medians["today"]
    same = texts["today"] == texts["baseline"]
    # The commands offered, whatever the prose around them says.
    commands = {name: re.search(r"\{([a-z,-]+)\}", text)[1] for name, text in texts.items()}
    same_commands = commands["today"] == commands["baseline"]
    line = (f"staf --help: today {medians['today']:.3f} s, baseline {args.baseline} "
            f"{medians['baseline']:.3f} s (medians of {args.runs} runs each, a new process "
            f"each): ratio {ratio:.2f} (baseline / today); today "
            f"{'within' if medians['today'] < BUDGET_S else 'over'} the {BUDGET_S} s budget; "
            f"help text {'the same' if same else 'changed'}, commands "
            f"{'the same' if same_commands else 'DIFFERENT'}")
    print(line, flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "cli_help.json").write_text(json.dumps(
        {"baseline": args.baseline, "runs": args.runs, "today_s": medians["today"],
         "baseline_s": medians["baseline"], "ratio": ratio, "same_help": same,
         "same_commands": same_commands, "commands": commands["today"].split(","),
         "today_runs_s": runs["today"], "baseline_runs_s": runs["baseline"]}, indent=1) + "\n")
    (args.out / "cli_help.md").write_text(line + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
