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

import contextlib
import importlib
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

#: Exit status of a run stopped by each signal (128 + its number, as shells report it).
EXIT_STATUS = {signal.SIGINT: 130, signal.SIGTERM: 143}

_state = {"pending": None, "deferring": 0}
_committed: list[Path] = []


def install() -> None:
    """Handle SIGINT and SIGTERM in this process (the main thread only; a signal the
    process was started ignoring, as shells start background jobs, stays ignored)."""
    if threading.current_thread() is not threading.main_thread():
        return
    for sig in EXIT_STATUS:
        if signal.getsignal(sig) is not signal.SIG_IGN:  # a background job's stays ignored
            signal.signal(sig, _handler)
    _state.update(pending=None, deferring=0)
    _committed.clear()
    # An interrupt raised inside a C callback (numba loading its cache through ctypes) is
    # "ignored" with a traceback on stderr; it is recorded here, and check() raises it.
    default = sys.__unraisablehook__
    sys.unraisablehook = lambda u: None if u.exc_type is KeyboardInterrupt else default(u)


def _handler(signum, frame) -> None:
    _state["pending"] = signal.Signals(signum)
    if not _state["deferring"]:
        raise KeyboardInterrupt


def pending() -> signal.Signals | None:
    """The signal received and not yet acted on, if any."""
    return _state["pending"]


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
def held() -> Iterator[None]:
    """Hold interrupts over a section that must not be cut short (a commit, the removal
    of a staging folder), whatever was received before."""
    _state["deferring"] += 1
    try:
        yield
    finally:
        _state["deferring"] -= 1


def native(name: str):
    """The extension module ``name``, imported with interrupts held.

    A ``KeyboardInterrupt`` raised while a nanobind extension registers its types
    (OpenImageIO, Mitsuba, Dr.Jit) aborts the process ("Critical nanobind error"),
    and an abort runs no cleanup: a publish stopped that way left its staging folder
    behind. Held, the interrupt waits for the next :func:`check`.
    """
    module = sys.modules.get(name)
    if module is None:
        with held():
            module = importlib.import_module(name)
    return module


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
