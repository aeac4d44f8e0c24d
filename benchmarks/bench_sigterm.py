"""Benchmark: how fast every command acts on SIGTERM, in every phase (issue 37).

Usage::

    .venv/bin/python benchmarks/bench_sigterm.py [--out DIR] [--points N] [--smoke]

A farm stops a job with SIGTERM and, a grace period later, SIGKILL; a job that takes
longer than the grace period to stop is killed half-done. Each command below runs
once to its end (its duration D), then ``--points`` times more, each sent SIGTERM at
``(k + 0.5) / N`` of D, so that the signals land in every phase (the phase is the last
progress line the run had printed). Per run:

- **latency**: seconds from the signal to the process's exit (baseline: the 1 s goal);
- **exit**: 143 ("nothing was changed") or 0 (it had committed outputs, and names them);
- **orphans**: processes of its process group still alive after it exited (workers);
- **leftovers**: staging folders or temporary files it left in the work folder;
- **output**: an exit-143 run's output must not exist (a publish: no new version),
  unless it names what it kept (a capture's complete units, a demo's capture).

The commands: ``demo`` (capture, calibration, the BRDF and STAF fits, report, render),
``capture``, ``synth``, ``fit staf``, ``publish``, ``render`` (Mitsuba and Storm),
``trim``, ``package`` and ``edit synthesize``. Writes ``sigterm.json`` and
``sigterm.md`` (a table per command: runs, the largest and median latency, the
phases reached) to ``--out`` (default ``build/bench-sigterm``); exit 1 when a run
exceeded ``--limit`` seconds (default 1) or broke a rule above. ``--smoke``: three
quick commands, one signal each, the rules checked but the seconds only reported (the
suite runs it).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

from bench_races import dead_leftovers, write_shot  # the same shot, the same check

#: Seconds a stopped process may take to exit before it is SIGKILLed and counted hung.
GRACE_S = 60.0


def commands(work: Path, smoke: bool) -> dict[str, callable]:
    """``{name: argv(k)}``: each command line, its output named by the run ``k``."""
    v001 = work / "assets" / "rock" / "v001"
    everything = {
        "capture": lambda k: ["capture", "--sim", "rusting", "--frames", "8", "--interval",
                              "3600", "--out", work / f"capture{k}"],
        "synth": lambda k: ["synth", "--size", "192", "--frames", "24", "--out",
                            work / f"synth{k}"],
        "fit staf": lambda k: ["fit", "staf", work / "tsv", "--out", work / f"fit{k}"],
        "publish": lambda k: ["publish", work / "model", "--name", "rock", "--root",
                              work / "assets"],
        "render mitsuba": lambda k: ["render", v001, "--time", "0.5", "--res", "320x240",
                                     "--spp", "128", "--out", work / f"mitsuba{k}"],
        "render storm": lambda k: ["render", v001, "--renderer", "storm", "--frames",
                                   "0:1:0.125", "--res", "320x240", "--out",
                                   work / f"storm{k}"],
        "trim": lambda k: ["trim", v001, "--scene", work / f"shot{k}.usda"],
        "package": lambda k: ["package", v001, "--out", work / f"rock{k}.usdz"],
        "edit synthesize": lambda k: ["edit", "synthesize", work / "model", "--size",
                                      "256x256", "--out", work / f"quilt{k}"],
        "demo": lambda k: ["demo", "--out", work / f"demo{k}"],
    }
    if smoke:
        return {k: everything[k] for k in ("synth", "publish", "render mitsuba")}
    return everything


def _setup(work: Path, smoke: bool) -> None:
    from pipeline.core.synthetic import make_truth

    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    size = 32 if smoke else 128
    make_truth("rusting", (size, size), seed=1).write(work / "model")
    for step in (["synth", "--size", str(2 * size), "--frames", "30", "--out", work / "tsv"],
                 ["publish", work / "model", "--name", "rock", "--root", work / "assets"]):
        done = _staf(*step)
        if done.returncode:
            raise SystemExit(f"set-up: staf {step[0]} failed: {done.stderr[-2000:]}")


def _staf(*argv) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pipeline", *map(str, argv)],
                          capture_output=True, text=True, timeout=1800)


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def _versions(work: Path) -> int:
    return len(list((work / "assets" / "rock").glob("v[0-9][0-9][0-9]")))


def _output(argv, work: Path) -> Path | None:
    """The run's ``--out`` (``trim``: its shot stream; ``publish``: the asset folder)."""
    argv = [str(a) for a in argv]
    if "--out" in argv:
        return Path(argv[argv.index("--out") + 1])
    if argv[0] == "trim":
        return work / "assets" / "rock" / "shots" / Path(argv[argv.index("--scene") + 1]).stem
    return work / "assets" / "rock" if argv[0] == "publish" else None


