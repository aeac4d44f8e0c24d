"""Dask (``dask.distributed``) for the stages that scale out: the client, the parts folder.

:func:`dask_client` gives a client for ``--scheduler ADDRESS`` (an existing
cluster), ``--workers N`` (a local cluster of N single-threaded worker
processes) or neither (None: in-process). Stages send out tasks that read
their inputs from the stage folders themselves and write their results as
part files into a parts folder (:func:`claim_parts`), so a rerun after a
crash skips finished work; a task on a lost worker is rescheduled by Dask,
and a failed one is retried (``RETRIES``).
"""

from __future__ import annotations

import contextlib
import json
import shutil
from pathlib import Path

from .errors import InputError

RETRIES = 2


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None):
    """A ``distributed.Client`` for the options, or None (in-process)."""
    if scheduler and workers:
        raise InputError("give --scheduler or --workers, not both")
    if not scheduler and not workers:
        yield None
        return
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise InputError("dask.distributed is not installed (pip install 'dask[distributed]')"
                         ) from None
    if workers is not None and workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    if scheduler:
        try:
            client = Client(scheduler, timeout="10s")
        except OSError as exc:
            raise InputError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        with client:
            yield client
        return
    # One thread per worker: the compiled kernels bring their own threads.
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        yield client


def claim_parts(parts_dir: Path, inputs: dict) -> None:
    """Make ``parts_dir`` the parts folder of ``inputs``: parts left there by other
    inputs (another capture, other options) must not pass for finished work."""
    parts_dir.mkdir(parents=True, exist_ok=True)
    text = json.dumps(inputs, sort_keys=True, default=str)
    stamp = parts_dir / "inputs.json"
    if not stamp.is_file() or stamp.read_text() != text:
        for old in parts_dir.iterdir():
            if old.is_dir():
                shutil.rmtree(old)
            elif old != stamp:
                old.unlink()
        stamp.write_text(text)
