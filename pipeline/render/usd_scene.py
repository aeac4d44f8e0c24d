"""What a renderer needs from a USD stage at one time code, as plain arrays.

:func:`read_scene` walks the stage once and returns a :class:`SceneDescription`:
triangle meshes in world space (positions, normals and ``st`` per corner,
split by material-binding subsets), spheres, the render camera, UsdLux
lights and the bound materials. Both renderers (Mitsuba and MaterialX GLSL)
build from it, so they see the same geometry.

Only what the frame needs is read: prims the default predicate keeps (active,
loaded payloads, defined, not abstract), instance proxies included, with
visibility not ``invisible`` and purpose ``default`` or ``render``; a
material's textures are read only when a visible prim binds it.

Conventions: USD matrices are row-vector (``p' = p M``); every matrix here is
column-vector (``p' = M p``), the transpose, as Mitsuba and numpy use.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from ..core.color import luminance
from ..core.errors import InputError
from ..core.mesh import (
    checked_interpolation,
    corner_values,
    fan_triangles,
    instance_primvar,
    primvar_values,
    usd_mesh_topology,
    usd_primvar,
    vertex_normals,
)
from ..core.shading.materialx import TIME_PRIMVARS
from ..core.shading.schema import API_NAME, register
from ..core.staf import StafModel
from ..core.usd_stage import instance_placements, render_settings, rendered_prims

GREY = (0.18, 0.18, 0.18)  # unbound or unsupported surfaces: a mid grey diffuse


@dataclasses.dataclass
class Material:
    """A bound material. ``kind``: ``"staf"`` (the exact time-varying BRDF,
    :attr:`model`), ``"preview"`` (UsdPreviewSurface, ``params``) or ``"default"``.

    ``time_attribute`` is the ``Usd.Attribute`` that produces the material's
    ``inputs:staf:time`` (through connections), or None when nothing authors it.
    ``reader``: reads the model from the material's textures, on first use of
    :attr:`model`.
    """

    path: str
    kind: str
    time_attribute: object = None
    params: dict = dataclasses.field(default_factory=dict)
    reader: Callable[[], StafModel] | None = dataclasses.field(default=None, repr=False)
    _model: StafModel | None = dataclasses.field(default=None, repr=False)

    @property
    def model(self) -> StafModel | None:
        """The STAF model, read when first asked for: Storm reads the textures itself,
        and a 4096^2 asset's were 12 s of its first frame read here for nothing."""
        if self._model is None and self.reader is not None:
            self._model = self.reader()
        return self._model

    def staf_time(self, code: float) -> float:
        """The material's global time at USD time ``code`` (0 when unauthored)."""
        if self.time_attribute is None:
            return 0.0
        value = self.time_attribute.Get(code)
        value = 0.0 if value is None else float(value)
        if not np.isfinite(value):
            raise InputError(f"{self.time_attribute.GetPath()}: {value} at time code "
                             f"{code:g} (the global time must be finite)")
        return value


@dataclasses.dataclass
class Mesh:
    """Triangles in world space, unrolled: corner ``k`` of triangle ``i`` is row ``3 i + k``.

    ``positions``/``normals``: ``(3 T, 3)`` float32; ``normals`` None for
    faceted shading; ``uvs``: ``(3 T, 2)`` float32 ``st`` (None when absent);
    ``time_scale``/``time_offset``: ``(3 T,)`` float32 of the time primvars
    (:data:`~pipeline.core.shading.materialx.TIME_PRIMVARS`; None when not authored:
    their defaults).
    """

    path: str
    positions: np.ndarray
    normals: np.ndarray | None
    uvs: np.ndarray | None
    material: str
    time_scale: np.ndarray | None = None
    time_offset: np.ndarray | None = None


@dataclasses.dataclass
class Sphere:
    path: str
    to_world: np.ndarray  # (4, 4): the prim's transform times its radius
    material: str
    time_scale: float = 1.0  # constant time primvars (a sphere has no other interpolation)
    time_offset: float = 0.0


@dataclasses.dataclass
class Camera:
    """``to_world``: camera-to-world (USD camera space: looks down -z, +y up)."""

    path: str
    to_world: np.ndarray
    projection: str  # "perspective" | "orthographic"
    fov_x_deg: float
    width: float  # orthographic: the view's width in scene units
    aspect: float  # aperture width / height
    near: float
    far: float
    fstop: float = 0.0  # 0: a pinhole (no depth of field)


