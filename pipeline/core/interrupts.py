"""Interrupts that never leave an output half-changed, and never go unnoticed.

A run stopped by SIGINT (Ctrl-C) or SIGTERM (a farm's kill) must either have
changed nothing (exit 130 / 143) or have finished what it changed and say so
(exit 0). Two things stand in the way. Outputs are committed by renames, and an
interrupt between two of them (a published version and the ``latest``
pointer) would leave the first without the second: :func:`deferred` holds
interrupts over such a section. And a ``KeyboardInterrupt`` raised while
OpenUSD loads its Python modules is caught by its module loader and printed
as a warning, so the run would go on as if nothing happened: the handler
installed here also records every interrupt, and :func:`check` (called by
every commit, :mod:`pipeline.core.folders`) raises it again before anything
is committed.
"""

from __future__ import annotations

import atexit
import contextlib
import importlib
import os
import signal
import sys
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

#: Exit status of a run stopped by each signal (128 + its number, as shells report it).
EXIT_STATUS = {signal.SIGINT: 130, signal.SIGTERM: 143}
#: What a run stopped before it changed anything says.
NOTHING_CHANGED = "staf: interrupted; nothing was changed"

_state = {"pending": None, "received": None, "deferring": 0, "starting": False}
_committed: list[Path] = []
_cleanups: list = []


def install() -> None:
    """Handle SIGINT and SIGTERM in this process (the main thread only; a signal the
    process was started ignoring, as shells start background jobs, stays ignored)."""
    if threading.current_thread() is not threading.main_thread():
        return
    for sig in EXIT_STATUS:
        if signal.getsignal(sig) is not signal.SIG_IGN:  # a background job's stays ignored
            signal.signal(sig, _handler)
    _state.update(pending=None, received=None, deferring=0, starting=False)
    _committed.clear()
    # An interrupt raised inside a C callback (numba loading its cache through ctypes) is
    # "ignored" with a traceback on stderr; it is recorded here, and check() raises it.
    default = sys.__unraisablehook__
    sys.unraisablehook = lambda u: None if u.exc_type is KeyboardInterrupt else default(u)


def _handler(signum, frame) -> None:
    _state["pending"] = _state["received"] = signal.Signals(signum)
    if _state["starting"]:  # nothing changed yet, and nothing to unwind
        os.write(2, f"{NOTHING_CHANGED}\n".encode())  # not re-entering print
        exit_now(EXIT_STATUS[signal.Signals(signum)])
    if not _state["deferring"]:
        raise KeyboardInterrupt


def pending() -> signal.Signals | None:
    """The signal received and not yet acted on, if any."""
    return _state["pending"]


def received() -> signal.Signals | None:
    """The signal this run received, if any, acted on or not (:func:`acknowledge` leaves
    it): the run was stopped."""
    return _state["received"]


