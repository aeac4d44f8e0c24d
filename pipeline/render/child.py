"""A renderer in a child process that answers one JSON line per request (Storm, Cycles).

Storm's ``pxr`` and Blender's cannot share a process with usd-core's, so each runs
its own worker script (:mod:`pipeline.render.storm_worker`,
:mod:`pipeline.render.cycles_worker`) on stdin/stdout. :class:`ChildProcess` starts
one, reads its greeting, sends requests and reads the answers, with the worker's
last log line as the reason when it dies or hangs.
"""

from __future__ import annotations

import json
import select
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from ..core.errors import StafError


class ChildProcess:
    """``python WORKER`` with ``env``; ``hello``: its first answer (use as a context
    manager, or :meth:`close`). ``name``: what the errors call it ("Storm", "Cycles").

    Raises
    ------
    StafError
        When it does not answer within ``start_timeout`` seconds, or says it cannot start.
    """

    def __init__(self, worker: Path, env: dict[str, str], name: str, *,
                 start_timeout: float = 120.0):
        self.label = name
        self._tmp = Path(tempfile.mkdtemp(prefix=f"staf-{name.lower()}-"))
        self._log = open(self._tmp / "worker.log", "w+b")  # closed in close()
        self.warnings: list[str] = []
        try:
            self._proc = subprocess.Popen(
                [sys.executable, str(worker)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                stderr=self._log, text=True, env=env)
            self.hello = self._read(start_timeout, "start")
        except BaseException:
            self.close(wait=False)
            raise
        if not self.hello.get("ok"):
            self.close()
            raise StafError(f"{name} could not start: {self.hello.get('error')}")

    @property
    def scratch(self) -> Path:
        """A folder of this process's own (its frames), removed on :meth:`close`."""
        return self._tmp

    def ask(self, request: dict, timeout: float, what: str) -> dict:
        """Send ``request`` and return the answer (``what``: the request, for errors)."""
        self._proc.stdin.write(json.dumps(request) + "\n")
        self._proc.stdin.flush()
        return self._read(timeout, what)

    def _read(self, timeout: float, what: str) -> dict:
        while True:
            ready, _, _ = select.select([self._proc.stdout], [], [], timeout)
            line = self._proc.stdout.readline() if ready else ""
            if not line:
                if not ready:
                    self._proc.kill()
                self._proc.wait(timeout=30)
                self._log.seek(0)
                tail = [ln for ln in self._log.read().decode("utf-8", "replace").splitlines()
                        if ln.strip()]
                reason = tail[-1].strip() if tail else (f"no answer in {timeout:g} s"
                                                        if not ready else "it exited")
                raise StafError(f"{self.label} {what} failed: {reason}")
            if line.startswith("{"):  # a library may print its own lines before an answer
                return json.loads(line)

    def close(self, *, wait: bool = True) -> None:
        """End the child: asked to (its stdin closed), it finishes the frame it is on;
        ``wait=False`` (left by an error or an interrupt) kills it, which takes no time
        (a Storm frame can take seconds, and a stopped run must not wait for one)."""
        proc = getattr(self, "_proc", None)
        if proc is not None and proc.poll() is None and wait:
            try:
                proc.stdin.close()
                proc.wait(timeout=60)
            except (OSError, subprocess.TimeoutExpired):
                pass  # killed below
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
        self._log.close()
        shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close(wait=exc[0] is None)
        return False


__all__ = ["ChildProcess"]
