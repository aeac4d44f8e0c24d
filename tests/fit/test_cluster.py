"""The BRDF fit on a Dask cluster: same result as in-process, survives a lost worker,
reruns skip finished frames (issue 9, first part)."""

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from pipeline.core.cluster import dask_client
from pipeline.fit.brdf_fit import BrdfOptions, fit_brdf
from pipeline.fit.staf_fit import FitOptions

FRAMES = 6


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    from pipeline.cli import main

    out = tmp_path_factory.mktemp("cluster") / "capture"
    assert main(["capture", "--sim", "drying", "--frames", str(FRAMES), "--interval", "60",
                 "--out", str(out), "--resolution", "64x48", "--texels", "16",
                 "--no-calibration", "--white-shots", "1"]) == 0
    assert main(["calibrate", str(out)]) == 0
    tsv, _ = fit_brdf(out)
    return out, tsv


def _same(a, b):
    np.testing.assert_array_equal(a.valid, b.valid)
    np.testing.assert_array_equal(np.nan_to_num(a.values, nan=-1), np.nan_to_num(b.values,
                                                                                  nan=-1))


def test_two_local_workers_give_the_in_process_result(capture, tmp_path):
    out, reference = capture
    with dask_client(workers=2) as client:
        tsv, report = fit_brdf(out, client=client, parts_dir=tmp_path / "parts")
    _same(tsv, reference)
    assert len({e["worker_pid"] for e in report["frames"]}) >= 1
    assert all(e["worker_pid"] != os.getpid() for e in report["frames"])


def test_a_worker_killed_mid_fit_still_gives_the_full_correct_result(capture, tmp_path):
    out, reference = capture
    parts = tmp_path / "parts"
    with dask_client(workers=2) as client:
        result = {}

        def run():
            result["tsv"] = fit_brdf(out, client=client, parts_dir=parts)[0]

        worker = threading.Thread(target=run)
        worker.start()
        deadline = time.time() + 120
        while not list(parts.glob("*.npz")) and time.time() < deadline:
            time.sleep(0.01)
        pids = client.run(os.getpid)
        busy = [addr for addr, tasks in client.processing().items() if tasks]
        done_at_kill = len(list(parts.glob("*.npz")))
        victim = pids[busy[0]] if busy else next(iter(pids.values()))
        os.kill(victim, signal.SIGKILL)  # the nanny restarts it; Dask reschedules its tasks
        worker.join(timeout=300)
    assert done_at_kill < FRAMES, "the fit finished before the worker could be killed"
    _same(result["tsv"], reference)


def test_a_rerun_skips_finished_frames(capture, tmp_path):
    out, reference = capture
    parts = tmp_path / "parts"
    with dask_client(workers=1) as client:
        fit_brdf(out, client=client, parts_dir=parts)
        stamps = {p.name: p.stat().st_mtime_ns for p in parts.glob("*.npz")}
        (parts / sorted(stamps)[0]).unlink()  # as if the run had died before this frame
        tsv, _ = fit_brdf(out, client=client, parts_dir=parts)
    again = {p.name: p.stat().st_mtime_ns for p in parts.glob("*.npz")}
    assert len(again) == FRAMES
    assert sum(again[n] == stamps[n] for n in stamps) == FRAMES - 1  # only one redone
    _same(tsv, reference)


def test_the_command_line_runs_on_local_workers(capture, tmp_path):
    from pipeline.core.tsv import TsvBrdf

    out, reference = capture

    def run(*args):
        return subprocess.run([sys.executable, "-m", "pipeline", *map(str, args)],
                              capture_output=True, text=True, timeout=300)

    done = run("fit", "brdf", out, "--out", tmp_path / "tsv", "--workers", "2")
    assert done.returncode == 0, done.stderr
    _same(TsvBrdf.read(tmp_path / "tsv"), reference)
    assert not (tmp_path / ".tsv.parts").exists()  # assembled, then the parts go
    bad = run("fit", "brdf", out, "--out", tmp_path / "x", "--scheduler", "tcp://127.0.0.1:9")
    assert bad.returncode == 1 and "cannot connect" in bad.stderr
    assert not (tmp_path / "x").exists()


