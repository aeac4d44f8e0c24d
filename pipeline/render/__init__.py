"""Rendering stage: MaterialX/GLSL and the Mitsuba 3 reference renderer, ``staf render``.

Modules
-------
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

The material itself (USD schema, MaterialX library and documents, reading a published
material) is :mod:`pipeline.core.shading`. MaterialX and Mitsuba are imported where used.
"""
