"""Interrupted runs change nothing or finish and say so; dead runs' staging is cleared."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.core import interrupts
from pipeline.core.folders import atomic_output_dir, clear_stale_staging, staging_dir
from pipeline.core.synthetic import make_truth
from pipeline.publish.asset import LATEST_LOCK

STAF = str(Path(sys.executable).with_name("staf"))


def _until_received(timeout_s: float = 10.0) -> None:
    """Wait for this process's handler to record a signal sent to it. A process-directed
    signal may land on another thread (numba's OpenMP workers, once a parallel kernel
    ran); its handler then runs when the main thread next checks, and on a loaded
    machine later than a fixed sleep."""
    deadline = time.monotonic() + timeout_s
    while interrupts.pending() is None and time.monotonic() < deadline:
        time.sleep(0.01)


def _handled_sigint() -> None:
    """Start from a handled SIGINT: a run started in the background by a shell without
    job control inherits it ignored, and ``install`` rightly keeps it so."""
    signal.signal(signal.SIGINT, signal.default_int_handler)


def test_an_interrupt_in_a_commit_waits_for_it_and_one_before_stops_it(tmp_path):
    _handled_sigint()
    interrupts.install()
    try:
        with atomic_output_dir(tmp_path / "out") as staging:
            (staging / "a").write_text("1")
            # Received while a library swallowed it (as OpenUSD's module loader does):
            interrupts._state["pending"] = signal.SIGINT
        pytest.fail("the commit went ahead after an interrupt")
    except KeyboardInterrupt:
        pass
    finally:
        interrupts.install()
    assert not (tmp_path / "out").exists() and not list(tmp_path.iterdir())
    try:
        with interrupts.deferred():  # a commit: the signal is held until it is done
            os.kill(os.getpid(), signal.SIGINT)
            _until_received()
            (tmp_path / "committed").write_text("both renames")
            interrupts.record_committed(tmp_path / "committed")
            interrupts.record_committed(tmp_path / "committed")  # a checkpoint, rewritten
        assert interrupts.pending() == signal.SIGINT
        assert interrupts.committed() == [tmp_path / "committed"]
        with pytest.raises(KeyboardInterrupt):  # and the next commit does not start
            with interrupts.deferred():
                pytest.fail("a commit started after an interrupt")
    finally:
        interrupts.install()
        signal.signal(signal.SIGINT, signal.default_int_handler)


def test_an_interrupt_while_an_extension_loads_is_raised_once_it_has_loaded(monkeypatch):
    """nanobind aborts the process when Ctrl-C lands while an extension registers its
    types (seen: a publish stopped inside ``import OpenImageIO`` exited -6 and left its
    staging folder): :func:`interrupts.native` imports with interrupts held, and raises
    the interrupt once the import is done (before: at the next commit, so a Mitsuba
    render stopped while Mitsuba loaded drew its whole frame first, 3-4 s); inside a
    commit it waits for the commit's end."""
    import importlib

    loaded = []

    def import_module(name):  # a slow extension import, interrupted in the middle
        os.kill(os.getpid(), signal.SIGINT)
        _until_received()
        loaded.append(name)
        return object()

    monkeypatch.delitem(sys.modules, "an_extension", raising=False)
    monkeypatch.setattr(importlib, "import_module", import_module)
    _handled_sigint()
    interrupts.install()
    try:
        with pytest.raises(KeyboardInterrupt):
            interrupts.native("an_extension")
        assert loaded == ["an_extension"]  # not cut short: the import ran whole
        assert interrupts.pending() == signal.SIGINT
        assert interrupts.native("os") is os  # loaded already: no import, nothing held
        interrupts.install()
        monkeypatch.delitem(sys.modules, "an_extension", raising=False)
        with interrupts.held():  # a commit's: the interrupt waits for its end
            assert interrupts.native("an_extension") is not None
        assert interrupts.pending() == signal.SIGINT
        with pytest.raises(KeyboardInterrupt):
            interrupts.check()
    finally:
        interrupts.install()
        signal.signal(signal.SIGINT, signal.default_int_handler)


