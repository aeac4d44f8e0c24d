"""The built-in lookdev scene: a published asset on a sphere and a teapot.

:func:`lookdev_stage` writes a USD stage that references the asset, binds its
STAF material to a UV sphere and a teapot, and adds a ground plane (a grey
UsdPreviewSurface), a camera, a key ``DistantLight`` and a ``DomeLight`` lit
by a procedural sky written as a latitude-longitude EXR beside the stage.
The material's ``inputs:staf:time`` is time-sampled with ``t = time code``, so
frame ``c`` of the lookdev scene shows the material at global time ``c``.

The teapot is procedural (a lathed body and lid, swept spout and handle): no
package here ships the Utah teapot's patch data.

``layout="sphere"`` keeps the sphere, the camera and the key light only: the
scene both renderers can draw (MaterialX's GLSL renderer has no shadows or
other materials), used to cross-validate them.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..core.errors import InputError

LAYOUTS = ("full", "sphere")
KEY_DIRECTION = np.array([0.45, -0.65, -0.6])  # where the key light travels
KEY_IRRADIANCE = 2.5
SUN_ANGLE_DEG = 0.53
SKY_RADIANCE = 0.35
#: The ``sphere`` layout's camera: eye, target, focal length (mm; the aperture is
#: :data:`APERTURE_MM` square), and every layout's clipping range.
SPHERE_EYE, SPHERE_TARGET, SPHERE_FOCAL_MM = (0.0, 0.0, 3.0), (0.0, 0.0, 0.0), 60.0
APERTURE_MM = 24.0
CLIPPING = (0.05, 10000.0)


def uv_sphere(radius: float = 0.5, segments: int = 64, rings: int = 32):
    """A UV sphere: ``(points, counts, indices, normals, st)``, quads, +y pole.

    ``st`` is per point (a seam column is duplicated): u runs once around y
    (0.5 on +z, the seam on -z), v from 0 at the bottom pole to 1 at the top.
    """
    theta = np.linspace(0.0, np.pi, rings + 1)  # from the top pole down
    phi = np.linspace(0.0, 2 * np.pi, segments + 1)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    # u = 0.5 faces +z (the lookdev camera), growing to the right seen from there.
    normals = np.stack([-np.sin(t) * np.sin(p), np.cos(t), -np.sin(t) * np.cos(p)], -1)
    st = np.stack([p / (2 * np.pi), 1.0 - t / np.pi], -1)
    return _grid_mesh(radius * normals, normals, st)


def _grid_mesh(points, normals, st):
    """Quads of a ``(rows, cols)`` grid of points, wound counter-clockwise seen from
    where the normals point."""
    rows, cols = points.shape[:2]
    idx = np.arange(rows * cols).reshape(rows, cols)
    a, b = idx[:-1, :-1], idx[1:, :-1]
    c, d = idx[1:, 1:], idx[:-1, 1:]
    quads = np.stack([a, b, c, d], -1).reshape(-1, 4)
    flat_p = points.reshape(-1, 3)
    # Orient by the first non-degenerate quad's geometric normal against the given normal.
    p0, p1, p2 = flat_p[quads[:, 0]], flat_p[quads[:, 1]], flat_p[quads[:, 2]]
    geometric = np.cross(p1 - p0, p2 - p0)
    given = normals.reshape(-1, 3)[quads[:, 0]]
    if np.sum(np.einsum("ij,ij->i", geometric, given)) < 0:
        quads = quads[:, ::-1]
    return (flat_p, np.full(len(quads), 4), quads.ravel(), normals.reshape(-1, 3),
            st.reshape(-1, 2))


def _lathe(profile, segments):
    """Surface of revolution about +y of a ``(n, 2)`` (radius, height) profile."""
    profile = np.asarray(profile, np.float64)
    r, y = profile[:, 0], profile[:, 1]
    # Profile normals: perpendicular to the profile's tangent, pointing outwards.
    dr, dy = np.gradient(r), np.gradient(y)
    nr, ny = dy, -dr
    length = np.hypot(nr, ny)
    nr, ny = nr / length, ny / length
    phi = np.linspace(0.0, 2 * np.pi, segments + 1)
    arc = np.concatenate([[0], np.cumsum(np.hypot(np.diff(r), np.diff(y)))])
    R, P = np.meshgrid(r, phi, indexing="ij")
    points = np.stack([R * np.sin(P), np.broadcast_to(y[:, None], R.shape), R * np.cos(P)], -1)
    normals = np.stack([nr[:, None] * np.sin(P), np.broadcast_to(ny[:, None], R.shape),
                        nr[:, None] * np.cos(P)], -1)
    st = np.stack([P / (2 * np.pi), np.broadcast_to(1 - arc[:, None] / arc[-1], R.shape)], -1)
    return _grid_mesh(points, normals, st)


def _tube(path, radii, segments=24):
    """A tube of varying radius along a path in the xy plane."""
    path = np.asarray(path, np.float64)
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    z = np.array([0.0, 0.0, 1.0])
    side = np.cross(tangent, z)
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    ang = np.linspace(0.0, 2 * np.pi, segments + 1)
    normals = (np.cos(ang)[None, :, None] * side[:, None] +
               np.sin(ang)[None, :, None] * z[None, None])
    points = path[:, None] + np.asarray(radii)[:, None, None] * normals
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    A, V = np.meshgrid(arc / arc[-1], ang / (2 * np.pi), indexing="ij")
    return _grid_mesh(points, normals, np.stack([V, A], -1))


def teapot(segments: int = 48):
    """A procedural teapot (about 1.3 wide, 0.63 tall, base at y = 0) as one quad mesh."""
    body = [(0.0, 0.0), (0.28, 0.0), (0.36, 0.02), (0.42, 0.08), (0.45, 0.17), (0.44, 0.26),
            (0.40, 0.34), (0.33, 0.40), (0.25, 0.44), (0.22, 0.45), (0.20, 0.47),
            (0.15, 0.50), (0.08, 0.53), (0.05, 0.55), (0.06, 0.58), (0.05, 0.61), (0.0, 0.62)]
    fine = _resample(body, 64)
    s = np.linspace(0.0, 1.0, 40)
    spout = np.stack([0.36 + 0.34 * s + 0.05 * np.sin(np.pi * s), 0.16 + 0.32 * s**1.5], -1)
    handle_angle = np.linspace(-0.45 * np.pi, 0.55 * np.pi, 48)
    handle = np.stack([-0.42 - 0.16 * np.cos(handle_angle),
                       0.25 + 0.14 * np.sin(handle_angle)], -1)
    parts = [_lathe(fine, segments),
             _tube(np.concatenate([spout, np.zeros((len(s), 1))], 1), 0.085 - 0.045 * s),
             _tube(np.concatenate([handle, np.zeros((len(handle), 1))], 1),
                   np.full(len(handle), 0.035))]
    return _merge(parts)


def _resample(profile, n):
    profile = np.asarray(profile, np.float64)
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(profile, axis=0), axis=1))])
    u = np.linspace(0.0, arc[-1], n)
    return np.stack([np.interp(u, arc, profile[:, k]) for k in range(2)], -1)


def _merge(parts):
    points, counts, indices, normals, st, offset = [], [], [], [], [], 0
    for p, c, i, n, t in parts:
        points.append(p)
        counts.append(c)
        indices.append(i + offset)
        normals.append(n)
        st.append(t)
        offset += len(p)
    return tuple(np.concatenate(a) for a in (points, counts, indices, normals, st))


def sky_image(width: int = 256) -> np.ndarray:
    """A latitude-longitude sky, ``(width / 2, width, 3)`` linear RGB, +y up: blue at
    the zenith, white at the horizon, a dark ground."""
    height = width // 2
    lat = (0.5 - (np.arange(height) + 0.5) / height) * np.pi  # +pi/2 at the top row
    up = np.sin(lat)[:, None, None]
    zenith, horizon, ground = (np.array(c) for c in ((0.25, 0.45, 0.9), (1.0, 1.0, 1.0),
                                                      (0.12, 0.11, 0.1)))
    sky = np.where(up > 0, horizon + (zenith - horizon) * np.sqrt(np.clip(up, 0, 1)), ground)
    return (SKY_RADIANCE * np.broadcast_to(sky, (height, width, 3))).astype(np.float32)


def look_at(eye, target, up=(0.0, 1.0, 0.0)):
    """Camera-to-world, USD row-vector layout: the camera looks down its -z."""
    eye, target, up = (np.asarray(v, np.float64) for v in (eye, target, up))
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    true_up = np.cross(back, right)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3], m[3, :3] = right, true_up, back, eye
    return m


def define_camera(stage, path, eye, target, *, focal: float,
                  aperture=(APERTURE_MM, APERTURE_MM),
                  clipping=None):
    """A ``UsdGeom.Camera`` at ``path`` looking from ``eye`` at ``target`` (+y up);
    ``focal`` and ``aperture`` (horizontal, vertical) in mm, ``clipping`` (near, far)
    or USD's default."""
    from pxr import Gf, UsdGeom

    camera = UsdGeom.Camera.Define(stage, path)
    camera.CreateFocalLengthAttr(float(focal))
    camera.CreateHorizontalApertureAttr(float(aperture[0]))
    camera.CreateVerticalApertureAttr(float(aperture[1]))
    if clipping is not None:
        camera.CreateClippingRangeAttr(Gf.Vec2f(*map(float, clipping)))
    camera.AddTransformOp().Set(Gf.Matrix4d(*look_at(eye, target).ravel().tolist()))
    return camera


