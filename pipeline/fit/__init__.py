"""Fitting stage: captures -> TSV-BRDF (paper section 4.2) -> STAF model (section 5.3).

``brdf_fit`` (per frame, from a calibrated capture), ``staf_fit`` (the STAF
factorization), ``multi`` (several temporal curve sets), ``cluster`` (the
same work on a Dask cluster), ``downsample`` (MIP levels and coarser maps
fitted to what the fine texels average to).
"""

from .options import FitOptions

__all__ = ["FitOptions", "FitReport", "ParameterReport", "downsample_error",
           "fit_downsampled", "fit_staf", "levels_error", "mip_levels"]


def __getattr__(name: str):
    # The fit itself (its compiled kernels, scipy) loads on first use, not with its options.
    if name in ("FitReport", "ParameterReport", "fit_staf"):
        from . import staf_fit

        return getattr(staf_fit, name)
    if name in ("downsample_error", "fit_downsampled", "levels_error", "mip_levels"):
        from . import downsample

        return getattr(downsample, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
