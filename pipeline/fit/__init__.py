"""Fitting stage: captures -> TSV-BRDF (paper section 4.2) -> STAF model (section 5.3).

``brdf_fit`` (per frame, from a calibrated capture), ``staf_fit`` (the STAF
factorization), ``multi`` (several temporal curve sets), ``cluster`` (the
same work on a Dask cluster). Eq. 6 given phi (:mod:`pipeline.core.eq6`) and the
MIP levels fitted to what the fine texels average to
(:mod:`pipeline.core.downsample`) are in core: publishing uses them too.
"""

from .options import FitOptions

__all__ = ["FitOptions", "FitReport", "ParameterReport", "fit_staf"]


def __getattr__(name: str):
    # The fit itself (its compiled kernels, scipy) loads on first use, not with its options.
    if name in ("FitReport", "ParameterReport", "fit_staf"):
        from . import staf_fit

        return getattr(staf_fit, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