def check() -> None:
    """Raise ``KeyboardInterrupt`` if an interrupt was received (even one that some
    library swallowed): called before anything is committed."""
    if _state["pending"] is not None:
        raise KeyboardInterrupt


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Hold interrupts over a section that commits outputs (renames that belong
    together); an interrupt received before it starts stops it before the first
    (nested sections are part of the outer one)."""
    if not _state["deferring"]:
        check()
    with held():
        yield


@contextlib.contextmanager
def starting() -> Iterator[None]:
    """A command's start-up, before it has changed anything: an interrupt ends the
    process at once, saying so (exit 130 / 143). For loading OpenUSD's modules, whose
    loader swallows a ``KeyboardInterrupt`` (held instead, a SIGTERM waited up to a
    second for them on a loaded machine). Only for the ``staf`` process itself: the
    exit skips everything the caller would have run after."""
    _state["starting"] = True
    try:
        yield
    finally:
        _state["starting"] = False


@contextlib.contextmanager
def held() -> Iterator[None]:
    """Hold interrupts over a section that must not be cut short (a commit, the removal
    of a staging folder), whatever was received before."""
    _state["deferring"] += 1
    try:
        yield
    finally:
        _state["deferring"] -= 1


@contextlib.contextmanager
def thread_pool(max_workers: int, **kwargs) -> Iterator[ThreadPoolExecutor]:
    """A ``ThreadPoolExecutor`` whose block an interrupt (or any error) leaves at once.

    ``with ThreadPoolExecutor()`` waits, on its way out, for every task it was given: a
    STAF fit stopped by SIGTERM went on fitting its parameters for seconds. Left by an
    exception, this one cancels the tasks not started and does not wait for the running
    ones (the ``staf`` command then exits without joining them: :func:`pipeline.cli.main`);
    left normally, it waits, as the plain one does. For pools that compute; a pool that
    writes into a staging folder should finish its writes before the folder goes.
    """
    pool = ThreadPoolExecutor(max_workers, **kwargs)
    try:
        yield pool
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def interruptible(fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` in a thread of its own, waited for here, so that an
    interrupt acts at once while it runs: for one long call into a library that
    releases the GIL (a Mitsuba render: one ``mi.render`` of 128 spp took 5 s, and a
    signal handler runs only between Python's bytecodes). Interrupted, it raises
    ``KeyboardInterrupt`` and leaves the call to finish alone (a daemon thread)."""
    from concurrent.futures import Future, wait

    result: Future = Future()

    def run():
        # The signals go to the waiting thread, never into the call's own system calls.
        signal.pthread_sigmask(signal.SIG_BLOCK, tuple(EXIT_STATUS))
        try:
            result.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # handed to the waiting thread
            result.set_exception(exc)

    threading.Thread(target=run, name="staf-interruptible", daemon=True).start()
    # Waited for in short steps: a signal the kernel delivered to the other thread (or to
    # a library's) wakes no blocked wait here, but its handler runs at the next step.
    while not wait([result], timeout=_POLL_S).done:
        pass
    return result.result()


#: Seconds between the checks for a signal while :func:`interruptible` waits.
_POLL_S = 0.05


def at_exit(fn) -> None:
    """Run ``fn`` when the process ends: at the interpreter's exit (:mod:`atexit`), or at
    :func:`exit_now`, which skips atexit (a virtual display to stop, say)."""
    _cleanups.append(fn)
    atexit.register(fn)


def exit_now(status: int) -> None:
    """End the process at once with ``status``: the :func:`at_exit` cleanups run and
    the standard streams are flushed, but no thread is joined. For a run an interrupt
    stopped, its outputs settled: threads still computing what it will not use (a fit's
    parameters, a pool's queue, a render left by :func:`interruptible`) would hold the
    exit until they finish, and a farm's SIGKILL comes a grace period after SIGTERM."""
    for fn in reversed(_cleanups):
        with contextlib.suppress(Exception):
            fn()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(status)


def native(name: str):
    """The extension module ``name``, imported with interrupts held.

    A ``KeyboardInterrupt`` raised while a nanobind extension registers its types
    (OpenImageIO, Mitsuba, Dr.Jit) aborts the process ("Critical nanobind error"),
    and an abort runs no cleanup: a publish stopped that way left its staging folder
    behind. Held, the interrupt is raised once the import is done (outside a commit:
    waiting for the next :func:`check` let a Mitsuba render stopped during its import
    run its whole frame first, 3-4 s).
    """
    module = sys.modules.get(name)
    if module is None:
        with uncut():
            module = importlib.import_module(name)
    return module


@contextlib.contextmanager
def uncut() -> Iterator[None]:
    """Hold interrupts over a section a ``KeyboardInterrupt`` must not cut (a nanobind
    extension registering its types), then raise one received meanwhile, unless inside
    a commit (:func:`deferred`)."""
    with held():
        yield
    if not _state["deferring"]:
        check()


def acknowledge() -> None:
    """The caller has dealt with the interrupt received (and said what it kept)."""
    _state["pending"] = None
    _committed.clear()


def record_committed(path: str | Path) -> None:
    """Note that ``path`` (an output a user sees) was written completely (once: a
    checkpoint rewritten every frame is one output)."""
    if Path(path) not in _committed:
        _committed.append(Path(path))


def committed() -> list[Path]:
    """The outputs this run has committed so far, in order."""
    return list(_committed)
