"""The parts folder of a fit: finished pieces kept beside the output for a rerun.

``staf fit brdf`` keeps one file per frame, ``staf fit staf`` one per band and
parameter (``docs/formats.md``), so that a run on a cluster that crashed picks
up what was finished. The folder lives beside the output as ``.OUT.parts``.
"""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Iterator
from pathlib import Path

from ..core.errors import FitError, InputError


def parts_dir(out: str | Path) -> Path:
    """Where the fit writing ``out`` keeps its finished parts."""
    out = Path(out)
    return out.parent / f".{out.name}.parts"


@contextlib.contextmanager
def kept_for_rerun(parts: Path, *, after_crash: bool) -> Iterator[Path]:
    """Around a fit: its parts are removed when it fails on bad input (nothing to resume),
    or on any failure unless ``after_crash`` (a cluster run, whose finished parts a rerun
    picks up). The caller calls :func:`done` once the output is written."""
    try:
        yield parts
    except BaseException as exc:
        if not after_crash or isinstance(exc, InputError | FitError):
            shutil.rmtree(parts, ignore_errors=True)
        raise


def done(parts: Path) -> None:
    """The output is written: no rerun needs the parts."""
    shutil.rmtree(parts, ignore_errors=True)
