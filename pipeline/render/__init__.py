"""Rendering stage: Hydra Storm, MaterialX GLSL and the Mitsuba 3 reference, ``staf render``.

Modules
-------
``display``
    The process's Xvfb display for GL renders (no sampling overrides).
``storm``, ``storm_worker``
    Hydra Storm (the bpy wheel's OpenUSD) rendering USD stages in a child process.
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
    Storm and MaterialX GLSL against Mitsuba on the lookdev sphere, with the exact BRDF
    and the GGX fallback per pixel.

The material itself (USD schema, MaterialX library and documents, reading a published
material) is :mod:`pipeline.core.shading`. MaterialX, Mitsuba and Storm are imported
(or started) where used.
"""