def relative_reference(layer, out) -> str:
    """The path of ``layer`` as a layer written at ``out`` references it: relative, so
    that the two move together (``layer`` as given when they are on different drives)."""
    try:
        return os.path.relpath(layer, Path(out).resolve().parent)
    except ValueError:  # another drive
        return str(layer)


def referenced_asset(stage, path, asset_layer, out):
    """A prim at ``path`` referencing a published asset's entry layer (relative to the
    stage's file ``out``), with the asset's own preview geometry made invisible: the
    stage draws the material on geometry of its own."""
    from pxr import Usd, UsdGeom

    asset = stage.DefinePrim(path)
    asset.GetReferences().AddReference(relative_reference(asset_layer, out))
    for prim in Usd.PrimRange(asset):
        if prim.IsA(UsdGeom.Gprim):
            UsdGeom.Imageable(prim).MakeInvisible()
    return asset


def board(half_height: float):
    """A flat board in the z = 0 plane facing +z, x in [-1, 1], y in [-h, h], st (0, 0) at
    its bottom-left: ``(points, counts, indices, normals, st)`` for :func:`define_mesh`."""
    h = float(half_height)
    points = np.array([(-1, -h, 0), (1, -h, 0), (1, h, 0), (-1, h, 0)], np.float64)
    return (points, np.array([4]), np.arange(4), np.tile([0.0, 0.0, 1.0], (4, 1)),
            np.array([(0, 0), (1, 0), (1, 1), (0, 1)], np.float64))


