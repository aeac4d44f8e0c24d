"""Fitting stage: TSV-BRDF stack -> STAF model (paper section 5.3)."""

from .staf_fit import FitOptions, FitReport, ParameterReport, fit_staf

__all__ = ["FitOptions", "FitReport", "ParameterReport", "fit_staf"]
