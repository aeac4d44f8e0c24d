"""The shading layer every stage shares: the material a STAF model becomes.

Publishing writes it, rendering and editing read it; neither reaches into
the other.

Modules
-------
``schema``
    The codeless ``StafTimeVaryingMaterialAPI`` USD schema: generation, registration,
    the environment other tools need to find it and the MaterialX library.
``paths``
    Where the ``mtlx/`` MaterialX library's files are.
``library``
    The generator of the library's stdlib nodegraphs.
``ggx``
    The sigma -> GGX mapping of the paper's Gaussian lobe (fitted, with its error), for
    the stdlib-only fallback.
``materialx``
    Loading the library with the standard libraries, material documents from a STAF
    model, validation, flattening, code generation.
``usd_material``
    A STAF model as a USD material (schema attributes and MaterialX network), and back.
"""