def test_staging_of_a_dead_run_is_cleared_and_a_live_ones_kept(tmp_path, dead_pid):
    dead = dead_pid
    host = os.uname().nodename
    stale = tmp_path / f".out.staging-{host}-{dead}-abc123"
    live = tmp_path / f".out.staging-{host}-{os.getpid()}-def456"
    other_host = tmp_path / f".out.staging-farm-node-7-{dead}-ghi789"
    for folder in (stale, live, other_host):
        folder.mkdir()
        (folder / "frame.exr").write_text("half written")
    assert clear_stale_staging(tmp_path, ".out.staging-") == [stale]
    assert live.exists() and other_host.exists()
    with staging_dir(tmp_path, ".out.staging-") as staging:
        assert staging.stat().st_mode & 0o777 == 0o777 & ~_umask()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("m") / "model"
    make_truth("rusting", (24, 24), seed=2).write(path)
    return path


def _publish_interrupted(model_dir, root, delay):
    proc = subprocess.Popen([STAF, "publish", str(model_dir), "--name", "leaf", "--root",
                             str(root)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err.strip().splitlines()


def test_sigint_at_any_moment_of_a_publish_changes_nothing_or_finishes_it(model_dir, tmp_path):
    """Ctrl-C from 0.1 s to past the end of a publish: exit 130 and no version, latest
    untouched; or exit 0, the version complete and latest moved (and said)."""
    t0 = time.perf_counter()
    subprocess.run([STAF, "publish", str(model_dir), "--name", "leaf", "--root",
                    str(tmp_path / "timed")], check=True, capture_output=True)
    whole = time.perf_counter() - t0  # how long a publish takes on this machine
    outcomes = set()
    for i, share in enumerate((0.05, 0.2, 0.35, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.5)):
        delay = share * whole
        root = tmp_path / f"root{i}"
        code, err = _publish_interrupted(model_dir, root, delay)
        versions = sorted(p.name for p in (root / "leaf").glob("v*")) \
            if (root / "leaf").is_dir() else []
        leftovers = [p for p in root.rglob(".*") if p.name != LATEST_LOCK] \
            if root.exists() else []  # the pointer's lock file stays, as a lock file does
        assert not leftovers, (delay, leftovers)
        if code == 130:
            # Nothing at all: the folders it made, publish-failures/ among them, went too.
            assert not root.exists(), (delay, sorted(root.rglob("*")))
            assert err == ["staf: interrupted; nothing was changed"], (delay, err)
        else:
            assert code == 0, (delay, code, err)
            assert versions == ["v001"] and (root / "leaf" / "leaf.usda").is_file(), delay
            assert len(err) <= 1 and all("complete; kept" in e for e in err), (delay, err)
            from pipeline.publish.asset import verify

            verify(root / "leaf" / "v001")
        outcomes.add(code)
    assert outcomes == {0, 130}  # both sides of the commit were reached


@pytest.mark.parametrize("error", [ImportError("initialization failed"),
                                   OSError("write failed")])
def test_an_error_a_library_makes_of_an_interrupt_exits_as_interrupted(monkeypatch, capsys,
                                                                        error):
    """pybind11 turns a KeyboardInterrupt inside a module's init into an ImportError
    (seen: Ctrl-C while a publish imported MaterialX): with the interrupt recorded, the
    run exits as interrupted, not as an internal error."""
    from pipeline import cli
    from pipeline.cli import publish

    def command(args):
        interrupts._state["pending"] = signal.SIGTERM  # what the handler records
        raise error

    monkeypatch.setattr(publish, "cmd_verify", command)  # the parser binds it when built
    try:
        assert cli.main(["verify", "anything"]) == 143
    finally:
        interrupts.acknowledge()  # nothing pending for the tests after this one
    assert capsys.readouterr().err.strip() == "staf: interrupted; nothing was changed"


def test_a_compute_pool_left_by_an_interrupt_does_not_wait_for_its_work():
    """``with ThreadPoolExecutor()`` waits on its way out for all it was given (a STAF
    fit stopped by SIGTERM went on fitting for seconds); :func:`interrupts.thread_pool`
    left by an interrupt cancels what had not started and leaves the running task."""
    import threading

    release = threading.Event()
    started = threading.Event()

    def work():
        started.set()
        release.wait(60)
        return "done"

    with pytest.raises(KeyboardInterrupt):
        with interrupts.thread_pool(1) as pool:
            running = pool.submit(work)
            queued = [pool.submit(work) for _ in range(3)]
            started.wait(10)
            raise KeyboardInterrupt
    assert not running.done()  # left running, not waited for
    assert all(f.cancelled() for f in queued)
    release.set()
    assert running.result(timeout=10) == "done"
    with interrupts.thread_pool(2) as pool:  # left normally: it waits, as the plain one
        finished = [pool.submit(lambda: 1) for _ in range(4)]
    assert all(f.done() for f in finished)