@dataclasses.dataclass
class Light:
    """A UsdLux light. ``kind``: distant, point, sphere, rect, disk or dome.

    ``color``: intensity x 2^exposure x color (x the colour temperature's; RGB):
    radiance for area and dome lights, after ``normalize``; illuminance at
    normal incidence for distant lights (x the solid angle of ``angle`` unless
    ``normalize``). ``size``: (angle in degrees,) for distant lights, (radius,)
    or (width, height) for area lights.
    """

    path: str
    kind: str
    to_world: np.ndarray
    color: np.ndarray
    size: tuple = ()
    texture: str | None = None


@dataclasses.dataclass
class SceneDescription:
    meshes: list
    spheres: list
    lights: list
    materials: dict  # path -> Material
    camera: Camera
    resolution: tuple | None  # (width, height) from UsdRenderSettings, else None
    animated: bool  # any translated transform, point or camera varies in time
    warnings: list
    stage: object = None  # the Usd.Stage, kept open: materials read their time from it
    # Textures of .usdz packages copied out for the renderers that open them by name
    # (Mitsuba's bitmaps and envmaps): kept as long as the description.
    packaged: object = None

    def staf_materials(self) -> list[Material]:
        return [m for m in self.materials.values() if m.kind == "staf"]


def _matrix(gf_matrix) -> np.ndarray:
    return np.array(gf_matrix, dtype=np.float64).T


def _read_mesh(prim, code, world, material_of, where) -> list[Mesh]:
    from pxr import UsdGeom, UsdShade

    mesh = UsdGeom.Mesh(prim)
    points, counts, indices = usd_mesh_topology(mesh, code, where)
    if len(counts) == 0:
        return []
    fv, tri_face = fan_triangles(counts, where)
    api = UsdGeom.PrimvarsAPI(prim)
    n_args = (len(points), len(indices), len(counts), where)
    normals, n_interp = usd_primvar(api, "normals", code, *n_args)
    if normals is None and mesh.GetNormalsAttr().HasValue():
        n_interp = mesh.GetNormalsInterpolation()
        normals = checked_interpolation(np.asarray(mesh.GetNormalsAttr().Get(code), np.float64),
                                        n_interp, *n_args, "normals")
    st, st_interp = usd_primvar(api, "st", code, *n_args)
    time_primvars = [usd_primvar(api, name, code, *n_args, inherited=True)
                     for name in TIME_PRIMVARS]
    left = mesh.GetOrientationAttr().Get(code) == UsdGeom.Tokens.leftHanded
    if left:  # USD's leftHanded winding is clockwise; Mitsuba/GL front faces are CCW
        fv = fv[:, ::-1]
    corner_n = None
    if normals is not None:
        corner_n = corner_values(normals, n_interp, fv, tri_face, indices)
    elif mesh.GetSubdivisionSchemeAttr().Get(code) != UsdGeom.Tokens.none:
        # A subdivision surface is smooth.
        corner_n = vertex_normals(points, indices[fv])[indices[fv]]
    corner_st = None if st is None else corner_values(st[:, :2], st_interp, fv, tri_face, indices)
    corner_time = [None if values is None else
                   corner_values(values.reshape(len(values), -1)[:, 0], interp, fv, tri_face,
                                 indices)
                   for values, interp in time_primvars]
    linear = world[:3, :3]
    positions = points[indices[fv]] @ linear.T + world[:3, 3]
    if corner_n is not None:
        corner_n = corner_n @ np.linalg.inv(linear)  # normals: inverse transpose
        length = np.linalg.norm(corner_n, axis=-1, keepdims=True)
        corner_n = np.divide(corner_n, length, out=np.zeros_like(corner_n), where=length > 0)
    # Faces bound by GeomSubsets go to their own material; the rest keep the mesh's.
    face_material = np.full(len(counts), material_of(prim), dtype=object)
    for subset in UsdShade.MaterialBindingAPI(prim).GetMaterialBindSubsets():
        faces = np.asarray(subset.GetIndicesAttr().Get(code) or [], np.int64)
        if len(faces) and (faces.min() < 0 or faces.max() >= len(counts)):
            raise InputError(f"{subset.GetPrim().GetPath()}: a face index is outside the "
                             f"{len(counts)} faces of {prim.GetPath()}")
        face_material[faces] = material_of(subset.GetPrim())
    out = []
    tri_material = face_material[tri_face]
    for material in dict.fromkeys(tri_material):
        keep = np.repeat(tri_material == material, 3)
        out.append(Mesh(f"{prim.GetPath()}:{material}", _rows(positions, keep),
                        _rows(corner_n, keep), _rows(corner_st, keep), material,
                        *(None if c is None else _rows(c[..., None], keep)[:, 0]
                          for c in corner_time)))
    return out


