"""What native code prints: OpenUSD's and other C++ libraries' messages on file
descriptor 2, kept off the user's stderr where a reader turns them into one-line errors
(:mod:`pipeline.core.usd_stage`) or drops them."""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from collections.abc import Iterator


@contextlib.contextmanager
def captured_stderr() -> Iterator[list[str]]:
    """What C++ code writes to file descriptor 2 inside the block, as lines (the list is
    filled on leaving). Python's own ``sys.stderr`` is left alone."""
    lines: list[str] = []
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            lines.extend(sink.read().decode(errors="replace").splitlines())
