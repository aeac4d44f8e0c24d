"""Running fits on a Dask cluster (``dask.distributed``), not a home-made scheduler.

:func:`dask_client` gives a client for ``--scheduler ADDRESS`` (an existing
cluster), ``--workers N`` (a local cluster of N single-threaded worker
processes) or neither (None: in-process). Work goes out as tasks that read
their inputs from the stage folders themselves and write their result as one
part file each into a parts folder; the client only gathers small reports
and assembles the parts at the end. A part that exists is not recomputed, so
a rerun after a crash skips finished work; a task on a lost worker is
rescheduled by Dask, and a failed one is retried (``RETRIES``).
"""

from __future__ import annotations

import contextlib
import json
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..core.errors import InputError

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
    # One thread per worker: the compiled kernels and BLAS bring their own threads.
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        yield client


def _claim_parts(parts_dir: Path, inputs: dict) -> None:
    """Make ``parts_dir`` the parts folder of ``inputs``: parts left there by other
    inputs (another capture, other options) must not pass for finished work."""
    parts_dir.mkdir(parents=True, exist_ok=True)
    text = json.dumps(inputs, sort_keys=True, default=str)
    stamp = parts_dir / "inputs.json"
    if not stamp.is_file() or stamp.read_text() != text:
        for old in parts_dir.iterdir():
            if old != stamp and old.is_file():
                old.unlink()
        stamp.write_text(text)


# ------------------------------------------------------------------ the BRDF fit, per frame
_OBSERVATIONS: dict = {}  # per worker process: the capture's geometry, built once


def _observations(capture_dir: str, options):
    from .brdf_fit import CaptureObservations

    key = (capture_dir, json.dumps(asdict(options), sort_keys=True))
    if key not in _OBSERVATIONS:
        _OBSERVATIONS.clear()
        _OBSERVATIONS[key] = CaptureObservations(capture_dir, options)
    return _OBSERVATIONS[key]


def brdf_frame_part(capture_dir: str, options, unit: str, part: str) -> dict:
    """Fit one frame on a worker into ``part`` (.npz); its report entry. Skips a finished part."""
    import time

    from .brdf_fit import estimate_frame

    part = Path(part)
    if part.is_file():
        with np.load(part, allow_pickle=False) as data:
            return json.loads(str(data["entry"]))
    t0 = time.perf_counter()
    obs = _observations(capture_dir, options)
    rho, rho_var, usable = obs.frame(unit)
    out, ok, lobe, entry = estimate_frame(rho, rho_var, usable, obs.geometry, options)
    entry["unit"], entry["seconds"] = unit, round(time.perf_counter() - t0, 3)
    entry["worker_pid"] = os.getpid()
    tmp = part.with_name(f".{part.stem}.{os.getpid()}.tmp.npz")
    np.savez(tmp, values=out, valid=ok, lobe=lobe, entry=json.dumps(entry, default=float))
    os.replace(tmp, part)  # a part is there whole or not at all
    return entry


def run_brdf_frames(client, capture_dir, options, frames, parts_dir: Path, progress=None):
    """Every frame as a task; returns ``[(values, valid, lobe, entry)]`` in frame order."""
    from distributed import as_completed

    _claim_parts(parts_dir, {"capture": str(Path(capture_dir).resolve()),
                             "frames": list(frames), "options": asdict(options)})
    parts = [str(parts_dir / f"frame_{f:04d}.npz") for f in range(len(frames))]
    futures = [client.submit(brdf_frame_part, str(capture_dir), options, unit, part,
                             key=f"staf-brdf-{Path(part).stem}-{abs(hash(str(parts_dir)))}",
                             retries=RETRIES, pure=False)
               for unit, part in zip(frames, parts, strict=True)]
    for done, _future in enumerate(as_completed(futures), start=1):
        if progress is not None:
            progress(done, len(frames))
    client.gather(futures)  # raises the first task error, if any
    results = []
    for part in parts:
        with np.load(part, allow_pickle=False) as data:
            results.append((data["values"], data["valid"], data["lobe"],
                            json.loads(str(data["entry"]))))
    return results


# ------------------------------------------------------------------ the STAF fit, per parameter
_TSV: dict = {}  # per worker process: the TSV-BRDF folder it read last


def staf_parameter_part(tsv_dir: str, options, k: int, part: str):
    """Fit parameter ``k`` on a worker (reading the folder itself) into ``part``; the
    ``(factors, report)`` pair. Skips a finished part."""
    import pickle

    from threadpoolctl import threadpool_limits

    from ..core.tsv import TsvBrdf
    from .staf_fit import fit_one_parameter

    part = Path(part)
    if part.is_file():
        return pickle.loads(part.read_bytes())
    if tsv_dir not in _TSV:
        _TSV.clear()
        _TSV[tsv_dir] = TsvBrdf.read(tsv_dir)
    with threadpool_limits(limits=1, user_api="blas"):
        result = fit_one_parameter(_TSV[tsv_dir], k, options)
    tmp = part.with_name(f".{part.stem}.{os.getpid()}.tmp")
    tmp.write_bytes(pickle.dumps(result))
    os.replace(tmp, part)
    return result


def run_staf_parameters(client, tsv, options, progress=None, parts_dir: Path | None = None):
    """The five parameters as tasks; ``[(factors, report)]`` in parameter order."""
    import tempfile

    from distributed import as_completed

    from ..core.params import N_PARAMETERS, PARAMETER_NAMES

    if tsv.path is None:
        raise InputError("a fit on a cluster reads the TSV-BRDF from its folder; this one "
                         "was built in memory")
    own = parts_dir is None
    parts_dir = Path(tempfile.mkdtemp(prefix="staf-fit-parts-")) if own else Path(parts_dir)
    _claim_parts(parts_dir, {"tsv": tsv.path, "options": asdict(options)})
    futures = [client.submit(staf_parameter_part, tsv.path, options, k,
                             str(parts_dir / f"parameter_{k}.pickle"), retries=RETRIES,
                             pure=False, key=f"staf-fit-{k}-{abs(hash(str(parts_dir)))}")
               for k in range(N_PARAMETERS)]
    h, w = tsv.shape
    for future in as_completed(futures):
        if progress is not None:
            k = futures.index(future)
            progress(PARAMETER_NAMES[k], h * w, h * w)
    results = client.gather(futures)
    if own:
        import shutil

        shutil.rmtree(parts_dir, ignore_errors=True)
    return results