def _constant_time(prim, code, where: str) -> tuple[float, float]:
    """The constant time primvars of a prim without points (a sphere): their defaults
    unless authored (on it or an ancestor)."""
    from pxr import UsdGeom

    api = UsdGeom.PrimvarsAPI(prim)
    out = []
    for name, default in TIME_PRIMVARS.items():
        values, interp = primvar_values(api, name, code, where, inherited=True)
        if values is not None and (interp != "constant" or values.size != 1):
            raise InputError(f"{where}: primvars:{name} is {interp} with {values.size} "
                             "values; a sphere takes one constant value")
        out.append(default if values is None else float(values.ravel()[0]))
    return tuple(out)


def _rows(corners, keep):
    if corners is None:
        return None
    return np.ascontiguousarray(corners.reshape(-1, corners.shape[-1])[keep], np.float32)


def _light_color(light, code) -> np.ndarray:
    """``intensity x 2^exposure x color`` (x the blackbody colour of ``colorTemperature``
    when enabled: UsdLux's own table, normalized to unit luminance, as Storm uses it)."""
    from pxr import UsdLux

    intensity = float(light.GetIntensityAttr().Get(code) or 0.0)
    exposure = float(light.GetExposureAttr().Get(code) or 0.0)
    color = np.asarray(light.GetColorAttr().Get(code) or (1.0, 1.0, 1.0), np.float64)
    if light.GetEnableColorTemperatureAttr().Get(code):
        kelvin = float(light.GetColorTemperatureAttr().Get(code) or 6500.0)
        color = color * np.asarray(UsdLux.BlackbodyTemperatureAsRgb(kelvin), np.float64)
    return intensity * 2.0**np.clip(exposure, -50.0, 50.0) * color


#: A light's illuminance (at normal incidence; a dome's on a surface facing it) below which
#: it renders near black: ten stops under the unit illuminance of the lookdev scene.
TINY_ILLUMINANCE = 1e-3


def cone_solid_angle(angle_deg: float) -> float:
    """Solid angle (sr) of a cone of apex angle ``angle_deg`` (UsdLux's distant ``angle``)."""
    return float(2.0 * np.pi * (1.0 - np.cos(np.radians(angle_deg) / 2.0)))


