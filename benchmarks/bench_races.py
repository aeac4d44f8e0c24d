"""Benchmark: the race harness (issue 37). Runs race into the same outputs, are delayed
at their commit points and killed there; nothing may be lost or wrong.

Usage::

    .venv/bin/python benchmarks/bench_races.py [--out DIR] [--rounds N] [--smoke]

Every round starts, at once, ``RACERS`` processes of each kind into the same places:

- ``publish``: the same model as the same asset (``ROOT/rock``);
- ``synth``: a sample into one new ``--out`` (each its own seed, no ``--overwrite``);
- ``render``: a shot of the asset into one new ``--out`` (Mitsuba, 8 x 8, 1 spp);
- ``trim``: the asset's v001 for one shot (its stream ``ROOT/rock/shots/sh010``).

Each process runs the real ``staf`` entry point with a delay of 0 to ``--delay`` ms
(drawn per call) before each commit primitive (``os.rename``, ``os.replace``,
``os.link``, ``os.mkdir`` and ``renameat2``), and a share of them is sent SIGKILL
at a random moment. Then the commit-point rounds: in round k, the first racer of each
kind kills itself (SIGKILL) right after its k-th commit primitive (k = 0: before the
first), for every k until no racer reaches its k-th, so that a run has been killed at
each of its commit points. After each round, a clean run of each kind into the same places
(sweeping what the killed ones left), and the checks:

- **lost**: an exit-0 run whose output is not there, or not whole (a publish's
  version missing or failing ``verify``, a synth's folder holding another seed's
  sample, a render whose ``render.json`` names frames that are not its own);
- **wrong**: two exit-0 runs for one output without ``--overwrite``; a latest pointer
  not on the highest version once no run was killed between its version and its
  pointer (``verify --repair`` must then mend it); a staging folder or temporary
  file of a dead run left after the clean run; a version failing ``verify``.

Writes ``races.json`` and ``races.md`` (counts per kind: runs, exit 0, refused,
killed, versions, lost, wrong; the commit points reached per kind) to ``--out``
(default ``build/bench-races``); exit 1 when anything was lost or wrong. ``--smoke``:
2 random rounds and the commit-point rounds k = 0, 1, 2 (the suite runs it).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

RACERS = 3
KINDS = ("publish", "synth", "render", "trim")

#: The wrapper every racer runs in: the real command, with a random delay before each
#: commit primitive (what a slow disk or a descheduled process does there), and SIGKILL
#: right after its KILL_AFTER-th (0: before the first; -1: never).
DELAYED = """
import os, random, signal, sys, time
from pipeline.core import folders
seed, delay_ms, kill_after, *argv = sys.argv[1:]
rng, kill_after, calls = random.Random(int(seed)), int(kill_after), [0]
def delayed(fn):
    def call(*args, **kwargs):
        time.sleep(rng.uniform(0, float(delay_ms)) / 1000)
        if kill_after == 0:
            os.kill(os.getpid(), signal.SIGKILL)
        try:
            return fn(*args, **kwargs)
        finally:
            calls[0] += 1
            if calls[0] == kill_after:
                os.kill(os.getpid(), signal.SIGKILL)
    return call
for name in ("rename", "replace", "link", "mkdir"):
    setattr(os, name, delayed(getattr(os, name)))
if folders._renameat2 is not None:
    folders._renameat2 = delayed(folders._renameat2)
from pipeline.cli import main
sys.exit(main(argv))
"""


def write_shot(path: Path, pointer: Path) -> Path:
    """A shot written by hand, as a TD would: the asset by its latest pointer, its
    ``inputs:staf:time`` animated over frames 1-2, a camera and a sun."""
    path.write_text(f"""#usda 1.0
(
    defaultPrim = "World"
    startTimeCode = 1
    endTimeCode = 2
    upAxis = "Y"
    metersPerUnit = 1
)

