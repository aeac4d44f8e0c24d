"""A :class:`~pipeline.render.usd_scene.SceneDescription` as a Mitsuba 3 scene.

Materials with the TimeVaryingMaterial schema become the exact ``staf`` BSDF
(:mod:`pipeline.render.mitsuba_bsdf`), one BSDF object per material shared by
every mesh bound to it; UsdPreviewSurface becomes Mitsuba's ``principled``
(base colour, roughness, metallic; a ``UsdUVTexture`` on the diffuse colour
becomes a bitmap); anything else a grey diffuse. Lights: distant ->
``directional``, sphere -> an emitting ``sphere`` (``point`` when treated as a
point), rect/disk -> emitting ``rectangle``/``disk`` facing the light's -z, dome ->
``envmap`` (same latitude-longitude orientation as USD's, +y up) or
``constant``. Meshes that share a material (and have the same vertex data)
become one Mitsuba mesh: a PointInstancer's thousand copies are one shape,
not a thousand targets of every BSDF and attribute call.

:meth:`MitsubaScene.render` sets each STAF material's global time from its
``inputs:staf:time`` at the frame's time code (``dr.opaque``: no recompile)
and renders. A static scene is built once for all frames.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..core.errors import InputError, StafError
from .mitsuba_bsdf import TIME_ATTRIBUTES, VARIANT_WARNINGS, _mi, model_key, register
from .usd_scene import GREY, SceneDescription

# USD cameras look down -z with +x right; Mitsuba's look down +z with +x left.
_USD_TO_MITSUBA_CAMERA = np.diag([-1.0, 1.0, -1.0, 1.0])
# Mitsuba's rectangle and disk emit along +z; USD's rect and disk lights along -z.
_FACE_MINUS_Z = np.diag([1.0, -1.0, -1.0, 1.0])


def _transform(mi, matrix):
    return mi.ScalarTransform4f(np.asarray(matrix, np.float64).tolist())


def _rgb(value):
    return {"type": "rgb", "value": [float(v) for v in np.broadcast_to(value, 3)]}


def merged_meshes(meshes: list) -> list:
    """``meshes`` (:class:`~pipeline.render.usd_scene.Mesh`, unrolled corners) joined
    into one per material and kind of vertex data (normals or not, ``st`` or not), in
    their first mesh's order; time primvars where any of a group has them (the others
    at their defaults)."""
    from ..core.shading.materialx import TIME_PRIMVARS

    groups: dict = {}
    for mesh in meshes:
        key = (mesh.material, mesh.normals is None, mesh.uvs is None)
        groups.setdefault(key, []).append(mesh)
    out = []
    for group in groups.values():
        if len(group) == 1:
            out.append(group[0])
            continue

        def joined(field, group=group):
            parts = [getattr(m, field) for m in group]
            return None if parts[0] is None else np.concatenate(parts)

        times = []
        for field, default in zip(("time_scale", "time_offset"), TIME_PRIMVARS.values(),
                                  strict=True):
            if all(getattr(m, field) is None for m in group):
                times.append(None)
                continue
            times.append(np.concatenate([
                np.full(len(m.positions), default, np.float32) if getattr(m, field) is None
                else getattr(m, field) for m in group]))
        out.append(dataclasses.replace(
            group[0], path=f"{group[0].path} (+{len(group) - 1} meshes)",
            positions=joined("positions"), normals=joined("normals"), uvs=joined("uvs"),
            time_scale=times[0], time_offset=times[1]))
    return out


class MitsubaScene:
    """A Mitsuba scene built from a scene description.

    Parameters
    ----------
    description : SceneDescription
    resolution : (int, int)
        Image width and height in pixels.
    spp : int
        Samples per pixel, >= 1.
    max_depth : int
        Path length of the ``path`` integrator (``-1``: unlimited).
    integrator : dict or None
        Another Mitsuba integrator (e.g. ``aov`` for positions and normals).
    texture_filter : {"bilinear", "nearest"}
        Lookups of the STAF factor maps (``nearest``: exact texel values, for tests).
    """

    def __init__(self, description: SceneDescription, resolution, spp: int = 64, *,
                 max_depth: int = 6, integrator: dict | None = None,
                 texture_filter: str = "bilinear"):
        if spp < 1:
            raise InputError(f"samples per pixel must be >= 1, got {spp}")
        width, height = map(int, resolution)
        if width < 1 or height < 1:
            raise InputError(f"resolution must be positive, got {width}x{height}")
        mi = self.mi = _mi()
        register()
        self.description = description
        self.spp = spp
        self.texture_filter = texture_filter
        self.warnings = list(VARIANT_WARNINGS) + list(description.warnings)
        self.bsdfs = {path: mi.load_dict(self._bsdf(m))
                      for path, m in description.materials.items()}
        scene = {"type": "scene",
                 "integrator": integrator or {"type": "path", "max_depth": int(max_depth)},
                 "sensor": self._sensor(description.camera, width, height, spp)}
        for i, mesh in enumerate(merged_meshes(description.meshes)):
            scene[f"mesh_{i}"] = self._mesh(mesh)
        for i, sphere in enumerate(description.spheres):
            scene[f"sphere_{i}"] = {
                "type": "sphere", "to_world": _transform(mi, sphere.to_world),
                "bsdf": self.bsdfs[sphere.material],
                # Texture attributes: what eval_attribute_1 gives the STAF BSDF on a sphere.
                **{name: {"type": "uniform", "value": float(value)}
                   for (name, default), value in zip(
                       TIME_ATTRIBUTES.items(), (sphere.time_scale, sphere.time_offset),
                       strict=True) if value != default}}
        for i, light in enumerate(description.lights):
            scene[f"light_{i}"] = self._light(light)
        try:
            self.scene = mi.load_dict(scene)
        except RuntimeError as exc:  # Mitsuba's own message, last line is the reason
            reason = str(exc).strip().splitlines()[-1]
            raise StafError(f"Mitsuba could not build the scene: {reason}") from None
        self.staf = [(self.bsdfs[m.path], m) for m in description.staf_materials()]

    def _bsdf(self, material) -> dict:
        if material.kind == "staf":
            return {"type": "staf", "model": model_key(material.model),
                    "filter_type": self.texture_filter}
        if material.kind == "preview":
            p = material.params
            color = p["diffuseColor"]
            if isinstance(color, str):
                base = {"type": "bitmap", "filename": color,
                        "to_uv": self.mi.ScalarTransform3f().translate([0.0, 1.0])
                        .scale([1.0, -1.0])}
            else:
                base = _rgb(color)
            return {"type": "principled", "base_color": base,
                    "roughness": float(p["roughness"]), "metallic": float(p["metallic"])}
        return {"type": "diffuse", "reflectance": _rgb(GREY)}

    def _sensor(self, camera, width, height, spp) -> dict:
        mi = self.mi
        to_world = camera.to_world @ _USD_TO_MITSUBA_CAMERA
        sensor = {"near_clip": max(camera.near, 1e-4), "far_clip": camera.far,
                  "film": {"type": "hdrfilm", "width": width, "height": height,
                           "pixel_format": "rgba", "rfilter": {"type": "box"}},
                  "sampler": {"type": "independent", "sample_count": int(spp)}}
        if camera.projection == "orthographic":
            half = camera.width / 2
            sensor.update(type="orthographic",
                          to_world=_transform(mi, to_world @ np.diag([half, half, 1.0, 1.0])))
        else:
            sensor.update(type="perspective", fov=camera.fov_x_deg, fov_axis="x",
                          to_world=_transform(mi, to_world))
        return sensor

    def _mesh(self, mesh):
        mi = self.mi
        n = len(mesh.positions)
        props = mi.Properties()
        props["bsdf"] = self.bsdfs[mesh.material]
        shape = mi.Mesh(mesh.path, n, n // 3, props, has_vertex_normals=mesh.normals is not None,
                        has_vertex_texcoords=mesh.uvs is not None)
        params = mi.traverse(shape)

        def put(key, data):  # the buffer's own array type (mi.Float, or ArrayXf in scalar)
            params[key] = type(params[key])(np.ascontiguousarray(data).ravel())

        put("vertex_positions", mesh.positions)
        put("faces", np.arange(n, dtype=np.uint32))
        if mesh.normals is not None:
            put("vertex_normals", mesh.normals)
        if mesh.uvs is not None:
            put("vertex_texcoords", mesh.uvs)
        params.update()
        for name, values in zip(TIME_ATTRIBUTES, (mesh.time_scale, mesh.time_offset),
                                strict=True):
            if values is not None:  # the corners are the vertices: one value each
                shape.add_attribute(name, 1, np.ascontiguousarray(values, np.float32))
        return shape

    def _light(self, light) -> dict:
        mi = self.mi
        m = light.to_world
        if light.kind == "distant":
            direction = m[:3, :3] @ np.array([0.0, 0.0, -1.0])
            return {"type": "directional", "direction": direction.tolist(),
                    "irradiance": _rgb(light.color)}
        if light.kind == "point":
            radius = light.size[0]
            intensity = light.color * (np.pi * radius**2 if radius > 0 else 1.0)
            return {"type": "point", "position": m[:3, 3].tolist(), "intensity": _rgb(intensity)}
        emitter = {"type": "area", "radiance": _rgb(light.color)}
        if light.kind == "sphere":
            return {"type": "sphere", "center": m[:3, 3].tolist(), "radius": light.size[0],
                    "emitter": emitter}
        if light.kind == "rect":
            w, h = light.size
            return {"type": "rectangle", "emitter": emitter, "to_world": _transform(
                mi, m @ _FACE_MINUS_Z @ np.diag([w / 2, h / 2, 1.0, 1.0]))}
        if light.kind == "disk":
            r = light.size[0]
            return {"type": "disk", "emitter": emitter,
                    "to_world": _transform(mi, m @ _FACE_MINUS_Z @ np.diag([r, r, 1.0, 1.0]))}
        if light.texture:
            color = np.asarray(light.color, np.float64)
            if np.ptp(color) <= 1e-6 * max(color.max(), 1e-12):
                return {"type": "envmap", "filename": light.texture,
                        "scale": float(color.mean()), "to_world": _transform(mi, m)}
            # A tint (colour, colour temperature) multiplies every texel: the envmap takes
            # no RGB scale, so it gets the tinted image.
            from ..core.color import read_image

            pixels = read_image(light.texture, linearize=False)[..., :3] * color
            return {"type": "envmap", "bitmap": mi.Bitmap(np.ascontiguousarray(
                pixels, np.float32)), "to_world": _transform(mi, m)}
        return {"type": "constant", "radiance": _rgb(light.color)}

    def render(self, code: float, *, seed: int = 0) -> np.ndarray:
        """``(height, width, channels)`` float32 at USD time ``code``: linear RGBA
        for the default integrator."""
        for bsdf, material in self.staf:
            bsdf.set_time(material.staf_time(code))
        return np.array(self.mi.render(self.scene, spp=self.spp, seed=seed), np.float32)
