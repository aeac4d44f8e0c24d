"""Editing stage: the paper's section 6 applications as model -> model edits.

Every edit takes a :class:`~pipeline.core.staf.StafModel` and returns a new
one (the input is never changed), with the edit appended to
``metadata["edits"]``; ``staf edit NAME MODEL_OR_ASSET --out MODEL_DIR``
writes it as a model folder.
"""

from .edits import control_rates, extrapolate, normalize, rates_from_mask, transfer
from .quilting import synthesize

__all__ = ["control_rates", "extrapolate", "normalize", "rates_from_mask", "synthesize",
           "transfer"]