def Xform "World"
{{
    def "Rock" (
        prepend references = @{pointer}@
    )
    {{
        over "mtl"
        {{
            over "STAF"
            {{
                float inputs:staf:time.timeSamples = {{ 1: 0.25, 2: 0.75 }}
            }}
        }}
    }}
    def Camera "cam"
    {{
        double3 xformOp:translate = (0, 0, 3)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }}
    def DistantLight "sun"
    {{
        float inputs:intensity = 1
        bool inputs:normalize = true
    }}
}}
""")
    return path


def _argv(kind: str, work: Path, round_: int, i: int) -> list[str]:
    root = work / "assets"
    return {"publish": ["publish", str(work / "model"), "--name", "rock", "--root", str(root)],
            "synth": ["synth", "--size", "24", "--frames", "4", "--seed", str(1000 * round_ + i),
                      "--out", str(work / f"synth{round_}")],
            "render": ["render", str(work / "shot.usda"), "--out", str(work / f"render{round_}"),
                       "--res", "8x8", "--spp", "1", "--json"],
            "trim": ["trim", str(root / "rock" / "v001"), "--scene", str(work / "sh010.usda"),
                     "--resolution", "4", "--json"]}[kind]


def _start(kind, work, round_, i, delay_ms, rng, kill_after=-1):
    argv = _argv(kind, work, round_, i)
    proc = subprocess.Popen([sys.executable, "-c", DELAYED, str(rng.randrange(1 << 30)),
                             str(delay_ms), str(kill_after), *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    return {"kind": kind, "index": i, "proc": proc, "argv": argv}


def _staf(*argv) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pipeline", *map(str, argv)],
                          capture_output=True, text=True, timeout=600)


def dead_leftovers(folder: Path, alive: set[int]) -> list[str]:
    """Staging folders and temporary files of processes that are gone."""
    out = []
    for item in folder.rglob(".*"):
        if ".staging-" in item.name or ".tmp-" in item.name or ".old-" in item.name:
            pid = item.name.split("-")[-2] if item.name.count("-") >= 2 else ""
            if not pid.isdigit() or int(pid) not in alive:
                out.append(str(item.relative_to(folder)))
    return out


def run_round(work: Path, round_: int, rng: random.Random, delay_ms: float,
              kill_share: float, kill_after: int = -1) -> dict:
    """One round; ``kill_after`` >= 0: the first racer of each kind kills itself at that
    commit point (:data:`DELAYED`) and none is killed at random."""
    from pipeline.core.errors import InputError
    from pipeline.core.tsv import TsvBrdf
    from pipeline.publish.asset import latest_version, verify, versions

    racers = [_start(kind, work, round_, i, delay_ms, rng, kill_after if i == 0 else -1)
              for i in range(RACERS) for kind in KINDS]
    doomed = [r for r in racers if kill_after < 0 and rng.random() < kill_share]
    deadline = {id(r): time.monotonic() + rng.uniform(0.3, 6.0) for r in doomed}
    while any(r["proc"].poll() is None for r in racers):
        now = time.monotonic()
        for r in doomed:
            if r["proc"].poll() is None and now >= deadline[id(r)]:
                r["proc"].send_signal(signal.SIGKILL)
        time.sleep(0.02)
    for r in racers:
        r["stdout"], r["stderr"] = r["proc"].communicate()
        r["code"] = r["proc"].returncode
    problems = {"lost": [], "wrong": []}
    counts = {kind: {"runs": 0, "exit0": 0, "refused": 0, "killed": 0, "other": 0}
              for kind in KINDS}
    for r in racers:
        c = counts[r["kind"]]
        c["runs"] += 1
        c["exit0" if r["code"] == 0 else "killed" if r["code"] == -9 else
          "refused" if r["code"] == 1 else "other"] += 1
        if r["code"] not in (0, 1, -9):
            problems["wrong"].append(f"{r['kind']} {r['index']}: exit {r['code']}: "
                                     f"{r['stderr'][-300:]}")
    stream = work / "assets" / "rock"
    # publish: every exit-0 version there and whole.
    for r in racers:
        if r["kind"] == "publish" and r["code"] == 0:
            entry = Path(r["stdout"].strip().splitlines()[-1])
            try:
                verify(entry.parent)
            except InputError as exc:
                problems["lost"].append(f"publish {r['index']}: {entry}: {exc}")
    killed_publishes = [r for r in racers if r["kind"] == "publish" and r["code"] == -9]
    if versions(stream) and latest_version(stream) != max(versions(stream)):
        if not killed_publishes:
            problems["wrong"].append(f"latest on v{latest_version(stream)} of "
                                     f"{versions(stream)} with no publish killed")
        mended = _staf("verify", stream, "--repair")
        if mended.returncode or latest_version(stream) != max(versions(stream)):
            problems["wrong"].append(f"verify --repair did not mend latest: {mended.stderr}")
    # synth and render: at most one exit 0 per output, and its output the one there.
    for kind, out in (("synth", work / f"synth{round_}"), ("render", work / f"render{round_}")):
        winners = [r for r in racers if r["kind"] == kind and r["code"] == 0]
        if len(winners) > 1:
            problems["wrong"].append(f"{kind}: {len(winners)} runs exit 0 into {out.name}")
        if winners and kind == "synth":
            seed = TsvBrdf.read(out).metadata.get("seed")
            mine = int(winners[0]["argv"][winners[0]["argv"].index("--seed") + 1])
            if seed != mine:
                problems["lost"].append(f"synth {winners[0]['index']}: exit 0, but "
                                        f"{out.name} holds seed {seed}, not {mine}")
        if winners and kind == "render":
            report = json.loads(winners[0]["stdout"])
            on_disk = json.loads((out / "render.json").read_text())
            if on_disk != report or not all((out / f["file"]).is_file()
                                            for f in on_disk["frames"]):
                problems["lost"].append(f"render {winners[0]['index']}: {out.name} is not "
                                        "the render that exited 0")
    # trim: every exit-0 version there and whole.
    for r in racers:
        if r["kind"] == "trim" and r["code"] == 0:
            entry = Path(json.loads(r["stdout"])["entry"])
            try:
                verify(entry.parent)
            except InputError as exc:
                problems["lost"].append(f"trim {r['index']}: {entry}: {exc}")
    # A clean run of each kind into the same places sweeps what the killed ones left.
    clean = [_staf(*_argv("publish", work, round_, 99)),
             _staf(*_argv("trim", work, round_, 99)),
             _staf("synth", "--size", "8", "--frames", "2", "--out", work / f"synth{round_}",
                   "--overwrite"),
             _staf(*_argv("render", work, round_, 99), "--overwrite")]
    for done in clean:
        if done.returncode:
            problems["wrong"].append(f"clean run failed: {done.stderr[-300:]}")
    leftovers = dead_leftovers(work, alive=set())
    if leftovers:
        problems["wrong"].append(f"left by dead runs: {leftovers[:3]}")
    for v in versions(stream):
        try:
            verify(stream / f"v{v:03d}")
        except InputError as exc:
            problems["wrong"].append(f"v{v:03d}: {exc}")
    reached = {r["kind"]: r["code"] == -9 for r in racers if r["index"] == 0}
    return {"round": round_, "kill_after": kill_after, "counts": counts,
            "versions": len(versions(stream)), "reached": reached, **problems}


def _setup(work: Path) -> None:
    from pipeline.core.synthetic import make_truth

    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    make_truth("charring", (8, 8), seed=3).write(work / "model")
    first = _staf("publish", work / "model", "--name", "rock", "--root", work / "assets")
    assert first.returncode == 0, first.stderr
    pointer = work / "assets" / "rock" / "rock.usda"
    write_shot(work / "shot.usda", pointer)
    write_shot(work / "sh010.usda", pointer)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("build/bench-races"))
    parser.add_argument("--rounds", type=int, default=84,
                        help="rounds of 12 racers (default 84: 1008 runs)")
    parser.add_argument("--delay", type=float, default=50.0,
                        help="most milliseconds before each commit primitive (default 50)")
    parser.add_argument("--kill-share", type=float, default=0.3,
                        help="share of racers sent SIGKILL (default 0.3)")
    parser.add_argument("--max-commit-points", type=int, default=100,
                        help="last commit point + 1 (default 100; a publish makes 67)")
    parser.add_argument("--commit-points-from", type=int, default=0,
                        help="first commit point (default 0)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--smoke", action="store_true",
                        help="2 rounds and 3 commit-point rounds (a minute or two)")
    args = parser.parse_args(argv)
    rounds = 2 if args.smoke else args.rounds
    rng = random.Random(args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    work = args.out / "work"
    _setup(work)
    t0 = time.perf_counter()
    results = [run_round(work, r, rng, args.delay, args.kill_share) for r in range(rounds)]
    # Killed at each commit point in turn, until no first racer reaches the k-th.
    points = {kind: 0 for kind in KINDS}
    for k in range(args.commit_points_from, 3 if args.smoke else args.max_commit_points):
        result = run_round(work, len(results), rng, args.delay, 0.0, kill_after=k)
        results.append(result)
        for kind, reached in result["reached"].items():
            points[kind] += reached
        if not any(result["reached"].values()):
            break
    seconds = time.perf_counter() - t0
    totals = {kind: {key: sum(r["counts"][kind][key] for r in results)
                     for key in ("runs", "exit0", "refused", "killed", "other")}
              for kind in KINDS}
    lost = [p for r in results for p in r["lost"]]
    wrong = [p for r in results for p in r["wrong"]]
    summary = {"rounds": rounds, "commit_point_rounds": len(results) - rounds,
               "racers_per_round": RACERS * len(KINDS),
               "delay_ms": args.delay, "kill_share": args.kill_share, "seconds": seconds,
               "totals": totals, "commit_points_killed": points,
               "versions": results[-1]["versions"], "lost": lost,
               "wrong": wrong, "rounds_detail": results}
    (args.out / "races.json").write_text(json.dumps(summary, indent=1) + "\n")
    lines = [f"# Race harness: {rounds} rounds x {RACERS * len(KINDS)} racers, delay 0-"
             f"{args.delay:g} ms at each commit primitive, {args.kill_share:.0%} killed; then "
             f"{len(results) - rounds} commit-point rounds",
             "", "| kind | runs | exit 0 | refused | killed | other |", "|---|---|---|---|---|---|"]
    for kind, t in totals.items():
        lines.append(f"| {kind} | {t['runs']} | {t['exit0']} | {t['refused']} | "
                     f"{t['killed']} | {t['other']} |")
    lines += ["", "Commit points a run was killed at (after its k-th commit primitive, k "
                  "from 0): " + ", ".join(f"{kind} {n}" for kind, n in points.items()) + "."]
    lines += ["", f"Versions of the asset at the end: {results[-1]['versions']}. "
                  f"Lost: {len(lost)}. Wrong: {len(wrong)}. {seconds:.0f} s."]
    lines += [f"- lost: {p}" for p in lost] + [f"- wrong: {p}" for p in wrong]
    (args.out / "races.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 1 if lost or wrong else 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