def _made(work: Path, argv) -> str:
    """What the run had made by now, for a command that prints no progress (none does
    without a terminal): its output's entries, or its working names beside it."""
    out = _output(argv, work)
    if out is None:
        return "(no output named)"
    if out.is_dir():
        names = sorted(p.name for p in out.iterdir())
    else:
        names = sorted(p.name for p in out.parent.glob(f".{out.name}*")) if \
            out.parent.is_dir() else []
    shown = sorted({"(its staging folder)" if ".staging-" in n else
                    "(a temporary file)" if ".tmp-" in n else n for n in names})
    return "made: " + (", ".join(shown[-5:]) if shown else "nothing yet")


def run_once(argv, work: Path, stop_after: float | None) -> dict:
    """Run ``staf ARGV`` in its own process group; SIGTERM it ``stop_after`` seconds in
    (None: let it finish)."""
    log = work / ".run-stderr.txt"
    versions = _versions(work)
    with open(log, "w+") as stderr:
        proc = subprocess.Popen([sys.executable, "-m", "pipeline", *map(str, argv)],
                                stdout=subprocess.DEVNULL, stderr=stderr, text=True,
                                start_new_session=True)
        start = time.monotonic()
        try:
            proc.wait(stop_after)
            signalled = None
        except subprocess.TimeoutExpired:
            signalled = time.monotonic()
            printed = log.stat().st_size  # the progress it had printed: its phase
            made = _made(work, argv)  # else what its output held by then
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(GRACE_S)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        end = time.monotonic()
        orphans = _group_alive(proc.pid)
        if orphans:
            os.killpg(proc.pid, signal.SIGKILL)
        stderr.seek(0)
        text = stderr.read()
    out = {"argv": [str(a) for a in argv], "seconds": round(end - start, 3),
           "exit": proc.returncode, "orphans": orphans,
           "leftovers": sorted(dead_leftovers(work, alive=set()))}
    if signalled is not None:
        before = [line for line in text[:printed].splitlines() if line.strip()]
        out.update(signalled_at=round(signalled - start, 3),
                   latency=round(end - signalled, 3),
                   phase=(before[-1][:120] if before else made),
                   last_line=(text.strip().splitlines() or [""])[-1][:300])
        # Exit 143 says "nothing was changed", or names the outputs it committed and
        # kept (a capture's units): anything else there is a half-done output.
        target = Path(argv[argv.index("--out") + 1]) if "--out" in argv else None
        named = out["last_line"].startswith("staf: interrupted after")
        if proc.returncode == 143 and not named and target is not None and target.exists():
            out["problem"] = f"exit 143, nothing kept named, and {target.name} exists"
        if proc.returncode == 143 and not named and _versions(work) != versions:
            out["problem"] = "exit 143, nothing kept named, and a new version exists"
    return out


