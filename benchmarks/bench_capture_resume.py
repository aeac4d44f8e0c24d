"""Kill a simulated capture session at random points, resume it, compare every byte.

Usage::

    .venv/bin/python benchmarks/bench_capture_resume.py [--kills 20] [--frames 12]
        [--fault-rates 0,0.01] [--seed 0] [--kill-seed 1] [--json FILE] [--out DIR]
        [--smoke]

For each fault rate (``staf capture --sim-fault-rate``, the fraction of
frames damaged on the simulated line in each direction):

1. an uninterrupted ``staf capture`` into ``ref/``, watched: the wall time
   at which its manifest and each unit appear give the length of its start-up
   and of each unit;
2. the same command line into ``run/``, SIGKILLed after a random delay,
   then rerun with ``--resume`` and killed again, until ``--kills`` kills
   have landed; then one last ``--resume`` to the end. One kill in five falls
   anywhere in the start-up (interpreter, devices, manifest); the others at a
   uniform moment of what is left of the session (by the reference's unit
   times), so a unit is hit in proportion to its length and the units before
   it are kept; once every unit is in, kills fall anywhere in a resume of the
   finished session (its start-up, manifest and truth rewrites);
3. every file of both folders compared byte for byte (hidden ones too, so a
   leftover staging folder or temporary file would show).

On a clean line every file must be identical. On a damaged line the units'
images and the simulator's truth must be identical; ``unit.json`` (and the
copy of the units in ``capture.json``) may differ in its ``controller``
entry only: how many frames had to be resent, the wall-clock start and
duration of the troubled exchanges. Those record what the line did, which
depends on how the exchanges fell in time, not on what was captured.

Settings: 16x12 cameras, an 8x8 texel sample, LEDs 80, 84, 95, one white
shot, with the response, wand, board, mirror-ball and white calibration units
(17 units for 12 frames), seed ``--seed``; ``--kill-seed`` seeds the kill times.

Writes to ``--out`` (default ``build/bench-capture-resume``): ``resume.json`` (the
full record of every configuration, as ``--json FILE`` writes it too) and
``resume.md`` (the report printed). Exits 1 on FAIL.

``--smoke``: 2 kills, 1 frame, fault rate 0.01 only, ``--no-calibration`` (the
response and white units and the frame: 3 units): the same reference, kills,
resumes and byte-for-byte comparison (a damaged line, so the controller-only
rule is exercised), in seconds.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = ("--resolution", "16x12", "--texels", "8", "--leds", "80,84,95",
            "--white-shots", "1", "--interval", "60")


def capture_argv(out: Path, frames: int, fault_rate: float, seed: int,
                 resume: bool = False, calibration: bool = True) -> list[str]:
    """The ``staf capture`` command line of this benchmark."""
    argv = [sys.executable, "-m", "pipeline", "capture", "--sim", "drying", "--frames",
            str(frames), "--out", str(out), "--seed", str(seed), *SETTINGS, "--json"]
    if not calibration:
        argv.append("--no-calibration")
    if fault_rate:
        argv += ["--sim-fault-rate", repr(fault_rate)]
    if resume:
        argv.append("--resume")
    return argv


def folder_state(out: Path) -> dict:
    """What a killed session left: complete units, manifest, leftovers, truth."""
    if not out.exists():
        return {"exists": False}
    return {"exists": True,
            "units": sum(1 for p in out.glob("*/*/unit.json")
                         if not p.parts[-3].startswith(".")),
            "manifest": (out / "capture.json").is_file(),
            "leftovers": sorted(str(p.relative_to(out)) for p in out.rglob(".*")),
            "truth": (out / "truth" / "model").is_dir()}


def watched_run(argv: list[str], out: Path, units: list[str]) -> dict:
    """Run ``argv`` to its end, noting when the manifest and each unit appear in ``out``."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    seen: dict[str, float] = {}
    while proc.poll() is None:
        now = time.perf_counter() - t0
        if "manifest" not in seen and (out / "capture.json").is_file():
            seen["manifest"] = now
        for unit in units:
            if unit not in seen and (out / unit / "unit.json").is_file():
                seen[unit] = now
        time.sleep(0.002)
    stdout, stderr = proc.communicate()
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"reference run failed: {stderr}")
    starts = [seen["manifest"]] + [seen[u] for u in units[:-1]]
    return {"wall_s": wall, "startup_s": seen["manifest"], "units": units,
            "unit_s": [seen[u] - a for u, a in zip(units, starts, strict=True)],
            "summary": json.loads(stdout)}


