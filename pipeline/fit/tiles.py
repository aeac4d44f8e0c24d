"""Pixel tiles of a TSV-BRDF stack, the unit of work of the STAF fit.

A tile is a band of whole image rows. The fit (:mod:`pipeline.fit.staf_fit`)
asks a *tile source* for one parameter's observations of a band, or of a
list of pixels, always pixel-major: ``(P, F)`` values and validity, the
layout the per-pixel solvers run over.

- :class:`MemoryTiles` cuts them from a stack in memory (the in-process fit).
- :class:`FolderTiles` reads them from a parts folder into which
  :func:`stage_band` has copied a TSV-BRDF folder band by band (each band of
  every frame read through OpenImageIO's scanline reader, so no process ever
  holds a whole frame stack); readers memory-map the files, so a worker takes
  only the rows it works on.

Both give identical arrays for the same stack, so the fit is the same
wherever its tiles run.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..core.errors import InputError
from ..core.exr import read_exr_rows
from ..core.params import N_PARAMETERS, PARAMETER_NAMES
from ..core.tsv import TsvHeader, frame_parameters


def tile_bands(shape: tuple[int, int], tile_pixels: int) -> list[tuple[int, int]]:
    """Row bands ``[(y0, y1), ...]`` of about ``tile_pixels`` pixels covering ``(H, W)``."""
    h, w = shape
    rows = max(1, int(tile_pixels) // max(w, 1))
    return [(y0, min(y0 + rows, h)) for y0 in range(0, h, rows)]


def run_in_process(fn, calls, phase, tick=None, sizes=None):
    """The band tasks here, one after another: the ``run`` of a fit in memory
    (:class:`pipeline.fit.cluster.ClusterRunner` is a cluster's; ``phase`` names them there)."""
    return [fn(*call, tick=tick if sizes else None) for call in calls]


#: Share of the machine's memory a TSV-BRDF stack may take to be fitted from memory
#: (:func:`fits_in_memory`); the fit's own arrays are a few bands on top.
MEMORY_SHARE = 0.25


def fits_in_memory(header: TsvHeader, share: float = MEMORY_SHARE) -> bool:
    """Whether the stack of ``header`` (float32 values and a validity byte per
    parameter, frame and texel) takes at most ``share`` of this machine's physical
    memory: then it is read whole and fitted in-process, with no bands staged on disk."""
    h, w = header.shape
    stack = h * w * header.n_frames * N_PARAMETERS * (4 + 1)
    try:
        memory = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, OSError, ValueError):  # not POSIX: stage, as before
        return False
    return stack <= share * memory


def _pixel_major(frames: np.ndarray, step: int = 2048) -> np.ndarray:
    """``(F, rows, W)`` (any strides) as a C-contiguous ``(rows * W, F)`` copy: each frame
    gathered into rows first, then transposed ``step`` pixels at a time (one strided
    copy of the whole took 2.2x longer: every pixel's frames a frame's size apart)."""
    f = frames.shape[0]
    rows = np.ascontiguousarray(frames).reshape(f, -1)
    out = np.empty((rows.shape[1], f), rows.dtype)
    for start in range(0, rows.shape[1], step):
        out[start:start + step] = rows[:, start:start + step].T
    return out