def _read_light(prim, code, world, warnings, packaged) -> Light | None:
    from pxr import UsdLux

    where = str(prim.GetPath())
    light = UsdLux.LightAPI(prim)
    color = _light_color(light, code)
    normalize = bool(light.GetNormalizeAttr().Get(code))
    for name, attr in (("diffuse", light.GetDiffuseAttr()), ("specular", light.GetSpecularAttr())):
        value = attr.Get(code)
        if value is not None and float(value) != 1.0:
            warnings.append(f"{where}: inputs:{name} = {float(value):g} is not translated "
                            "(the light counts fully for every lobe)")
    if prim.IsA(UsdLux.DistantLight):
        # UsdLux: the light's radiance is intensity x ...; its illuminance at normal
        # incidence is that times the sun's solid angle, unless normalize makes it the
        # intensity itself (angle 0 without normalize gives no light, as in Storm).
        angle = float(UsdLux.DistantLight(prim).GetAngleAttr().Get(code) or 0.0)
        if not normalize:
            color = color * cone_solid_angle(angle)
        if (illuminance := float(luminance(color))) < TINY_ILLUMINANCE:
            setting = "on" if normalize else (f"off: the intensity is the radiance of a "
                                              f"{angle:g} degree disk, "
                                              f"{cone_solid_angle(angle):.2g} sr")
            warnings.append(f"{where}: gives an illuminance of {illuminance:.2g} (intensity "
                            f"{float(light.GetIntensityAttr().Get(code)):g}, exposure "
                            f"{float(light.GetExposureAttr().Get(code)):g}, normalize "
                            f"{setting}); what it lights renders near black (inputs:normalize "
                            "= 1 makes the intensity the illuminance)")
        return Light(where, "distant", world, color, (angle,))
    if prim.IsA(UsdLux.SphereLight):
        s = UsdLux.SphereLight(prim)
        radius = float(s.GetRadiusAttr().Get(code)) * np.cbrt(abs(np.linalg.det(world[:3, :3])))
        if normalize and radius > 0:
            color = color / (4 * np.pi * radius**2)
        point = bool(s.GetTreatAsPointAttr().Get(code)) or radius <= 0
        return Light(where, "point" if point else "sphere", world, color, (radius,))
    if prim.IsA(UsdLux.RectLight):
        r = UsdLux.RectLight(prim)
        w, h = float(r.GetWidthAttr().Get(code)), float(r.GetHeightAttr().Get(code))
        if r.GetTextureFileAttr().Get(code):
            warnings.append(f"{where}: rect light textures are not translated")
        if normalize:
            color = color / max(w * h, 1e-12)
        return Light(where, "rect", world, color, (w, h))
    if prim.IsA(UsdLux.DiskLight):
        radius = float(UsdLux.DiskLight(prim).GetRadiusAttr().Get(code))
        if normalize:
            color = color / max(np.pi * radius**2, 1e-12)
        return Light(where, "disk", world, color, (radius,))
    if prim.IsA(UsdLux.DomeLight):
        d = UsdLux.DomeLight(prim)
        asset = d.GetTextureFileAttr().Get(code)
        texture = None
        if asset is not None and asset.path:
            if not asset.resolvedPath:
                raise InputError(f"{where}: inputs:texture:file {asset.path} does not resolve")
            fmt = d.GetTextureFormatAttr().Get(code)
            if fmt not in ("automatic", "latlong"):
                raise InputError(f"{where}: dome texture format {fmt!r} is not supported "
                                 "(latlong only)")
            texture = packaged.file(asset.resolvedPath)
        if texture is None and (illuminance := np.pi * float(luminance(color))) < \
                TINY_ILLUMINANCE:
            warnings.append(f"{where}: gives an illuminance of {illuminance:.2g} (a uniform "
                            f"dome of radiance {float(luminance(color)):.2g}); what it lights "
                            "renders near black")
        return Light(where, "dome", world, color, (), texture)
    warnings.append(f"{where}: light type {prim.GetTypeName()} is not translated")
    return None


def _read_material(material_prim, code, warnings, packaged) -> Material:
    from pxr import UsdShade

    from ..core.shading.usd_material import material_textures, read_material

    where = str(material_prim.GetPath())
    material = UsdShade.Material(material_prim)
    if material_prim.HasAPI(API_NAME):
        source = None
        time_input = material.GetInput("staf:time")
        if time_input:
            producing = time_input.GetValueProducingAttributes()
            source = producing[0] if producing else None
        material_textures(material_prim)  # a texture that does not resolve: refused now
        return Material(where, "staf", time_attribute=source,
                        reader=lambda: read_material(material_prim))
    shader = material.ComputeSurfaceSource()[0]
    if shader and shader.GetIdAttr().Get() == "UsdPreviewSurface":
        params = {}
        for name, default in (("diffuseColor", GREY), ("roughness", 0.5), ("metallic", 0.0)):
            inp = shader.GetInput(name)
            value, texture = default, None
            if inp:
                if inp.HasConnectedSource():
                    up = inp.GetConnectedSources()[0][0].source
                    up_shader = UsdShade.Shader(up.GetPrim())
                    if up_shader.GetIdAttr().Get() == "UsdUVTexture":
                        asset = up_shader.GetInput("file").Get(code)
                        if asset is not None and asset.resolvedPath:
                            texture = packaged.file(asset.resolvedPath)
                        else:
                            raise InputError(f"{up.GetPath()}: inputs:file does not resolve")
                    else:
                        warnings.append(f"{where}: {name} from {up.GetPath()} is not "
                                        "translated (constant used)")
                else:
                    got = inp.Get(code)
                    value = default if got is None else got
            params[name] = (texture if texture else
                            (tuple(map(float, value)) if name == "diffuseColor" else float(value)))
        return Material(where, "preview", params=params)
    warnings.append(f"{where}: no UsdPreviewSurface or STAF material (grey diffuse used)")
    return Material(where, "default")


