"""Capture sessions on a damaged line, interrupted sessions, refused capture arguments.

Everything runs through the real driver, pyserial and a pseudo-terminal
against the simulated controller; only the line's damage is simulated. Bounds
on counts come from the binomial statistics of the injected damage.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.capture.controller import SerialController
from pipeline.capture.protocol import Command, encode_frame
from pipeline.capture.session import retry_totals
from pipeline.capture.sim_controller import FaultPlan, SimulatedDomeController, _damage_frames

ROOT = Path(__file__).resolve().parents[2]
GENEROUS = 2.0  # a timeout that shows up as "timeout" in the log if it is ever waited out
SMALL = ("--resolution", "16x12", "--texels", "8", "--leds", "80,84,95", "--white-shots", "1",
         "--no-calibration", "--interval", "60")
KINDS = {"timeout", "damaged reply", "incomplete reply", "bad CRC", "bad version", "oversize",
         "busy"}


def staf(*args, cwd=ROOT, timeout=600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pipeline", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def capture(out, frames=12, *extra, cwd=ROOT) -> subprocess.CompletedProcess:
    return staf("capture", "--sim", "drying", "--frames", frames, "--out", out, *SMALL,
                "--json", *extra, cwd=cwd)


def images(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes()
            for p in sorted(folder.glob("*/**/cam*.exr"))}


def snapshot(folder: Path) -> dict[str, str]:
    """Every path under ``folder`` (hidden ones too) -> what it is."""
    out = {}
    for path in sorted(folder.rglob("*")):
        rel = str(path.relative_to(folder))
        out[rel] = "dir" if path.is_dir() else hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def binomial_bounds(n: int, p: float, sigmas: float = 5.0) -> tuple[float, float]:
    sd = math.sqrt(n * p * (1 - p))
    return n * p - sigmas * sd, n * p + sigmas * sd


# ------------------------------------------------------------------------------------------
# The simulator damages frames at the requested rate


def test_fault_plan_damages_frames_at_the_requested_rate():
    """``damage_*`` = the fraction of frames damaged, each by exactly one lost byte or
    one flipped bit: the simulator is not made easier than the rate asked for."""
    import random

    frames = [encode_frame(k % 256, Command.STATUS, bytes(k % 7)) for k in range(20_000)]
    rng = random.Random(4)
    damaged = 0
    for frame in frames:
        data, hit = _damage_frames(frame, rng, 0.05)
        damaged += hit
        if not hit:
            assert data == frame
        elif len(data) == len(frame):
            assert sum(bin(a ^ b).count("1") for a, b in zip(data, frame, strict=True)) == 1
        else:
            assert len(data) == len(frame) - 1
            assert any(data == frame[:k] + frame[k + 1:] for k in range(len(frame)))
    lo, hi = binomial_bounds(len(frames), 0.05)
    assert lo <= damaged <= hi
    # Frames that arrive together are drawn one by one, at the same rate.
    data, hit = _damage_frames(b"".join(frames), random.Random(5), 0.05)
    assert lo <= hit <= hi


def test_driver_survives_five_percent_damaged_frames_and_executes_nothing_twice():
    plan = FaultPlan(seed=5, damage_rx=0.05, damage_tx=0.05)
    with SimulatedDomeController(faults=plan) as sim, \
            SerialController(sim.port, timeout=0.1) as ctl:
        ids = []
        for i in range(150):
            ctl.light_on(i)
            ids.append(ctl.trigger([i % 16]).trigger_id)
            ctl.light_off(i)
        assert ctl.status().lights_on == ()
        stats = sim.stats
        log = list(ctl.log)
    assert ids == list(range(ids[0], ids[0] + 150))  # no reply taken for another's
    assert [t.trigger_id for t in sim.triggers] == ids  # none executed twice
    lo, hi = binomial_bounds(stats.frames_in, 0.05)
    assert lo <= stats.damaged_in <= hi
    lo, hi = binomial_bounds(stats.replies_sent, 0.05)
    assert lo <= stats.damaged_out <= hi
    assert all(len(r.resent) == r.tries - 1 and set(r.resent) <= KINDS for r in log)
    # A frame damaged either way costs its exchange one resend (none is lost for good).
    assert sum(len(r.resent) for r in log) >= 1


# ------------------------------------------------------------------------------------------
# Each kind of damage, recovered the way a serial client should


def test_reply_that_lost_a_byte_is_resent_when_the_line_goes_quiet(sim):
    with SerialController(sim.port, timeout=GENEROUS) as ctl:
        sim.damage_replies(offset=9)  # a payload byte of the STATUS reply is lost
        assert ctl.status().lights_on == ()
        record = ctl.log[-1]
        assert record.events == ["incomplete reply"] and record.resent == ["incomplete reply"]
        assert ctl.parser.buffered == 0


def test_reply_with_a_damaged_seq_is_recovered_by_the_timeout(sim):
    with SerialController(sim.port, timeout=0.2) as ctl:
        sim.damage_replies(offset=2, bit=0)  # the SEQ byte: it cannot be told ours
        ctl.light_on(4)
        assert ctl.log[-1].events == ["timeout"]
        assert sim.lights_on == {4} and sim.stats.executed["LIGHT_ON"] == 1


def test_request_with_a_damaged_seq_is_nakked_and_resent_at_once(sim):
    with SerialController(sim.port, timeout=GENEROUS) as ctl:
        sim.damage_requests(offset=2, bit=0)  # the controller NAKs it with SEQ ^ 1
        ctl.light_on(5)
        assert ctl.log[-1].events == ["bad CRC"]
        assert sim.lights_on == {5}


def test_request_that_lost_a_byte_times_out_and_is_executed_once(sim):
    with SerialController(sim.port, timeout=0.2) as ctl:
        sim.damage_requests(offset=6)  # the controller waits for a byte that never comes
        info = ctl.trigger([3])
        assert ctl.log[-1].events == ["timeout"]
        assert [t.trigger_id for t in sim.triggers] == [info.trigger_id]


def test_timeouts_back_off_and_the_retransmission_is_not_executed_again(sim):
    with SerialController(sim.port, timeout=0.05, retries=4, backoff=2.0,
                          max_backoff=4.0) as ctl:
        sim.drop_replies(3)  # executed, reply lost, three times
        info = ctl.trigger([0])
        record = ctl.log[-1]
        assert record.waits == [0.05, 0.1, 0.2, 0.2]
        assert record.resent == ["timeout"] * 3
        assert sim.stats.executed["TRIGGER"] == 1 and sim.stats.replays == 3
        assert [t.trigger_id for t in sim.triggers] == [info.trigger_id]


def test_lost_trigger_reply_during_the_exposure_is_replayed_not_busy(sim):
    with SerialController(sim.port, timeout=0.1) as ctl:
        ctl.set_exposure([0], 1_500_000)  # busy for 1.5 s after the trigger
        sim.drop_replies(1)
        ctl.trigger([0])
        record = ctl.log[-1]
        assert record.events == ["timeout"]  # the resend was answered from the cache
        assert sim.stats.executed["TRIGGER"] == 1


# ------------------------------------------------------------------------------------------
# Whole sessions at realistic fault rates


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    out = tmp_path_factory.mktemp("clean") / "capture"
    done = capture(out)
    assert done.returncode == 0, done.stderr
    return out, json.loads(done.stdout)


@pytest.mark.parametrize("rate", [0.01, 0.05])
def test_twelve_frame_session_completes_at_a_realistic_fault_rate(clean, tmp_path, rate):
    ref, ref_summary = clean
    out = tmp_path / "capture"
    done = capture(out, 12, "--sim-fault-rate", rate)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["units"] == 14 and summary["images"] == ref_summary["images"]
    assert images(out) == images(ref)  # the damage changed no byte of any image
    assert ref_summary["retries"] == 0
    entries = [json.loads((out / u / "unit.json").read_text())
               for u in ["calibration/response", "calibration/white",
                         *(f"frames/{k:04d}" for k in range(12))]]
    for entry in entries:
        ctl = entry["controller"]
        assert ctl["retries"] == sum(ctl["retries_by_kind"].values())
        assert set(ctl["retries_by_kind"]) <= KINDS
        assert ctl["retries"] == sum(len(x["resent"]) for x in ctl["troubled"])
    totals = retry_totals(entries)
    assert {k: summary[k] for k in totals} == totals  # the summary is the units' sum
    # Each try fails when its request or its reply is damaged, p = 1 - (1 - r)^2; the
    # failed tries before N successes are negative-binomial.
    n, p = summary["exchanges"], 1 - (1 - rate) ** 2
    mean, sd = n * p / (1 - p), math.sqrt(n * p) / (1 - p)
    assert summary["retries"] <= mean + 6 * sd
    if rate == 0.05:
        assert summary["retries"] > 0  # P(no damage in ~230 exchanges) ~ 1e-10


def test_the_full_plan_survives_five_percent_damaged_frames(tmp_path):
    """Thousands of exchanges (response bracket, wand, board, mirror ball, 80 LEDs, 4 white
    shots): with 3 tries a command failed about once in 10^3 at this rate, so such a
    session almost never completed; with 8, once in 10^8."""
    out = tmp_path / "capture"
    done = staf("capture", "--sim", "rusting", "--frames", "1", "--interval", "60", "--out",
                out, "--resolution", "8x6", "--texels", "8", "--sim-fault-rate", "0.05",
                "--json")
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["units"] == 6 and summary["exchanges"] > 2000
    n, p = summary["exchanges"], 1 - 0.95**2
    lo = n * p / (1 - p) - 6 * math.sqrt(n * p) / (1 - p)
    assert summary["retries"] >= lo  # the line was as damaged as asked


def test_killed_session_resumes_byte_identical(tmp_path):
    """SIGKILL of ``staf capture`` at random points (start-up, mid-unit, between
    units, the final writes), ``--resume`` each time: every file of the folder, hidden
    ones included, has the bytes of an uninterrupted session's."""
    spec = importlib.util.spec_from_file_location(
        "bench_capture_resume", ROOT / "benchmarks" / "bench_capture_resume.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    result = bench.run(kills=5, frames=2, fault_rate=0.0, seed=0, kill_seed=2, work=tmp_path)
    assert sum(a["killed"] for a in result["attempts"]) == 5
    comparison = result["comparison"]
    assert comparison["files"] > 50
    assert comparison["identical"] == comparison["files"], comparison


# ------------------------------------------------------------------------------------------
# Refused arguments: exit 1, one line naming the option, nothing left behind

BAD = [
    (("--sim-fault-rate", "-1"), r"--sim-fault-rate: .*0 to 1.*-1"),
    (("--sim-fault-rate", "2"), r"--sim-fault-rate: .*0 to 1.*2"),
    (("--sim-fault-rate", "nan"), r"--sim-fault-rate: .*0 to 1"),
    (("--workers", "2", "--sim-fault-rate", "2"), r"--sim-fault-rate"),
    (("--leds", "a,b"), r"--leds: .*'a,b'"),
    (("--leds", "80,,84"), r"--leds"),
    (("--leds", "80,80"), r"--leds: LED 80 .*more than once"),
    (("--leds", "150"), r"--leds: LED 150 is not in the dome \(0\.\.149\)"),
    (("--resolution", "0x0"), r"--resolution: '0x0': width and height must be at least 1"),
    (("--resolution=-4x3",), r"--resolution: .*-4x3"),
    (("--resolution", "16by12"), r"--resolution: .*expected WIDTHxHEIGHT"),
    (("--min-elevation", "91"), r"--min-elevation"),
    (("--sim-failed-lamp", "150"), r"--sim-failed-lamp: LED 150"),
]
#: Counts, sizes and numbers out of their bounds: usage errors of the parser (exit 2),
#: the bound named.
BOUNDED = [
    (("--texels", "0"), r"argument --texels: 0 is outside 1\.\.16384"),
    (("--fov", "180"), r"argument --fov: 180 is outside the range \(above 0 to 179\)"),
    (("--seed", "-1"), r"argument --seed: -1 is outside 0\.\."),
    (("--sim-failed-camera", "-1"), r"argument --sim-failed-camera: -1 is outside 0\.\."),
    (("--frames", "0"), r"argument --frames: 0 is outside 1\.\.100000"),
    (("--frames", "100000000"), r"argument --frames: 100000000 is outside 1\.\.100000"),
    (("--interval", "inf"), r"argument --interval: expected a finite number, got 'inf'"),
]


@pytest.mark.parametrize(("extra", "reason", "code"),
                         [(*b, 1) for b in BAD] + [(*b, 2) for b in BOUNDED],
                         ids=[" ".join(e) for e, _ in BAD + BOUNDED])
def test_bad_capture_arguments_are_refused_before_anything_is_made(tmp_path, extra, reason,
                                                                   code):
    (tmp_path / "notes.txt").write_text("mine")
    before = snapshot(tmp_path)
    done = capture("cap", 2, *extra, cwd=tmp_path)
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == code, done.stderr
    prefix = "staf: error: " if code == 1 else "staf capture: error: "
    assert len(lines) == 1 and lines[0].startswith(prefix), done.stderr
    assert re.search(reason, lines[0]), lines[0]
    assert snapshot(tmp_path) == before  # no cap/, no cap/truth, no worker folders


@pytest.mark.parametrize("where", ["afile", "afile/sub"])
def test_out_that_is_a_file_is_refused(tmp_path, where):
    (tmp_path / "afile").write_text("not a folder")
    before = snapshot(tmp_path)
    done = capture(where, 2, cwd=tmp_path)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 1 and len(lines) == 1
    assert re.fullmatch(r"staf: error: --out afile(/sub)?: (exists and )?(afile )?is not a "
                        r"folder", lines[0]), lines[0]
    assert snapshot(tmp_path) == before


def test_a_used_folder_is_refused_without_touching_it(clean, tmp_path):
    ref, _ = clean
    shutil.copytree(ref, tmp_path / "cap")
    before = snapshot(tmp_path)
    for extra, reason in [((), r"exists and is not empty \(pass --resume"),
                          (("--resume", "--seed", "9"), r"same settings"),
                          (("--resume", "--frames", "5"), r"same plan")]:
        args = list(extra)
        frames = 12
        if "--frames" in args:
            frames = int(args.pop(args.index("--frames") + 1))
            args.remove("--frames")
        done = capture("cap", frames, *args, cwd=tmp_path)
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 1 and len(lines) == 1, done.stderr
        assert re.search(reason, lines[0]), lines[0]
        # Before, a refused run still rewrote cap/truth (with its own seed).
        assert snapshot(tmp_path) == before


def test_resume_refuses_a_folder_that_is_not_a_session(tmp_path):
    (tmp_path / "cap").mkdir()
    (tmp_path / "cap" / "notes.txt").write_text("mine")
    before = snapshot(tmp_path)
    done = capture("cap", 2, "--resume", cwd=tmp_path)
    assert done.returncode == 1 and "nothing to resume" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
    assert snapshot(tmp_path) == before


def test_resume_clears_what_killed_runs_left_and_changes_nothing_else(clean, tmp_path):
    ref, _ = clean
    out = tmp_path / "cap"
    shutil.copytree(ref, out)
    before = snapshot(out)
    leftovers = [out / ".staging-frames-0003" / "cam00.exr", out / ".capture.tmp1-ab12.json",
                 out / "truth" / ".calibration.tmp1-cd34.json",
                 out / "truth" / ".wand.tmp1-ef56.json"]
    for path in leftovers:
        path.parent.mkdir(exist_ok=True)
        path.write_text("half written")
    done = capture(out, 12, "--resume")
    assert done.returncode == 0, done.stderr
    assert snapshot(out) == before


def test_resume_starts_a_session_killed_before_its_manifest(tmp_path):
    """What a session killed in its first moments leaves (nothing, or a temporary file
    of its first manifest write) is resumed by starting it."""
    out = tmp_path / "cap"
    out.mkdir()
    (out / f".capture.tmp{os.getpid()}-0badf00d.json").write_text("{")
    done = capture(out, 1, "--resume")
    assert done.returncode == 0, done.stderr
    assert not [p for p in out.rglob(".*")]
    assert json.loads(done.stdout)["units"] == 3