def define_mesh(stage, path, mesh, material):
    """``mesh`` (points, counts, indices, vertex normals, vertex st) as a USD mesh at
    ``path`` bound to ``material``."""
    from pxr import Sdf, UsdGeom, UsdShade, Vt

    points, counts, indices, normals, st = mesh
    geom = UsdGeom.Mesh.Define(stage, path)
    geom.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    geom.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
    geom.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(indices.astype(np.int32)))
    geom.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(normals.astype(np.float32)))
    geom.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    geom.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    geom.CreateExtentAttr(UsdGeom.Mesh.ComputeExtent(points.astype(np.float32)))
    primvar = UsdGeom.PrimvarsAPI(geom).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                      UsdGeom.Tokens.vertex)
    primvar.Set(Vt.Vec2fArray.FromNumpy(st.astype(np.float32)))
    UsdShade.MaterialBindingAPI.Apply(geom.GetPrim()).Bind(material)
    return geom


def _staf_material(stage, asset_prim):
    from pxr import UsdShade

    from ..core.shading.schema import API_NAME

    for prim in stage.Traverse():
        if prim.HasAPI(API_NAME) and prim.GetPath().HasPrefix(asset_prim.GetPath()):
            return UsdShade.Material(prim)
    raise InputError(f"{asset_prim.GetPath()}: the referenced asset has no material with "
                     f"{API_NAME}")