def _read_camera(stage, path, code, where) -> tuple[Camera, bool]:
    from pxr import Gf, UsdGeom

    if path is None:
        cameras = [p for p in stage.Traverse() if p.IsA(UsdGeom.Camera)]
        if not cameras:
            raise InputError(f"{where}: no camera on the stage (pass --camera or add one)")
        prim = cameras[0]
    else:
        prim = stage.GetPrimAtPath(path)
        if not prim or not prim.IsA(UsdGeom.Camera):
            raise InputError(f"{where}: no camera at {path}")
    camera = UsdGeom.Camera(prim)
    gf = camera.GetCamera(code)
    focal = float(gf.focalLength)
    h_ap, v_ap = float(gf.horizontalAperture), float(gf.verticalAperture)
    if focal <= 0 or h_ap <= 0 or v_ap <= 0:
        raise InputError(f"{prim.GetPath()}: focal length and apertures must be positive")
    ortho = gf.projection == Gf.Camera.Orthographic
    near, far = gf.clippingRange.min, gf.clippingRange.max
    animated = any(a.ValueMightBeTimeVarying() for a in prim.GetAttributes())
    return Camera(str(prim.GetPath()), _matrix(gf.transform),
                  "orthographic" if ortho else "perspective",
                  float(np.degrees(2 * np.arctan(h_ap / (2 * focal)))),
                  h_ap / 10.0,  # USD apertures are in tenths of a scene unit
                  h_ap / v_ap, float(near), float(far), float(gf.fStop)), animated


def read_scene(stage, code: float = 0.0, *, camera: str | None = None) -> SceneDescription:
    """The renderable content of ``stage`` (a ``Usd.Stage``) at time ``code``.

    ``camera``: a camera prim path; default the render settings' camera, else
    the first camera on the stage.

    Raises
    ------
    InputError
        For a malformed mesh, an unresolvable texture or no camera, naming the prim.
    """
    from pxr import UsdGeom, UsdLux, UsdShade

    from ..core.shading.packaged import PackagedFiles

    register()
    where = stage.GetRootLayer().identifier
    packaged = PackagedFiles()
    settings_camera, resolution = render_settings(stage)
    cam, animated = _read_camera(stage, camera or settings_camera, code, where)
    warnings: list[str] = []
    materials: dict[str, Material] = {}
    cache = UsdGeom.XformCache(code)

    def material_of(prim) -> str:
        binding = UsdShade.MaterialBindingAPI(prim)
        bound = binding.ComputeBoundMaterial()[0]
        if not bound:
            # A binding to nothing is a broken shot, not a grey prop (no renderer says so).
            for target in binding.GetDirectBindingRel().GetTargets():
                if not UsdShade.Material(stage.GetPrimAtPath(target)):
                    raise InputError(f"{where}: {prim.GetPath()} binds {target}, which is "
                                     "not a material on the stage")
            materials.setdefault("", Material("", "default"))
            return ""
        key = str(bound.GetPath())
        if key not in materials:
            materials[key] = _read_material(bound.GetPrim(), code, warnings, packaged)
        return key

    meshes, spheres, lights, skipped = [], [], [], set()
    for prim in rendered_prims(stage, code):
        if prim.IsA(UsdGeom.PointInstancer):
            instanced, moving = _instanced_meshes(prim, code, cache, material_of)
            meshes.extend(instanced)
            animated |= moving
            continue
        if not (prim.IsA(UsdGeom.Gprim) or prim.HasAPI(UsdLux.LightAPI)):
            continue
        world = _matrix(cache.GetLocalToWorldTransform(prim))
        if any(UsdGeom.Xformable(p).TransformMightBeTimeVarying()
               for p in (prim, *_ancestors(prim)) if p.IsA(UsdGeom.Xformable)):
            animated = True
        if prim.HasAPI(UsdLux.LightAPI):
            light = _read_light(prim, code, world, warnings, packaged)
            if light is not None:
                lights.append(light)
        elif prim.IsA(UsdGeom.Mesh):
            animated |= UsdGeom.Mesh(prim).GetPointsAttr().ValueMightBeTimeVarying()
            meshes.extend(_read_mesh(prim, code, world, material_of, str(prim.GetPath())))
        elif prim.IsA(UsdGeom.Sphere):
            radius = float(UsdGeom.Sphere(prim).GetRadiusAttr().Get(code))
            spheres.append(Sphere(str(prim.GetPath()), world @ np.diag([radius] * 3 + [1.0]),
                                  material_of(prim),
                                  *_constant_time(prim, code, str(prim.GetPath()))))
        else:
            skipped.add(str(prim.GetTypeName()))
    warnings.extend(f"{where}: {t} prims are not translated" for t in sorted(skipped))
    if not meshes and not spheres:
        warnings.append(f"{where}: nothing visible to render")
    return SceneDescription(meshes, spheres, lights, materials, cam, resolution, animated,
                            warnings, stage, packaged)


