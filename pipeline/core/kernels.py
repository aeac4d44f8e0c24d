"""The STAF fit's compiled kernels (``_eq6.c``, ``_grid.c``): loading and running them.

They are plain C functions in one library, built with the package (setuptools
compiles ``pipeline.core._kernels``; ``make setup`` in a checkout), called through
ctypes. ctypes releases the GIL for the call, so a pool of Python threads runs a
kernel on ranges of pixels on every core; ahead-of-time compiled, they cost a fit
no JIT start-up or cache load (numba's took 0.6 s of every ``staf fit staf``).
"""

from __future__ import annotations

import ctypes
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from .errors import StafError

#: Pixels the threads of a kernel call claim at a time: small enough that threads
#: which draw slow pixels (several starts) take fewer chunks, large enough that the
#: claims cost nothing.
CHUNK_PIXELS = 64

_I64, _F64, _PTR = ctypes.c_int64, ctypes.c_double, ctypes.c_void_p

#: Each kernel's result and argument types.
_SIGNATURES = {
    "staf_eq6_solve": (ctypes.c_int, [_PTR, _I64, _I64, _PTR, _I64, _PTR, _PTR, _PTR, _I64,
                                      _F64, _F64, _PTR, _PTR, _PTR, _I64, _PTR, _PTR, _I64,
                                      _PTR, _PTR, _I64, _PTR, _I64, _I64, _F64, _F64, _F64,
                                      _PTR]),
    "staf_eq6_screen": (ctypes.c_int, [_PTR, _I64, _I64, _PTR, _I64, _PTR, _I64, _PTR, _I64,
                                       _PTR, _PTR]),
    "staf_evaluate": (ctypes.c_int, [_PTR, _I64, _I64, _PTR, _PTR, _PTR, _PTR, _I64,
                                     ctypes.c_float, _PTR, _I64, _F64, _F64, _PTR]),
    "staf_nearest_valid": (ctypes.c_int, [_I64, _I64, _PTR, _PTR]),
    "staf_regions": (ctypes.c_int64, [_I64, _I64, _PTR, _PTR, _PTR]),
}

_LOADED: dict = {}
# A forked child has the library but not the pool's threads: it loads afresh.
os.register_at_fork(after_in_child=_LOADED.clear)


def loaded() -> dict:
    """``{"lib": the ctypes library, "threads": n, "pool": ThreadPoolExecutor}``, loaded
    once per process.

    Raises
    ------
    StafError
        The library was never built, or is older than its sources (a checkout whose
        C changed since ``make setup``).
    """
    if not _LOADED:
        try:
            from . import _kernels
        except ImportError as exc:
            raise StafError("pipeline.core._kernels, the STAF fit's compiled kernels, is not "
                            "built: run `make setup` (or `pip install -e .`) in the "
                            "checkout") from exc
        library = Path(_kernels.__file__)
        built = library.stat().st_mtime
        for source in sorted(Path(__file__).parent.glob("_*.c")):
            if source.stat().st_mtime > built:
                raise StafError(f"{library.name} is older than {source.name}: rebuild it "
                                "with `make setup` (or `pip install -e .`)")
        lib = ctypes.CDLL(str(library))
        for name, (restype, argtypes) in _SIGNATURES.items():
            getattr(lib, name).restype = restype
            getattr(lib, name).argtypes = argtypes
        threads = os.process_cpu_count() or 1
        _LOADED.update(lib=lib, threads=threads,
                       pool=ThreadPoolExecutor(threads, thread_name_prefix="staf-kernel"))
    return _LOADED


def _address(arg):
    if not isinstance(arg, np.ndarray):
        return arg
    if not arg.flags.c_contiguous:
        raise ValueError("a kernel's arrays must be C-contiguous")
    return arg.ctypes.data


def call(name: str, *args):
    """``name(*args)`` in this thread: arrays by address (the caller keeps them alive and
    C-contiguous, of the kernel's types), numbers as they are."""
    return getattr(loaded()["lib"], name)(*map(_address, args))


def run_pixels(name: str, n_pix: int, *args) -> None:
    """``name(next, n_pix, chunk, *args)`` on every thread at once, this one included:
    the threads claim chunks of the ``n_pix`` pixels from the shared counter ``next``
    until none is left (one ctypes call per thread, the balance inside). ``args`` as
    :func:`call`'s. Each pixel is computed by one thread, in the same operations
    whichever, so the result does not depend on the split."""
    kernels = loaded()
    fn = getattr(kernels["lib"], name)
    counter = np.zeros(1, np.int64)
    args = [counter.ctypes.data, n_pix, CHUNK_PIXELS, *map(_address, args)]
    helpers = min(kernels["threads"], -(-n_pix // CHUNK_PIXELS)) - 1
    others = [kernels["pool"].submit(fn, *args) for _ in range(helpers)]
    codes = [fn(*args)] + [f.result() for f in others]
    if any(codes):
        raise MemoryError(f"{name}: out of memory for its work rows")
