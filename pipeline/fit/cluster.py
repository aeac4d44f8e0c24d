"""The STAF fit on a Dask cluster (:mod:`pipeline.core.cluster` gives the client).

``staf fit staf`` runs the bands of pixels (:func:`staged_tiles`): staged from
the TSV-BRDF folder by the workers, then screened and solved band by band per
parameter (:class:`ClusterRunner`), the image-wide steps on the client. (The
BRDF fit's frames go to the cluster from :mod:`pipeline.fit.brdf_fit`:
:func:`~pipeline.fit.brdf_fit.run_brdf_frames`.)

The client only gathers small reports and per-pixel maps and assembles the
parts at the end. A part that exists is not recomputed.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from dataclasses import asdict
from pathlib import Path

from ..core.cluster import RETRIES, claim_parts
from ..core.errors import InputError


# ------------------------------------------------------------------ the STAF fit, per band
def run_part(fn, part: str, *args):
    """Run ``fn(*args)`` on a worker into ``part`` (a pickle), unless a finished part is
    there already."""
    import pickle

    from threadpoolctl import threadpool_limits

    part = Path(part)
    if part.is_file():
        return None
    with threadpool_limits(limits=1, user_api="blas"):
        result = fn(*args)
    tmp = part.with_name(f".{part.stem}.{os.getpid()}.tmp")
    tmp.write_bytes(pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL))
    os.replace(tmp, part)  # a part is there whole or not at all
    return None


class ClusterRunner:
    """Runs the STAF fit's band tasks on a cluster (the ``run`` of
    :func:`pipeline.fit.staf_fit.fit_parameter`): one task per call, each
    writing its result into ``parts_dir/<phase>_<i>.pickle``; finished parts
    are not redone, failed tasks are retried, and the client reads the parts
    back in order."""

    def __init__(self, client, parts_dir: Path):
        self.client, self.parts_dir = client, Path(parts_dir)
        self._token = abs(hash(str(self.parts_dir)))

    def __call__(self, fn, calls, phase, tick=None, sizes=None):
        import pickle

        from distributed import as_completed

        parts = [self.parts_dir / f"{phase}_{i:04d}.pickle" for i in range(len(calls))]
        futures = [self.client.submit(run_part, fn, str(part), *call, retries=RETRIES,
                                      pure=False, key=f"staf-{phase}-{i}-{self._token}")
                   for i, (part, call) in enumerate(zip(parts, calls, strict=True))]
        for future in as_completed(futures):
            if tick is not None and sizes is not None:
                tick(sizes[futures.index(future)])
        self.client.gather(futures)  # raises the first task error, if any
        return [pickle.loads(part.read_bytes()) for part in parts]


@contextlib.contextmanager
def staged_tiles(tsv, options, parts_dir: Path | None = None, client=None):
    """Stage a TSV-BRDF folder into bands; yields ``(source, run)`` for
    :func:`pipeline.fit.staf_fit.fit_one_parameter`.

    ``tsv``: a :class:`~pipeline.core.tsv.TsvBrdf` or
    :class:`~pipeline.core.tsv.TsvHeader` read from a folder. With a
    ``client`` the bands are staged and fitted by its workers
    (:class:`ClusterRunner`), else here, one after another. The parts folder
    is stamped with the folder, its ``tsv.json`` and the options; parts of
    anything else are discarded. Without ``parts_dir`` a temporary folder is
    used and removed afterwards.
    """
    import tempfile

    from ..core.tsv import TsvBrdf
    from .tiles import FolderTiles, run_in_process, stage_band, tile_bands

    if tsv.path is None:
        raise InputError("a fit from bands reads the TSV-BRDF from its folder; this one "
                         "was built in memory")
    head = TsvBrdf.read_header(tsv.path)
    stat = (Path(tsv.path) / "tsv.json").stat()
    own = parts_dir is None
    parts_dir = Path(tempfile.mkdtemp(prefix="staf-fit-parts-")) if own else Path(parts_dir)
    try:
        claim_parts(parts_dir, {"tsv": head.path, "tsv.json": [stat.st_size, stat.st_mtime_ns],
                                 "options": asdict(options)})
        bands = tile_bands(head.shape, options.tile_pixels)
        (parts_dir / "bands").mkdir(exist_ok=True)
        source = FolderTiles(parts_dir / "bands", head.shape, head.n_frames, bands)
        run = ClusterRunner(client, parts_dir) if client is not None else run_in_process
        run(stage_band, [(source, head.path, head.frames, y0, y1) for y0, y1 in bands], "stage")
        yield source, run
    finally:
        if own:
            shutil.rmtree(parts_dir, ignore_errors=True)
