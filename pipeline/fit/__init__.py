"""Fitting stage: captures -> TSV-BRDF (paper section 4.2) -> STAF model (section 5.3).

``brdf_fit`` (per frame, from a calibrated capture), ``staf_fit`` (the STAF
factorization), ``multi`` (several temporal curve sets), ``cluster`` (the
same work on a Dask cluster).
"""

from .staf_fit import FitOptions, FitReport, ParameterReport, fit_staf

__all__ = ["FitOptions", "FitReport", "ParameterReport", "fit_staf"]