def _instanced_meshes(instancer, code, cache, material_of) -> tuple[list[Mesh], bool]:
    """The meshes of a ``UsdGeom.PointInstancer``'s prototypes, one copy per instance in
    world space (the instance transforms as ``ComputeInstanceTransformsAtTime`` gives
    them, prototype root included), each with its instance's time primvars: authored on
    the instancer with ``vertex`` or ``varying`` interpolation, one value per instance
    (``constant``: one for all); and whether any of it moves."""
    from pxr import Usd, UsdGeom

    where = str(instancer.GetPath())
    pi = UsdGeom.PointInstancer(instancer)
    prototypes, indices, transforms = instance_placements(instancer, code)
    api = UsdGeom.PrimvarsAPI(instancer)
    per_instance = [None if values is None else values.reshape(len(indices), -1)[:, 0]
                    for values in (instance_primvar(api, name, code, len(indices), where)
                                   for name in TIME_PRIMVARS)]
    world = _matrix(cache.GetLocalToWorldTransform(instancer))
    out = []
    for j, root in enumerate(prototypes):
        # Each prototype read once, in its root's space (the root's own transform is in
        # the instance's), then placed per instance.
        local = [mesh for prim in Usd.PrimRange(root) if prim.IsA(UsdGeom.Mesh)
                 for mesh in _read_mesh(prim, code, np.eye(4) if prim == root else
                                        _matrix(cache.ComputeRelativeTransform(prim, root)[0]),
                                        material_of, f"{where}:{prim.GetPath()}")]
        for i in np.flatnonzero(indices == j):
            for mesh in local:
                n = len(mesh.positions)
                times = [mesh_values if values is None else  # the instance's, over the mesh's
                         np.full(n, values[i], np.float32)
                         for values, mesh_values in zip(per_instance,
                                                        (mesh.time_scale, mesh.time_offset),
                                                        strict=True)]
                out.append(_placed(mesh, world @ transforms[i], f"{where}[{i}]:{mesh.path}",
                                   *times))
    moving = any(a.ValueMightBeTimeVarying() for a in
                 (pi.GetPositionsAttr(), pi.GetOrientationsAttr(), pi.GetScalesAttr()))
    return out, moving


def _placed(mesh: Mesh, matrix: np.ndarray, path: str, time_scale, time_offset) -> Mesh:
    """A copy of ``mesh`` moved by ``matrix`` (positions; normals by its inverse
    transpose), named ``path``, with the given time primvars."""
    linear = matrix[:3, :3]
    positions = mesh.positions.astype(np.float64) @ linear.T + matrix[:3, 3]
    normals = mesh.normals
    if normals is not None:
        normals = normals.astype(np.float64) @ np.linalg.inv(linear)
        length = np.linalg.norm(normals, axis=-1, keepdims=True)
        normals = np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)
        normals = normals.astype(np.float32)
    return dataclasses.replace(mesh, path=path, positions=positions.astype(np.float32),
                               normals=normals, time_scale=time_scale,
                               time_offset=time_offset)


def _ancestors(prim):
    parent = prim.GetParent()
    while parent and not parent.IsPseudoRoot():
        yield parent
        parent = parent.GetParent()


