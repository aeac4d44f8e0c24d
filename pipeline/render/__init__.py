"""Rendering stage: the MaterialX library's mapping, documents, code generation and GLSL renders.

Modules
-------
``ggx``
    The sigma -> GGX mapping of the paper's Gaussian lobe (fitted, with its error).
``materialx``
    Loading the ``mtlx/`` library with the standard libraries, building material
    documents from a STAF model, validation, flattening, code generation.
``glsl``
    Headless renders with MaterialX's GlslRenderer under Xvfb.

MaterialX is imported where used, with a clear message when it is missing.
"""