def kill_and_resume(out: Path, *, frames: int, fault_rate: float, seed: int, kills: int,
                    timing: dict, rng: random.Random, calibration: bool = True) -> dict:
    """Run the session into ``out``, SIGKILLing it ``kills`` times at random moments and
    resuming after each; the final run's summary and the record of every attempt."""
    attempts = []
    landed = 0
    while landed < kills:
        argv = capture_argv(out, frames, fault_rate, seed, resume=bool(attempts),
                            calibration=calibration)
        current = folder_state(out).get("units", 0)
        left = timing["unit_s"][current:]
        if rng.random() < 0.2:
            delay, target = rng.uniform(0.0, timing["startup_s"]), "start-up"
        elif left:
            at = rng.uniform(0.0, sum(left))
            delay = timing["startup_s"] + at
            k = next((i for i in range(len(left)) if sum(left[:i + 1]) > at), len(left) - 1)
            target = timing["units"][current + k]
        else:
            delay, target = rng.uniform(0.0, 1.5 * timing["startup_s"]), "finished session"
        proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        try:
            proc.wait(timeout=delay)
            killed = False
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGKILL)
            killed = True
        _, err = proc.communicate()
        if not killed and proc.returncode != 0:
            raise RuntimeError(f"attempt {len(attempts)} failed ({proc.returncode}): {err}")
        landed += killed
        attempts.append({"delay_s": round(delay, 3), "target": target, "killed": killed,
                         "exit": proc.returncode, **folder_state(out)})
    final = subprocess.run(capture_argv(out, frames, fault_rate, seed, resume=True,
                                        calibration=calibration), cwd=ROOT,
                           capture_output=True, text=True, timeout=600)
    if final.returncode != 0:
        raise RuntimeError(f"the last --resume failed ({final.returncode}): {final.stderr}")
    return {"attempts": attempts, "summary": json.loads(final.stdout)}


def _without_controller(data):
    """A unit entry or a manifest with the units' line records taken out."""
    if isinstance(data, dict):
        data = {k: v for k, v in data.items() if k != "controller" or "unit" not in data}
        if "units" in data:
            data["units"] = [_without_controller(u) for u in data["units"]]
    return data


def compare_folders(ref: Path, out: Path) -> dict:
    """Every file of two capture folders, byte for byte.

    Returns
    -------
    dict
        ``files`` compared, ``identical``, ``missing`` / ``extra`` paths (relative),
        ``differ_in_controller_only`` (JSON files equal once the units'
        ``controller`` entries are removed) and ``differ`` (any other difference).
    """
    def files(root):
        return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()}

    a, b = files(ref), files(out)
    result = {"files": len(a), "identical": 0, "missing": sorted(a - b),
              "extra": sorted(b - a), "differ_in_controller_only": [], "differ": []}
    for rel in sorted(a & b):
        x, y = (ref / rel).read_bytes(), (out / rel).read_bytes()
        if x == y:
            result["identical"] += 1
        elif rel.endswith(".json") and \
                _without_controller(json.loads(x)) == _without_controller(json.loads(y)):
            result["differ_in_controller_only"].append(rel)
        else:
            result["differ"].append(rel)
    return result