def _problems(run: dict, limit: float) -> list[str]:
    out = []
    if "latency" in run:
        if limit is not None and run["latency"] > limit:
            out.append(f"stopped {run['latency']:.2f} s after SIGTERM (in: {run['phase']})")
        # -15: the signal's default action, before Python had installed its handler
        # (its first ~0.1 s): nothing was made yet.
        if run["exit"] not in (0, 143) and not (run["exit"] == -signal.SIGTERM
                                                 and run["phase"] == "made: nothing yet"):
            out.append(f"exit {run['exit']} after SIGTERM: {run['last_line']}")
    elif run["exit"] != 0:
        out.append(f"exit {run['exit']} without a signal: {run.get('last_line', '')}")
    if run["orphans"]:
        out.append("left processes of its group running")
    if run["leftovers"]:
        out.append(f"left {run['leftovers'][:3]}")
    if "problem" in run:
        out.append(run["problem"])
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("build/bench-sigterm"))
    parser.add_argument("--points", type=int, default=6,
                        help="signals per command, spread over its run (default 6)")
    parser.add_argument("--limit", type=float, default=1.0,
                        help="most seconds from SIGTERM to exit (default 1)")
    parser.add_argument("--only", action="append", default=None,
                        help="this command only (repeatable; e.g. 'render mitsuba')")
    parser.add_argument("--smoke", action="store_true",
                        help="three quick commands, one signal each (seconds)")
    args = parser.parse_args(argv)
    points = 1 if args.smoke else args.points
    args.out.mkdir(parents=True, exist_ok=True)
    work = (args.out / "work").resolve()
    _setup(work, args.smoke)
    results, problems = {}, []
    chosen = commands(work, args.smoke)
    if args.only:
        unknown = set(args.only) - set(commands(work, False))
        if unknown:
            parser.error(f"--only: no command {sorted(unknown)}")
        chosen = {n: m for n, m in commands(work, False).items() if n in args.only}
    for name, make in chosen.items():
        write_shot(work / "shot0.usda", work / "assets" / "rock" / "rock.usda")
        full = run_once(make(0), work, None)
        runs = [full]
        for k in range(points):
            write_shot(work / f"shot{k + 1}.usda", work / "assets" / "rock" / "rock.usda")
            runs.append(run_once(make(k + 1), work, (k + 0.5) / points * full["seconds"]))
            print(f"  {name}: SIGTERM at {runs[-1].get('signalled_at')} s, in "
                  f"{runs[-1].get('phase')!r}: exit {runs[-1]['exit']} after "
                  f"{runs[-1].get('latency')} s", flush=True)
        for run in runs:
            # The smoke run (the suite's) reports the seconds but does not judge them:
            # tests assert behaviour, never wall time.
            problems += [f"{name}: {p}" for p in
                         _problems(run, None if args.smoke else args.limit)]
        stopped = [r for r in runs if "latency" in r]
        results[name] = {"seconds": full["seconds"], "runs": runs,
                         "latency_max": max((r["latency"] for r in stopped), default=None),
                         "latency_median": round(statistics.median(r["latency"]
                                                                   for r in stopped), 3)
                         if stopped else None}
        print(f"{name}: {full['seconds']:.1f} s; stopped in at most "
              f"{results[name]['latency_max']} s", flush=True)
    summary = {"limit_s": args.limit, "points": points, "commands": results,
               "problems": problems}
    (args.out / "sigterm.json").write_text(json.dumps(summary, indent=1) + "\n")
    lines = [f"# SIGTERM: {points} signal(s) per command, spread over its run; goal: exit "
             f"within {args.limit:g} s", "",
             "| command | run (s) | stopped | latency max (s) | median (s) | phases signalled |",
             "|---|---|---|---|---|---|"]
    for name, r in results.items():
        stopped = [x for x in r["runs"] if "latency" in x]
        phases = "; ".join(sorted({x["phase"][:40] for x in stopped}))
        lines.append(f"| {name} | {r['seconds']:.1f} | {len(stopped)} | "
                     f"{r['latency_max']} | {r['latency_median']} | {phases} |")
    lines += ["", f"Problems: {len(problems)}."] + [f"- {p}" for p in problems]
    (args.out / "sigterm.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 1 if problems else 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