def test_a_broken_capture_image_fails_the_cluster_brdf_fit_in_one_line(capture, tmp_path):
    import shutil

    out, _ = capture
    broken = tmp_path / "capture"
    shutil.copytree(out, broken)
    image = sorted((broken / "frames" / "0003").glob("cam*.exr"))[5]
    image.write_bytes(image.read_bytes()[:2000])  # cut off mid-file
    done = subprocess.run([sys.executable, "-m", "pipeline", "fit", "brdf", broken, "--out",
                           tmp_path / "tsv", "--workers", "2"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 1
    assert image.name in done.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "tsv").exists()
    assert not (tmp_path / ".tsv.parts").exists()  # bad input: nothing to resume


def test_parts_of_other_options_are_not_reused(capture, tmp_path):
    out, reference = capture
    parts = tmp_path / "parts"
    with dask_client(workers=1) as client:
        other, _ = fit_brdf(out, BrdfOptions(mirror_exclusion_deg=10.0), client=client,
                            parts_dir=parts)
        tsv, _ = fit_brdf(out, client=client, parts_dir=parts)
    _same(tsv, reference)
    with pytest.raises(AssertionError):
        _same(other, reference)  # the other options did give another result


# ------------------------------------------------------------------ the STAF fit
@pytest.fixture(scope="module")
def tsv_folder(tmp_path_factory):
    from pipeline.core.synthetic import synthesize
    from pipeline.core.tsv import TsvBrdf
    from pipeline.fit import fit_staf

    root = tmp_path_factory.mktemp("staf-cluster")
    synthesize("rusting", (96, 96), 30, noise=0.01, seed=3).tsv.write(root / "tsv")
    tsv = TsvBrdf.read(root / "tsv")
    return tsv, fit_staf(tsv)[0]


def _same_model(a, b):
    for name in ("A", "D", "R", "O", "confidence", "valid", "identifiable"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    for pa, pb in zip(a.phi, b.phi, strict=True):
        np.testing.assert_array_equal(pa.samples, pb.samples)
        assert pa.domain == pb.domain


BANDS = FitOptions(tile_pixels=96 * 10)  # ten bands of ten rows (the last six)


def test_the_in_process_fit_does_not_depend_on_the_bands(tsv_folder):
    from pipeline.fit import fit_staf

    tsv, reference = tsv_folder
    for options in (BANDS, FitOptions(tile_pixels=96)):  # ten rows, one row per band
        model, _ = fit_staf(tsv, options)
        _same_model(model, reference)


def test_the_in_process_fit_from_the_folder_is_the_in_memory_fit(tsv_folder, tmp_path):
    """A header alone: the bands are staged from the folder and fitted here."""
    from pipeline.core.tsv import TsvBrdf
    from pipeline.fit import fit_staf

    tsv, reference = tsv_folder
    model, _ = fit_staf(TsvBrdf.read_header(tsv.path), BANDS, parts_dir=tmp_path / "parts")
    _same_model(model, reference)
    assert len(list((tmp_path / "parts" / "bands").glob("*.values.npy"))) == 10 * 5


def test_the_staf_fit_on_two_workers_is_the_in_process_fit(tsv_folder):
    from pipeline.core.tsv import TsvBrdf
    from pipeline.fit import fit_staf

    tsv, reference = tsv_folder
    with dask_client(workers=2) as client:
        model, report = fit_staf(tsv, BANDS, client=client)
        # The client needs no frames: the header of the folder gives the same model.
        from_header, _ = fit_staf(TsvBrdf.read_header(tsv.path), BANDS, client=client)
    _same_model(model, reference)
    _same_model(from_header, reference)
    assert report.rms > 0


def _solve_parts(parts):
    return sorted(parts.glob("*-solve_*.pickle"))


def test_the_staf_fit_survives_a_killed_worker(tsv_folder, tmp_path):
    from pipeline.fit import fit_staf

    tsv, reference = tsv_folder
    parts = tmp_path / "parts"
    with dask_client(workers=2) as client:
        result = {}
        run = threading.Thread(target=lambda: result.update(
            model=fit_staf(tsv, BANDS, client=client, parts_dir=parts)[0]))
        run.start()
        deadline = time.time() + 120
        while not _solve_parts(parts) and time.time() < deadline:
            time.sleep(0.005)
        done_at_kill = len(_solve_parts(parts))
        busy = [a for a, tasks in client.processing().items() if tasks]
        pids = client.run(os.getpid)
        os.kill(pids[busy[0]] if busy else next(iter(pids.values())), signal.SIGKILL)
        run.join(timeout=300)
    assert done_at_kill < 5 * 10, "the fit finished before the worker could be killed"
    _same_model(result["model"], reference)


def test_a_staf_rerun_redoes_only_the_missing_band(tsv_folder, tmp_path):
    from pipeline.fit import fit_staf

    tsv, reference = tsv_folder
    parts = tmp_path / "parts"
    with dask_client(workers=1) as client:
        fit_staf(tsv, BANDS, client=client, parts_dir=parts)
        stamps = {p.name: p.stat().st_mtime_ns for p in parts.glob("*.pickle")}
        gone = _solve_parts(parts)[7]
        gone.unlink()  # as if the run had died before this band
        model, _ = fit_staf(tsv, BANDS, client=client, parts_dir=parts)
    again = {p.name: p.stat().st_mtime_ns for p in parts.glob("*.pickle")}
    assert set(again) == set(stamps)
    assert [n for n in stamps if again[n] != stamps[n]] == [gone.name]
    _same_model(model, reference)


def test_a_broken_frame_fails_the_cluster_fit_in_one_line(tsv_folder, tmp_path):
    import shutil

    tsv, _ = tsv_folder
    broken = tmp_path / "tsv"
    shutil.copytree(tsv.path, broken)
    frame = broken / "frames" / "frame_0017.exr"
    frame.write_bytes(frame.read_bytes()[:3000])  # cut off mid-file
    done = subprocess.run([sys.executable, "-m", "pipeline", "fit", "staf", broken, "--out",
                           tmp_path / "model", "--workers", "2", "--tile-pixels", "960"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 1
    assert "frame_0017.exr" in done.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "model").exists()
    assert not (tmp_path / ".model.parts").exists()  # bad input: nothing to resume


def test_staf_fit_command_line_on_workers(tsv_folder, tmp_path):
    from pipeline.core.staf import StafModel

    tsv, reference = tsv_folder
    done = subprocess.run([sys.executable, "-m", "pipeline", "fit", "staf", tsv.path, "--out",
                           tmp_path / "model", "--workers", "2", "--tile-pixels", "960"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    _same_model(StafModel.read(tmp_path / "model"), reference)  # float32 EXR: exact
    assert not (tmp_path / ".model.parts").exists()
    both = subprocess.run([sys.executable, "-m", "pipeline", "fit", "staf", tsv.path, "--out",
                           tmp_path / "x", "--workers", "2", "--curves", "auto"],
                          capture_output=True, text=True, timeout=300)
    assert both.returncode == 1 and "--curves 1" in both.stderr


@pytest.fixture
def external_cluster(tmp_path):
    """A scheduler and two workers started as the dask command starts them on a farm."""
    import json

    dask = os.path.join(os.path.dirname(sys.executable), "dask")
    file = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([dask, "scheduler", "--scheduler-file", str(file),
                               "--no-dashboard", "--port", "0"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.time() + 60
        while not file.is_file() and time.time() < deadline:
            time.sleep(0.1)
        procs.append(subprocess.Popen([dask, "worker", "--scheduler-file", str(file),
                                       "--nthreads", "1", "--nworkers", "2", "--no-dashboard"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        address = json.loads(file.read_text())["address"]
        from distributed import Client

        with Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=60)
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
            p.wait(timeout=30)


def test_staf_fit_on_an_existing_cluster(tsv_folder, tmp_path, external_cluster):
    from pipeline.core.staf import StafModel

    tsv, reference = tsv_folder
    done = subprocess.run([sys.executable, "-m", "pipeline", "fit", "staf", tsv.path, "--out",
                           tmp_path / "model", "--scheduler", external_cluster,
                           "--tile-pixels", "960"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    _same_model(StafModel.read(tmp_path / "model"), reference)
