"""Publishing stage: the TimeVaryingMaterial USD schema and versioned assets.

Importing the package registers the codeless schema plugin in ``usd_schemas/``
with USD (see :mod:`pipeline.publish.schema`).
"""

from .schema import register as _register

_register()
