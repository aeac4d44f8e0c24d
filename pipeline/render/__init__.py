"""Rendering stage: MaterialX/GLSL and the Mitsuba 3 reference renderer, ``staf render``.

Modules
-------
``ggx``
    The sigma -> GGX mapping of the paper's Gaussian lobe (fitted, with its error).
``materialx``
    Loading the ``mtlx/`` library with the standard libraries, building material
    documents from a STAF model, validation, flattening, code generation.
``glsl``
    Headless renders with MaterialX's GlslRenderer under Xvfb (texture space, the
    flat sample, scene descriptions).
``mitsuba_bsdf``
    The paper's exact time-varying BRDF as a Mitsuba BSDF plugin.
``usd_scene``
    A USD stage at one time code as arrays (meshes, camera, lights, materials).
``mitsuba_scene``
    A scene description as a Mitsuba scene; frames at USD time codes.
``lookdev``
    The built-in lookdev scene for a published asset.
``shot``
    ``staf render``: frames, PNG through OpenColorIO, contact sheet, animation.
``crosscheck``
    Mitsuba against MaterialX GLSL on the lookdev sphere, with the GGX mapping's share.

MaterialX and Mitsuba are imported where used.
"""
