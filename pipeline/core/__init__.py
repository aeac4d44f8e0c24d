"""In-memory types every stage exchanges, and their folder formats.

Core imports no stage; stages import core.
"""

from .errors import FitError, InputError, StafError

# The rest on first use: ``staf`` imports core.errors and core.interrupts before
# anything else, and must not wait for numpy to handle Ctrl-C.
_LAZY = {"COLOR_PARAMETERS": "params", "N_PARAMETERS": "params", "PARAMETER_NAMES": "params",
         "parameter_index": "params", "PhiCurve": "phi", "StafModel": "staf",
         "TimeInfo": "times", "TsvBrdf": "tsv"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "COLOR_PARAMETERS",
    "N_PARAMETERS",
    "PARAMETER_NAMES",
    "FitError",
    "InputError",
    "PhiCurve",
    "StafError",
    "StafModel",
    "TimeInfo",
    "TsvBrdf",
    "parameter_index",
]