def lookdev_stage(asset_layer: str | os.PathLike, out_path: str | os.PathLike, times, *,
                  layout: str = "full") -> Path:
    """Write the lookdev stage for a published asset's entry layer.

    Parameters
    ----------
    asset_layer : path
        The asset's entry layer (``NAME.usda`` of a version, or the latest pointer).
    out_path : path
        Where to write the stage (``.usda``); the sky EXR goes beside it.
    times : sequence of float
        Global times to render: each becomes a time code with ``t = code``.
    layout : {"full", "sphere"}

    Returns
    -------
    Path of the written stage.
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

    from ..core.shading.schema import register

    register()  # the TimeVaryingMaterial schema, before the stage opens

    if layout not in LAYOUTS:
        raise InputError(f"lookdev layout must be one of {LAYOUTS}, got {layout!r}")
    out_path = Path(out_path)
    asset_layer = Path(asset_layer).resolve()
    stage = Usd.Stage.CreateNew(str(out_path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    times = [float(t) for t in times]
    stage.SetStartTimeCode(min(times))
    stage.SetEndTimeCode(max(times))
    root = UsdGeom.Xform.Define(stage, "/Lookdev")
    stage.SetDefaultPrim(root.GetPrim())
    asset = referenced_asset(stage, "/Lookdev/Asset", asset_layer, out_path)
    material = _staf_material(stage, asset)
    time_input = material.CreateInput("staf:time", Sdf.ValueTypeNames.Float)
    for t in times:
        time_input.Set(t, Usd.TimeCode(t))

    if layout == "sphere":
        define_mesh(stage, "/Lookdev/Sphere", uv_sphere(0.5), material)
        eye, target, focal = SPHERE_EYE, SPHERE_TARGET, SPHERE_FOCAL_MM
    else:
        sphere = define_mesh(stage, "/Lookdev/Sphere", uv_sphere(0.5), material)
        sphere.AddTranslateOp().Set(Gf.Vec3d(-0.62, 0.5, 0.0))
        pot = define_mesh(stage, "/Lookdev/Teapot", teapot(), material)
        pot.AddTranslateOp().Set(Gf.Vec3d(0.62, 0.0, 0.05))
        pot.AddRotateYOp().Set(-25.0)
        ground_material = UsdShade.Material.Define(stage, "/Lookdev/Looks/Ground")
        shader = UsdShade.Shader.Define(stage, "/Lookdev/Looks/Ground/Surface")
        shader.CreateIdAttr("UsdPreviewSurface")
        shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(
            Gf.Vec3f(0.18, 0.18, 0.18))
        shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.8)
        ground_material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
        # Far enough that it meets the sky at the horizon.
        g = 500.0
        plane = np.array([[[-g, 0, g], [g, 0, g]], [[-g, 0, -g], [g, 0, -g]]], np.float64)
        up = np.broadcast_to([0.0, 1.0, 0.0], plane.shape)
        st = np.array([[[0, 0], [1, 0]], [[0, 1], [1, 1]]], np.float64)
        define_mesh(stage, "/Lookdev/Ground", _grid_mesh(plane, up, st), ground_material)
        eye, target, focal = (0.0, 1.0, 3.4), (0.0, 0.38, 0.0), 28.0
        sky = out_path.with_name(out_path.stem + "_sky.exr")
        from ..core.exr import write_exr

        image = sky_image()
        write_exr(sky, {c: image[..., k] for k, c in enumerate("RGB")})
        dome = UsdLux.DomeLight.Define(stage, "/Lookdev/Dome")
        dome.CreateTextureFileAttr(Sdf.AssetPath(f"./{sky.name}"))
        dome.CreateTextureFormatAttr(UsdLux.Tokens.latlong)
        dome.CreateIntensityAttr(1.0)
    define_camera(stage, "/Lookdev/Camera", eye, target, focal=focal, clipping=CLIPPING)
    key = UsdLux.DistantLight.Define(stage, "/Lookdev/Key")
    # The sun's apparent size, normalized: the intensity is the illuminance it gives a
    # surface facing it, in every renderer that follows UsdLux.
    key.CreateIntensityAttr(KEY_IRRADIANCE)
    key.CreateAngleAttr(SUN_ANGLE_DEG)
    key.CreateNormalizeAttr(True)
    direction = KEY_DIRECTION / np.linalg.norm(KEY_DIRECTION)
    # The light shines down its -z: a frame whose -z is the direction of travel.
    key.AddTransformOp().Set(Gf.Matrix4d(*look_at((0, 0, 0), direction).ravel().tolist()))
    stage.GetRootLayer().Save()
    return out_path
