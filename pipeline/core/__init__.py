"""In-memory types every stage exchanges, and their folder formats.

Core imports no stage; stages import core.
"""

from .errors import FitError, InputError, StafError
from .params import COLOR_PARAMETERS, N_PARAMETERS, PARAMETER_NAMES, parameter_index
from .phi import PhiCurve
from .staf import StafModel
from .times import TimeInfo
from .tsv import TsvBrdf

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