class MemoryTiles:
    """Tiles of a :class:`~pipeline.core.tsv.TsvBrdf` held in memory."""

    def __init__(self, tsv):
        self._values, self._valid = tsv.values, tsv.valid
        self.shape = tuple(tsv.shape)
        self.n_frames = tsv.n_frames

    def block(self, k: int, y0: int, y1: int) -> tuple[np.ndarray, np.ndarray]:
        """Parameter ``k`` of rows ``y0:y1``: ``(P, F)`` float32 values, bool validity."""
        return (_pixel_major(self._values[:, y0:y1, :, k]),
                _pixel_major(self._valid[:, y0:y1, :, k]))

    def pixels(self, k: int, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Parameter ``k`` of the pixels ``index`` (flat, row-major): ``(n, F)`` arrays."""
        y, x = np.divmod(np.asarray(index, np.int64), self.shape[1])
        return (np.ascontiguousarray(self._values[:, y, x, k].T),
                np.ascontiguousarray(self._valid[:, y, x, k].T))


class FolderTiles:
    """Tiles staged into ``root`` by :func:`stage_band` (one ``.npy`` pair per band and
    parameter, pixel-major). Small and picklable: workers open the files themselves."""

    def __init__(self, root: str | os.PathLike, shape: tuple[int, int], n_frames: int,
                 bands: list[tuple[int, int]]):
        self.root = str(root)
        self.shape = tuple(shape)
        self.n_frames = int(n_frames)
        self.bands = [tuple(b) for b in bands]

    def _band_files(self, k: int, y0: int) -> tuple[Path, Path]:
        stem = Path(self.root) / f"band_{y0:05d}_{PARAMETER_NAMES[k]}"
        return stem.with_name(stem.name + ".values.npy"), stem.with_name(stem.name + ".valid.npy")

    def _open(self, k: int, y0: int):
        values, valid = self._band_files(k, y0)
        return np.load(values, mmap_mode="r"), np.load(valid, mmap_mode="r")

    def block(self, k: int, y0: int, y1: int) -> tuple[np.ndarray, np.ndarray]:
        """Parameter ``k`` of rows ``y0:y1`` (any rows, across bands): ``(P, F)`` arrays."""
        w = self.shape[1]
        values, valid = [], []
        for b0, b1 in self.bands:
            lo, hi = max(y0, b0), min(y1, b1)
            if lo >= hi:
                continue
            v, m = self._open(k, b0)
            values.append(v[(lo - b0) * w:(hi - b0) * w])
            valid.append(m[(lo - b0) * w:(hi - b0) * w])
        return np.concatenate(values), np.concatenate(valid)

    def pixels(self, k: int, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Parameter ``k`` of the pixels ``index`` (flat, row-major): ``(n, F)`` arrays."""
        index = np.asarray(index, np.int64)
        w = self.shape[1]
        values = np.empty((index.size, self.n_frames), np.float32)
        valid = np.empty((index.size, self.n_frames), bool)
        rows = index // w
        for b0, b1 in self.bands:
            here = np.flatnonzero((rows >= b0) & (rows < b1))
            if here.size:
                v, m = self._open(k, b0)
                values[here], valid[here] = v[index[here] - b0 * w], m[index[here] - b0 * w]
        return values, valid


def stage_band(tiles: FolderTiles, tsv_dir: str, frames: list[str], y0: int, y1: int,
               tick=None) -> None:
    """Copy rows ``y0:y1`` of every frame of a TSV-BRDF folder into ``tiles``' files.

    Reads each frame's band through :func:`~pipeline.core.exr.read_exr_rows`
    and decodes it as :meth:`TsvBrdf.read` does (:func:`frame_parameters`).
    Files appear whole (written beside, then renamed).

    Raises
    ------
    InputError
        Naming the frame file that lacks a channel or has the wrong width.
    """
    w = tiles.shape[1]
    n_frames = len(frames)
    p = (y1 - y0) * w
    values = np.empty((N_PARAMETERS, p, n_frames), np.float32)
    valid = np.empty((N_PARAMETERS, p, n_frames), bool)
    for f, name in enumerate(frames):
        file = Path(tsv_dir) / name
        frame_values, frame_valid = frame_parameters(read_exr_rows(file, y0, y1), file, f)
        if frame_values.shape[1] != w:
            raise InputError(f"{file}: frame {f} is {frame_values.shape[1]} pixels wide, "
                             f"tsv.json says {w}")
        values[:, :, f] = frame_values.reshape(p, N_PARAMETERS).T
        valid[:, :, f] = frame_valid.reshape(p, N_PARAMETERS).T
    for k in range(N_PARAMETERS):
        for file, array in zip(tiles._band_files(k, y0), (values[k], valid[k]), strict=True):
            tmp = file.with_name(f".{file.name}.{os.getpid()}.tmp.npy")
            np.save(tmp, array)
            os.replace(tmp, file)
