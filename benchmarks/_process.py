"""Measuring a command as a new process: wall seconds and peak resident memory.

Shared by the benchmarks that time whole ``staf`` commands (``bench_synthesize.py``,
``bench_studio.py``) and by ``tests/test_studio_1k.py``; a benchmark imports it after
putting ``benchmarks/`` on ``sys.path``, as ``bench_brdf_scale.py`` imports
``bench_brdf``.

The peak is ``wait4``'s ``ru_maxrss`` of the child: on Linux the largest resident set of
the child and of every descendant it waited for (Storm's and Cycles' worker processes,
Xvfb, Chromium), each on its own, not their sum: the figure the issue's "4 GiB a
process" limit is about.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class Measured:
    """A finished process: its exit status, wall seconds, peak RSS (MiB) and output."""

    argv: list[str]
    returncode: int
    seconds: float
    peak_mib: float
    stdout: str
    stderr: str

    def error_line(self) -> str:
        """The last non-empty line of stderr (a ``staf`` command's one-line reason)."""
        lines = [line.strip() for line in self.stderr.splitlines() if line.strip()]
        return lines[-1] if lines else f"exit status {self.returncode}"


class StafFailed(SystemExit):
    """A ``staf`` command exited non-zero (a ``SystemExit`` whose message names it and
    ends with its stderr's tail); ``measured`` holds the process."""

    def __init__(self, message: str, measured: Measured):
        super().__init__(message)
        self.measured = measured


def measure(argv, *, cwd: str | os.PathLike | None = None, env: dict | None = None,
            timeout: float | None = None) -> Measured:
    """Run ``argv`` as a new process (stdout and stderr to temporary files, so that a
    talkative one never blocks on a full pipe) and measure it. ``timeout``: seconds
    after which it is killed (``returncode`` -9)."""
    argv = [str(a) for a in argv]
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        start = time.perf_counter()
        child = subprocess.Popen(argv, cwd=cwd, env=env, stdin=subprocess.DEVNULL,
                                 stdout=out, stderr=err)
        # Popen.wait would reap the child before wait4 reads its usage: a timer kills it.
        timer = threading.Timer(timeout, child.kill) if timeout is not None else None
        if timer:
            timer.start()
        try:
            _, status, usage = os.wait4(child.pid, 0)
        finally:
            if timer:
                timer.cancel()
        seconds = time.perf_counter() - start
        child.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        return Measured(argv, child.returncode, seconds, usage.ru_maxrss / 1024,
                        out.read().decode(errors="replace"),
                        err.read().decode(errors="replace"))


def staf_process(code: str | os.PathLike, *args: str,
                 timeout: float | None = None) -> Measured:
    """``python -m pipeline ARGS`` from checkout ``code`` (its folder first on
    ``PYTHONPATH``, run in it), with this interpreter, measured; never raises for a
    failing command."""
    env = {**os.environ, "PYTHONPATH": str(code)}
    return measure([sys.executable, "-m", "pipeline", *args], cwd=code, env=env,
                   timeout=timeout)


def run_staf(code: str | os.PathLike, *args: str) -> tuple[float, float]:
    """Run ``python -m pipeline ARGS`` from checkout ``code``: wall seconds and peak RSS
    (MiB) of that process. A failing command raises :class:`StafFailed` (a
    ``SystemExit`` with the tail of its stderr)."""
    done = staf_process(code, *args)
    if done.returncode:
        raise StafFailed(f"staf {' '.join(args)} from {code} failed:\n{done.stderr[-2000:]}",
                         done)
    return done.seconds, done.peak_mib
