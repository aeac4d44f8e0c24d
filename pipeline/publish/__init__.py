"""Publishing stage: the TimeVaryingMaterial USD schema and versioned assets.

Importing the package registers the codeless schema plugin in ``usd_schemas/``
with USD (see :mod:`pipeline.core.shading.schema`).
"""

from ..core.shading.schema import register as _register

_register()
