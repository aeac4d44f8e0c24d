"""OpenEXR reading and writing of named float channels.

Images are stored top row first (EXR convention); arrays here are
``(H, W)`` with row 0 the top row.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import OpenEXR

from .errors import InputError, StafError
from .folders import atomic_output_file, write_failure_reason


def write_exr(
    path: str | os.PathLike,
    channels: Mapping[str, np.ndarray],
    *,
    half: bool = False,
    attributes: Mapping[str, str] | None = None,
    compression: str = "zip",
) -> None:
    """Write ``channels`` (name -> ``(H, W)`` array) to a ZIP-compressed EXR.

    Parameters
    ----------
    path
        Destination. Written to a temporary file beside it first, then
        renamed, so a crash never leaves a truncated image.
    channels
        Channel name to 2-D array; all arrays share one shape.
    half
        Store every channel as 16-bit half float. Boolean arrays (masks) and
        float16 arrays are always stored as half (masks as 0/1); others as
        32-bit float unless ``half``.
    attributes
        Extra string header attributes (provenance, units).
    compression
        Lossless ``"zip"`` (smooth data: maps, curves) or ``"piz"`` (noisy
        photographs: smaller and about 3x faster there).
    """
    path = Path(path)
    shapes = {np.shape(a) for a in channels.values()}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise ValueError(f"{path}: channels must be 2-D arrays of one shape, got {sorted(shapes)}")
    data = {
        name: np.ascontiguousarray(
            a, dtype=np.float16 if half or np.asarray(a).dtype in (bool, np.float16)
            else np.float32
        )
        for name, a in channels.items()
    }
    codecs = {"zip": OpenEXR.ZIP_COMPRESSION, "piz": OpenEXR.PIZ_COMPRESSION}
    if compression not in codecs:
        raise ValueError(f"{path}: unknown compression {compression!r}")
    header = {"compression": codecs[compression], "type": OpenEXR.scanlineimage}
    for key, value in (attributes or {}).items():
        header[key] = str(value)
    with atomic_output_file(path, overwrite=True) as tmp:
        tmp.touch()  # an unwritable folder as the OSError it is (OpenEXR's names no cause)
        try:
            with OpenEXR.File(header, data) as exr:
                exr.write(str(tmp))
        except RuntimeError as exc:
            # OpenEXR's message ends with the system's reason ("... No space left on device.")
            reason = write_failure_reason(path) or str(exc).strip().rstrip(".").split(". ")[-1]
            raise StafError(f"{path}: could not be written ({reason})") from None


def read_exr(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read every channel of an EXR as ``float32`` ``(H, W)`` arrays.

    Raises
    ------
    InputError
        When the file is missing or not a readable EXR.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such EXR file")
    try:
        with OpenEXR.File(str(path), separate_channels=True) as exr:
            return {
                name: np.asarray(ch.pixels, dtype=np.float32)
                for name, ch in exr.channels().items()
            }
    except InputError:
        raise
    except Exception as exc:  # OpenEXR raises bare RuntimeError/OSError
        raise InputError(f"{path}: not a readable EXR file ({exc})") from None


def read_exr_channels(path: str | os.PathLike, names: tuple[str, ...]) -> np.ndarray:
    """Read the named channels of an EXR, stacked last: ``(H, W, len(names))``.

    Raises
    ------
    InputError
        When a channel is missing.
    """
    channels = read_exr(path)
    missing = [n for n in names if n not in channels]
    if missing:
        raise InputError(
            f"{path}: missing channel(s) {', '.join(missing)} (has {', '.join(sorted(channels))})"
        )
    return np.stack([channels[n] for n in names], axis=-1)


@contextlib.contextmanager
def image_input(path: str | os.PathLike):
    """An OpenImageIO ``ImageInput`` on ``path`` (any format it reads), closed afterwards.

    Raises
    ------
    InputError
        When the file is missing or not a readable image.
    """
    from .interrupts import native

    oiio = native("OpenImageIO")

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such image")
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise InputError(f"{path}: cannot read the image ({oiio.geterror().strip()})")
    try:
        yield inp
    finally:
        inp.close()


def read_exr_interleaved(path: str | os.PathLike, rows: tuple[int, int] | None = None
                         ) -> tuple[np.ndarray, tuple[str, ...]]:
    """Every channel of an EXR in one ``(H, W, C)`` array, as the file interleaves them
    (``rows``: only rows ``first:stop``, row 0 the top one, decoding only the scanline
    blocks that hold them; ``(stop - first, W, C)``).

    Half channels stay half (``float16``: a camera image of the paper's dome, 1300x1030
    pixels x 80 lights x RGB, is 643 MB so and 1.3 GB as ``float32``); a file with any
    other channel type is read as ``float32``. One decode (OpenImageIO, on its threads)
    and no per-channel copies.

    Returns
    -------
    ``(pixels, names)``: the array and its channel names in order.

    Raises
    ------
    InputError
        When the file is missing or unreadable.
    """
    from .interrupts import native

    oiio = native("OpenImageIO")

    with image_input(path) as inp:
        spec = inp.spec()
        formats = list(spec.channelformats) or [spec.format]
        half = all(f == oiio.HALF for f in formats)
        y0, y1 = (0, spec.height) if rows is None else rows
        if not 0 <= y0 < y1 <= spec.height:
            raise InputError(f"{path}: rows {y0}:{y1} are outside its {spec.height} rows")
        pixels = inp.read_scanlines(0, 0, spec.y + y0, spec.y + y1, 0, 0, spec.nchannels,
                                    oiio.HALF if half else oiio.FLOAT)
        if pixels is None:
            raise InputError(f"{path}: rows {y0}:{y1} unreadable ({inp.geterror()})")
    pixels = np.asarray(pixels).reshape(y1 - y0, spec.width, spec.nchannels)
    return pixels, tuple(spec.channelnames)


def read_exr_rows(path: str | os.PathLike, y0: int, y1: int) -> dict[str, np.ndarray]:
    """Read rows ``y0:y1`` (row 0 the top row) of every channel of a scanline EXR.

    Only the scanline blocks that hold those rows are decompressed
    (OpenImageIO), so a worker can take a band of a large frame without
    holding the whole frame.

    Returns
    -------
    dict
        Channel name -> ``(y1 - y0, W)`` ``float32`` array.

    Raises
    ------
    InputError
        When the file is missing or unreadable, or the rows are outside it.
    """
    pixels, names = read_exr_interleaved(path, (y0, y1))
    pixels = pixels.astype(np.float32, copy=False)
    return {name: pixels[..., c] for c, name in enumerate(names)}