def run(kills: int, frames: int, fault_rate: float, seed: int, kill_seed: int,
        work: Path, calibration: bool = True) -> dict:
    """One configuration: reference, killed-and-resumed session, comparison."""
    ref, out = work / "ref", work / "run"
    # The session's units, in the order it captures them (pipeline/capture/session.py).
    geometric = ["calibration/wand", "calibration/board", "calibration/mirror_ball"]
    units = ["calibration/response", *(geometric if calibration else []), "calibration/white",
             *(f"frames/{k:04d}" for k in range(frames))]
    timing = watched_run(capture_argv(ref, frames, fault_rate, seed, calibration=calibration),
                         ref, units)
    record = kill_and_resume(out, frames=frames, fault_rate=fault_rate, seed=seed,
                             kills=kills, timing=timing, rng=random.Random(kill_seed),
                             calibration=calibration)
    return {"fault_rate": fault_rate, "frames": frames, "seed": seed, "kill_seed": kill_seed,
            "calibration": calibration,
            "reference_wall_s": round(timing["wall_s"], 2),
            "reference_startup_s": round(timing["startup_s"], 2),
            "reference": timing["summary"], **record,
            "comparison": compare_folders(ref, out)}


def _report(result: dict) -> None:
    print(f"\n== fault rate {result['fault_rate']}: {result['frames']} frames, seed "
          f"{result['seed']}, reference {result['reference_wall_s']} s (start-up "
          f"{result['reference_startup_s']} s), {result['reference']['units']} units, "
          f"{result['reference']['retries']} frames resent")
    print(" try  delay_s  aimed at                 killed  units  manifest  truth  leftovers")
    for i, a in enumerate(result["attempts"]):
        head = f"{i:4d} {a['delay_s']:8.3f}  {a['target']:23s}  {a['killed']!s:6s}"
        if not a.get("exists"):
            print(f"{head}  (no folder yet)")
            continue
        print(f"{head} {a['units']:5d}  "
              f"{a['manifest']!s:8s}  {a['truth']!s:5s}  {', '.join(a['leftovers'])}")
    c = result["comparison"]
    kills = sum(a["killed"] for a in result["attempts"])
    print(f"kills landed: {kills}; final resume: {result['summary']['units']} units, "
          f"{result['summary']['retries']} frames resent "
          f"{result['summary']['retries_by_kind']}")
    print(f"files: {c['files']}, identical {c['identical']}, missing {len(c['missing'])}, "
          f"extra {len(c['extra'])}, differing only in the units' controller record "
          f"{len(c['differ_in_controller_only'])}, other differences {len(c['differ'])}")
    for rel in c["differ_in_controller_only"]:
        print(f"  controller record only: {rel}")
    for rel in c["differ"] + c["missing"] + c["extra"]:
        print(f"  DIFFERS: {rel}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=20)
    parser.add_argument("--frames", type=int, default=12)
    parser.add_argument("--fault-rates", default="0,0.01",
                        help="comma-separated --sim-fault-rate values (default 0,0.01)")
    parser.add_argument("--seed", type=int, default=0, help="simulation seed")
    parser.add_argument("--kill-seed", type=int, default=1, help="seed of the kill times")
    parser.add_argument("--json", type=Path, help="write the full record here")
    parser.add_argument("--out", type=Path, default=Path("build/bench-capture-resume"))
    parser.add_argument("--smoke", action="store_true",
                        help="2 kills, 1 frame, fault rate 0.01, no geometric calibration")
    args = parser.parse_args(argv)
    calibration = not args.smoke
    if args.smoke:
        args.kills, args.frames, args.fault_rates = 2, 1, "0.01"
    results, report = [], io.StringIO()
    for rate in (float(r) for r in args.fault_rates.split(",")):
        with tempfile.TemporaryDirectory(prefix="bench-resume-") as tmp:
            result = run(args.kills, args.frames, rate, args.seed, args.kill_seed, Path(tmp),
                         calibration=calibration)
        one = io.StringIO()
        with contextlib.redirect_stdout(one):
            _report(result)
        print(one.getvalue(), end="", flush=True)
        report.write(one.getvalue())
        results.append(result)
    ok = all(not r["comparison"]["differ"] and not r["comparison"]["missing"]
             and not r["comparison"]["extra"]
             and (r["fault_rate"] or not r["comparison"]["differ_in_controller_only"])
             for r in results)
    record = json.dumps(results, indent=1) + "\n"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "resume.json").write_text(record)
    if args.json:
        args.json.write_text(record)
    print("\nPASS" if ok else "\nFAIL")
    report.write("\nPASS\n" if ok else "\nFAIL\n")
    (args.out / "resume.md").write_text(report.getvalue())
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
