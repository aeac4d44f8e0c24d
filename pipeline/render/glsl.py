"""Headless GLSL renders with MaterialX's own GlslRenderer (Xvfb + Mesa llvmpipe).

:class:`GlslRender` renders a material in texture space (the UV square fills
the image) and returns what the shader computed at every texel centre of a
texture of a given size, top row first like an EXR; :class:`LitRender` and
:class:`SceneGlslRender` render lit views. Use them inside
:func:`~pipeline.render.display.virtual_display`.

Texture sampling is the driver's ordinary one (MaterialX 1.39's texture
handler asks for mip-maps and 16x anisotropy on every texture). The STAF
nodes' GLSL reads its curve and factor maps texel by texel
(``mtlx/genglsl``), so their values are exact under it; what stdlib image
nodes read is filtered as the driver filters (Mesa llvmpipe's anisotropic
filter blurs a lone bright texel to 0.64 even when magnified). Reading the
middle of ``oversample`` pixels per texel keeps each sample at its texel
centre.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np

from ..core.errors import StafError
from .display import virtual_display


def _time_streams(mesh, scale: float = 1.0, offset: float = 0.0) -> None:
    """Give a MaterialX render mesh the vertex streams the STAF network's geompropvalue
    nodes read (the time primvars), constant over the mesh.

    MaterialX's GlslRenderer binds a geomprop from a mesh stream of that name and
    fails without one. Its Python binding cannot write a stream's data, but can
    transform it: a zero stream (0, 0, 0, 1 as a point) times a translation is the
    constant."""
    import MaterialX as mx
    import MaterialX.PyMaterialXRender as mr

    from ..core.shading.materialx import TIME_OFFSET_PRIMVAR, TIME_SCALE_PRIMVAR

    for name, value in ((TIME_SCALE_PRIMVAR, scale), (TIME_OFFSET_PRIMVAR, offset)):
        stream = mr.MeshStream.create(f"i_geomprop_{name}",
                                      mr.MeshStream.GEOMETRY_PROPERTY_ATTRIBUTE, 0)
        stream.setStride(1)
        stream.resize(mesh.getVertexCount())
        stream.transform(mx.Matrix44.createTranslation(mx.Vector3(float(value), 0.0, 0.0)))
        mesh.addStream(stream)


def _buffer(image) -> np.ndarray:
    """``(height, width, channels)`` float32 view of a float ``MaterialXRender.Image``'s
    buffer, rows in the image's order (GL: the bottom row first); valid only while the
    image lives (callers: :func:`image_pixels`, :func:`set_image_pixels`). The binding
    gives the buffer only as an address, so numpy reaches it through ctypes instead of
    one ``getTexelColor``/``setTexelColor`` call per pixel."""
    import ctypes

    import MaterialX.PyMaterialXRender as mr

    if image.getBaseType() != mr.BaseType.FLOAT:
        raise StafError(f"GLSL render: a {image.getBaseType()} image where float was expected")
    height, width, channels = image.getHeight(), image.getWidth(), image.getChannelCount()
    address = image.getResourceBuffer()
    if not address:
        raise StafError("GLSL render: an image without pixels")
    buffer = (ctypes.c_float * (height * width * channels)).from_address(address)
    return np.ctypeslib.as_array(buffer).reshape(height, width, channels)


def image_pixels(image) -> np.ndarray:
    """A copy of a float ``MaterialXRender.Image``'s pixels, ``(height, width,
    channels)`` float32, rows in the image's order (GL: the bottom row first)."""
    return _buffer(image).copy()


def set_image_pixels(image, pixels: np.ndarray) -> None:
    """Write ``(height, width, channels)`` ``pixels`` into a float image's buffer."""
    _buffer(image)[:] = pixels


def _oiio_loader():
    """A MaterialX image loader reading EXR (any OpenImageIO format) as float."""
    import MaterialX.PyMaterialXRender as mr

    from ..core.color import read_image
    from ..core.errors import InputError

    class OiioImageLoader(mr.ImageLoader):
        def supportedExtensions(self):
            return {"exr", "tif", "tiff", "hdr", "png"}

        def loadImage(self, path):
            try:  # data as stored: MaterialX's colour management is the shader's
                data = read_image(path.asString(), linearize=False).astype(np.float32)
            except InputError:
                return None  # MaterialX reports the missing image itself
            height, width, channels = data.shape
            image = mr.Image.create(width, height, 4, mr.BaseType.FLOAT)
            image.createResourceBuffer()
            padded = np.zeros((height, width, 4), np.float32)
            padded[..., :min(4, channels)] = data[..., :4]
            if channels == 1:  # a single channel reads as grey, like GL's swizzle
                padded[..., 1] = padded[..., 2] = padded[..., 0]
            padded[..., 3] = 1.0 if channels < 4 else padded[..., 3]
            set_image_pixels(image, padded)
            return image

    return OiioImageLoader()


class GlslRender:
    """A GlslRenderer for texture-space renders of ``rows x cols`` texel grids.

    Use inside :func:`virtual_display`.
    """

    def __init__(self, rows: int, cols: int, *, oversample: int = 5):
        import MaterialX as mx
        import MaterialX.PyMaterialXGenGlsl as gg
        import MaterialX.PyMaterialXGenShader as gs
        import MaterialX.PyMaterialXRender as mr
        import MaterialX.PyMaterialXRenderGlsl as rg

        if oversample < 1 or oversample % 2 == 0:
            raise ValueError(f"oversample must be odd and positive, got {oversample}")
        self.rows, self.cols, self.k = rows, cols, oversample
        self._mx = mx
        # One texel of margin around the UV square: the multisampled edge pixels of a
        # render are unreliable, so no texel centre may lie on them.
        self.renderer = rg.GlslRenderer.create((cols + 2) * oversample,
                                               (rows + 2) * oversample, mr.BaseType.FLOAT)
        self.renderer.initialize()
        self._loader = _oiio_loader()  # kept alive: the handler calls back into it
        handler = rg.GLTextureHandler.create(self._loader)
        self.renderer.setImageHandler(handler)
        self.renderer.setLightHandler(mr.LightHandler.create())
        self._tmp = Path(tempfile.mkdtemp(prefix="staf-glsl-"))
        quad = self._tmp / "quad.obj"
        quad.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
                        "vn 0 0 1\nf 1/1/1 2/2/1 3/3/1\nf 1/1/1 3/3/1 4/4/1\n")
        geometry = mr.GeometryHandler.create()
        geometry.addLoader(mr.TinyObjLoader.create())
        if not geometry.loadGeometry(mx.FilePath(str(quad)), False):
            raise StafError("GLSL render: could not load the quad geometry")
        for mesh in geometry.getMeshes():
            _time_streams(mesh)
        self.renderer.setGeometryHandler(geometry)
        self.generator = gg.GlslShaderGenerator.create()
        self.context = gs.GenContext(self.generator)
        self.context.registerSourceCodeSearchPath(mx.getDefaultDataSearchPath())
        options = self.context.getOptions()
        options.fileTextureVerticalFlip = True  # GL's first texture row is the bottom
        options.hwSrgbEncodeOutput = False
        options.hwSpecularEnvironmentMethod = \
            gs.HwSpecularEnvironmentMethod.SPECULAR_ENVIRONMENT_NONE

    def close(self) -> None:
        shutil.rmtree(self._tmp, ignore_errors=True)

    def release_textures(self) -> None:
        """Drop the textures of earlier renders. MaterialX's GL handler keeps every image
        it loaded bound to its own texture unit; past the units llvmpipe has, a lookup
        silently reads another image (seen: an earlier test's ramp)."""
        handler = self.renderer.getImageHandler()
        handler.releaseRenderResources()
        handler.clearImageCache()

    def _run(self, material, render) -> None:
        """Generate ``material``'s shader, bind it with fresh textures and call ``render``;
        a one-line StafError with the GL log when any of it fails."""
        shader = self.generator.generate(material.getName(), material, self.context)
        self.release_textures()
        try:
            self.renderer.createProgram(shader)
            self.renderer.validateInputs()
            render()
        except Exception as exc:
            log = getattr(exc, "errorLog", lambda: [])()
            raise StafError(f"GLSL render failed: {exc} {' '.join(log)[:500]}") from None

    def draw(self, material, width: int, height: int) -> np.ndarray:
        """``(height, width, 3)`` float64 of a render with the renderer's own camera and
        geometry, in GL row order (row 0 is the bottom of the image)."""
        self._run(material, self.renderer.render)
        image = self.renderer.captureImage(None)
        return image_pixels(image)[:height, :width, :3].astype(np.float64)

    def unlit(self, material) -> np.ndarray:
        """``(rows, cols, 3)`` emission of an unlit material at every texel centre.

        Row 0 is the top row (v near 1), column 0 the left (u near 0).
        """
        mx = self._mx
        mu, mv = 1.0 / self.cols, 1.0 / self.rows
        self._run(material, lambda: self.renderer.renderTextureSpace(
            mx.Vector2(-mu, -mv), mx.Vector2(1 + mu, 1 + mv)))
        image = image_pixels(self.renderer.captureImage(None))
        k = self.k
        # Image x runs along u, y along v from the bottom (v = 0) up: texel (r, c)'s
        # centre is pixel ((c + 1) k + k // 2, (rows - r) k + k // 2).
        ys = (self.rows - np.arange(self.rows)) * k + k // 2
        xs = (np.arange(self.cols) + 1) * k + k // 2
        return image[ys[:, None], xs[None, :], :3].astype(np.float32)


def directional_light_document(direction, intensity: float = 1.0):
    """A document with one ``directional_light`` (``direction``: where the light travels)."""
    import MaterialX as mx

    from ..core.shading.materialx import standard_libraries

    doc = mx.createDocument()
    doc.importLibrary(standard_libraries())
    light = doc.addNode("directional_light", "sun", "lightshader")
    light.setInputValue("direction", mx.Vector3(*map(float, direction)))
    light.setInputValue("color", mx.Color3(1.0, 1.0, 1.0))
    light.setInputValue("intensity", float(intensity))
    return doc, light


class LitRender:
    """Perspective renders of the unit quad (z = 0, normal +z) under one directional light.

    :meth:`render` returns the image and, from a second render of the world
    position, the surface point of every pixel (NaN off the quad), so that an
    exact BRDF can be evaluated per pixel.
    """

    def __init__(self, size: int, eye, light_direction, *, fov_deg: float = 40.0):
        import MaterialX as mx
        import MaterialX.PyMaterialXRender as mr

        self.base = GlslRender(size, size, oversample=1)
        self.size = size
        r = self.base.renderer
        r.setSize(size, size)
        self._light_doc, light = directional_light_document(light_direction)
        handler = mr.LightHandler.create()
        handler.registerLights(self._light_doc, [light], self.base.context)
        handler.setLightSources([light])
        handler.setDirectLighting(True)
        handler.setIndirectLighting(False)
        r.setLightHandler(handler)
        import MaterialX.PyMaterialXGenShader as gs

        options = self.base.context.getOptions()
        options.hwMaxActiveLightSources = 1
        # NONE leaves a transmission uniform undeclared in 1.39.5's GLSL; FIS with the
        # indirect lighting switched off adds nothing.
        options.hwSpecularEnvironmentMethod = \
            gs.HwSpecularEnvironmentMethod.SPECULAR_ENVIRONMENT_FIS
        options.hwShadowMap = False
        options.hwAmbientOcclusion = False
        self.eye = np.asarray(eye, np.float64)
        cam = r.getCamera()
        cam.setWorldMatrix(mx.Matrix44.IDENTITY)
        cam.setViewMatrix(mr.Camera.createViewMatrix(mx.Vector3(*self.eye),
                                                     mx.Vector3(0.5, 0.5, 0.0),
                                                     mx.Vector3(0.0, 1.0, 0.0)))
        half = 0.05 * np.tan(np.radians(fov_deg) / 2)  # frustum at the near plane
        cam.setProjectionMatrix(mr.Camera.createPerspectiveMatrix(-half, half, -half, half,
                                                                  0.05, 20.0))
        #: ``(3,)`` unit vector towards the light (the BRDF's ``wi``).
        self.wi = -np.asarray(light_direction, np.float64) / np.linalg.norm(light_direction)
        self._position = None

    @classmethod
    def mirror_view(cls, size: int, incidence_deg: float) -> LitRender:
        """The quad seen from the mirror direction of a light at ``incidence_deg`` in the
        xz-plane, 1.5 from its centre: the pixels span the specular lobe."""
        ti = np.radians(incidence_deg)
        wi = np.array([np.sin(ti), 0.0, np.cos(ti)])
        eye = np.array([0.5, 0.5, 0.0]) + 1.5 * np.array([-wi[0], 0.0, wi[2]])
        return cls(size, eye, -wi)

    def _draw(self, material) -> np.ndarray:
        return self.base.draw(material, self.size, self.size)

    def positions(self) -> np.ndarray:
        """``(size, size, 3)`` world position of each pixel's surface point (NaN: background)."""
        if self._position is None:
            import MaterialX as mx

            from ..core.shading.materialx import standard_libraries

            doc = mx.createDocument()
            doc.importLibrary(standard_libraries())
            pos = doc.addNode("position", "p", "vector3")
            pos.setInputValue("space", "world")
            color = doc.addNode("convert", "c", "color3")
            color.addInput("in", "vector3").setConnectedNode(pos)
            # Offset so that the background (cleared to 0) cannot pass for a position.
            shifted = doc.addNode("add", "s", "color3")
            shifted.addInput("in1", "color3").setConnectedNode(color)
            shifted.setInputValue("in2", mx.Color3(10.0, 10.0, 10.0))
            shader = doc.addNode("surface_unlit", "u", "surfaceshader")
            shader.addInput("emission_color", "color3").setConnectedNode(shifted)
            material = doc.addMaterialNode("P", shader)
            raw = self._draw(material)
            self._position = np.where((raw > 5).all(-1, keepdims=True), raw - 10.0, np.nan)
        return self._position

    def view_directions(self) -> np.ndarray:
        """``(size, size, 3)`` unit vector from each pixel's surface point towards the eye
        (the BRDF's ``wo``; NaN: background)."""
        wo = self.eye - self.positions()
        return wo / np.linalg.norm(wo, axis=-1, keepdims=True)

    def render(self, material) -> np.ndarray:
        """``(size, size, 3)`` radiance of ``material`` lit by the light."""
        return self._draw(material)

    def close(self) -> None:
        self.base.close()


def render_model(model, out_dir, times, *, lit_size: int = 256,
                 incidence_deg: float = 30.0) -> list[Path]:
    """Render a STAF model with the MaterialX library at global ``times``, to EXR images.

    Per time: ``unlit_t<T>.exr`` (channels ``Kd.R Kd.G Kd.B Ks sigma``: the
    ``staf`` nodes evaluated at every texel, the model's own grid, top row
    first - what ``staf eval`` writes) and ``lit_t<T>.exr`` (RGB: the flat
    sample, ``lit_size`` square, seen from its mirror direction under one
    directional light at ``incidence_deg``).

    Returns the written paths. Raises :class:`StafError` when no X server starts.
    """
    from ..core.exr import write_exr
    from ..core.params import PARAMETER_NAMES
    from ..core.shading.materialx import bake_textures, material_document

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    rows, cols = model.shape
    with tempfile.TemporaryDirectory(prefix="staf-textures-") as tmp, virtual_display():
        textures = bake_textures(model, tmp)
        unlit = GlslRender(rows, cols)
        lit = LitRender.mirror_view(lit_size, incidence_deg)
        try:
            for t in times:
                planes = []
                for group in ("Kd", "Ks", "sigma"):
                    _doc, material = material_document(textures, time=t, unlit=group)
                    value = unlit.unlit(material)
                    planes.extend(value[..., k] for k in range(3 if group == "Kd" else 1))
                path = out_dir / f"unlit_t{t:+.3f}.exr"
                write_exr(path, dict(zip(PARAMETER_NAMES, planes, strict=True)),
                          attributes={"staf:time": f"{t:g}"})
                written.append(path)
                _doc, material = material_document(textures, time=t)
                image = lit.render(material)[::-1]  # GL rows start at the bottom
                path = out_dir / f"lit_t{t:+.3f}.exr"
                write_exr(path, {c: image[..., k] for k, c in enumerate("RGB")},
                          attributes={"staf:time": f"{t:g}",
                                      "staf:light_incidence_deg": f"{incidence_deg:g}"})
                written.append(path)
        finally:
            unlit.close()
            lit.close()
    return written


class SceneGlslRender:
    """A :class:`~pipeline.render.usd_scene.SceneDescription` drawn by MaterialX's GlslRenderer.

    What the GLSL path can draw: the meshes bound to the scene's STAF material
    (through the library's MaterialX network, the exact lobe; ``portable``: the
    standard-library-only network, as a renderer without the library renders it)
    under the distant lights, seen by the scene's camera; no shadows, no other
    materials, no area or dome lights (each left out with a warning). One sample at
    each pixel centre. Use inside :func:`virtual_display`.
    """

    def __init__(self, description, resolution, *, texture_dir, portable: bool = False):
        import MaterialX as mx
        import MaterialX.PyMaterialXRender as mr

        from ..core.shading.materialx import bake_textures

        width, height = map(int, resolution)
        self.width, self.height = width, height
        self.warnings = []
        staf = description.staf_materials()
        if not staf:
            raise StafError("GLSL render: the scene binds no STAF material")
        self.material = staf[0]
        if len(staf) > 1:
            self.warnings.append(f"GLSL render: only {staf[0].path} is drawn "
                                 f"({len(staf) - 1} more STAF materials left out)")
        meshes = [m for m in description.meshes if m.material == self.material.path]
        left = len(description.meshes) - len(meshes) + len(description.spheres)
        if left:
            self.warnings.append(f"GLSL render: {left} shapes without the STAF material "
                                 "left out")
        if not meshes:
            raise StafError(f"GLSL render: no mesh is bound to {self.material.path}")
        distant = [light for light in description.lights if light.kind == "distant"]
        if len(distant) < len(description.lights):
            self.warnings.append(f"GLSL render: {len(description.lights) - len(distant)} "
                                 "non-distant lights left out")
        self.base = GlslRender(height, width, oversample=1)
        r = self.base.renderer
        r.setSize(width, height)
        geometry = mr.GeometryHandler.create()
        geometry.addLoader(mr.TinyObjLoader.create())
        # One file per constant time: the streams of a loaded mesh can only be constant.
        groups: dict[tuple[float, float], list] = {}
        for mesh in meshes:
            groups.setdefault(_constant_time(mesh), []).append(mesh)
        for i, ((scale, offset), group) in enumerate(groups.items()):
            obj = self.base._tmp / f"scene{i}.obj"
            _write_obj(obj, group)
            loaded = len(geometry.getMeshes())
            if not geometry.loadGeometry(mx.FilePath(str(obj)), False):
                raise StafError("GLSL render: could not load the scene geometry")
            for mesh in geometry.getMeshes()[loaded:]:
                _time_streams(mesh, scale, offset)
        r.setGeometryHandler(geometry)
        self._light_doc = mx.createDocument()
        from ..core.shading.materialx import standard_libraries

        self._light_doc.importLibrary(standard_libraries())
        lights = []
        for i, light in enumerate(distant):
            node = self._light_doc.addNode("directional_light", f"light{i}", "lightshader")
            direction = light.to_world[:3, :3] @ np.array([0.0, 0.0, -1.0])
            node.setInputValue("direction", mx.Vector3(*map(float, direction)))
            peak = float(np.max(light.color))
            color = light.color / peak if peak > 0 else np.ones(3)
            node.setInputValue("color", mx.Color3(*map(float, color)))
            node.setInputValue("intensity", peak)
            lights.append(node)
        handler = mr.LightHandler.create()
        handler.registerLights(self._light_doc, lights, self.base.context)
        handler.setLightSources(lights)
        handler.setDirectLighting(True)
        handler.setIndirectLighting(False)
        r.setLightHandler(handler)
        import MaterialX.PyMaterialXGenShader as gs

        options = self.base.context.getOptions()
        options.hwMaxActiveLightSources = max(1, len(lights))
        options.hwSpecularEnvironmentMethod = \
            gs.HwSpecularEnvironmentMethod.SPECULAR_ENVIRONMENT_FIS
        options.hwShadowMap = False
        options.hwAmbientOcclusion = False
        self._set_camera(mr, mx, description.camera)
        self.portable = portable
        self.textures = bake_textures(self.material.model, texture_dir)
        self.coverage = self._coverage()

    def _coverage(self) -> np.ndarray:
        """``(height, width)`` 1 where the geometry covers the pixel centre, else 0.

        The Python binding cannot set the renderer's clear colour, so a constant
        emission far above it marks the geometry; the background becomes 0 (as
        in Mitsuba)."""
        import MaterialX as mx

        from ..core.shading.materialx import standard_libraries

        doc = mx.createDocument()
        doc.importLibrary(standard_libraries())
        shader = doc.addNode("surface_unlit", "u", "surfaceshader")
        shader.setInputValue("emission_color", mx.Color3(10.0, 10.0, 10.0))
        material = doc.addMaterialNode("Coverage", shader)
        return (self._draw(material) > 5).all(-1).astype(np.float32)

    def _set_camera(self, mr, mx, camera):
        m = camera.to_world
        eye = m[:3, 3]
        forward = m[:3, :3] @ np.array([0.0, 0.0, -1.0])
        up = m[:3, :3] @ np.array([0.0, 1.0, 0.0])
        cam = self.base.renderer.getCamera()
        cam.setWorldMatrix(mx.Matrix44.IDENTITY)
        cam.setViewMatrix(mr.Camera.createViewMatrix(mx.Vector3(*map(float, eye)),
                                                     mx.Vector3(*map(float, eye + forward)),
                                                     mx.Vector3(*map(float, up))))
        near, far = max(camera.near, 1e-4), camera.far
        aspect = self.width / self.height
        if camera.projection == "orthographic":
            half_w = camera.width / 2
            cam.setProjectionMatrix(mr.Camera.createOrthographicMatrix(
                -half_w, half_w, -half_w / aspect, half_w / aspect, near, far))
        else:
            half_w = near * np.tan(np.radians(camera.fov_x_deg) / 2)
            cam.setProjectionMatrix(mr.Camera.createPerspectiveMatrix(
                -half_w, half_w, -half_w / aspect, half_w / aspect, near, far))

    def _draw(self, material) -> np.ndarray:
        # GL rows start at the bottom; callers get the top row first.
        return self.base.draw(material, self.width, self.height)[::-1].astype(np.float32)

    def render(self, code: float) -> np.ndarray:
        """``(height, width, 4)`` linear RGBA at USD time ``code`` (alpha: coverage); the
        library's network, or with ``portable`` the standard-library-only one."""
        from ..core.shading.materialx import material_document
        from ..core.shading.portable import portable_document

        time = self.material.staf_time(code)
        if self.portable:
            _doc, material, _ = portable_document(self.material.model, self.textures,
                                                  time=time)
        else:
            _doc, material = material_document(self.textures, time=time)
        rgb = self._draw(material) * self.coverage[..., None]
        return np.concatenate([rgb, self.coverage[..., None]], -1)

    def close(self) -> None:
        self.base.close()


def _constant_time(mesh) -> tuple[float, float]:
    """``(timeScale, timeOffset)`` of a scene mesh whose time primvars are constant over
    it; a StafError for one whose time varies over the mesh (not drawn here)."""
    from ..core.shading.materialx import TIME_PRIMVARS

    out = []
    for values, (name, default) in zip((mesh.time_scale, mesh.time_offset),
                                       TIME_PRIMVARS.items(), strict=True):
        if values is None:
            out.append(default)
        elif np.ptp(values) > 0:
            raise StafError(f"GLSL render: {mesh.path}'s {name} varies over the mesh; "
                            "the GLSL path draws constant time primvars only (render it "
                            "with storm or mitsuba)")
        else:
            out.append(float(values[0]))
    return tuple(out)


def _write_obj(path: Path, meshes) -> None:
    """Unrolled triangle meshes as one OBJ (v/vt/vn per corner, faces in order)."""
    lines, offset = [], 0
    for mesh in meshes:
        n = len(mesh.positions)
        normals = mesh.normals
        if normals is None:  # faceted: each corner takes its triangle's normal
            tri = mesh.positions.reshape(-1, 3, 3)
            face = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            face /= np.maximum(np.linalg.norm(face, axis=1, keepdims=True), 1e-30)
            normals = np.repeat(face, 3, axis=0)
        uvs = mesh.uvs if mesh.uvs is not None else np.zeros((n, 2), np.float32)
        lines += [f"v {x:.7g} {y:.7g} {z:.7g}" for x, y, z in mesh.positions]
        lines += [f"vt {u:.7g} {v:.7g}" for u, v in uvs]
        lines += [f"vn {x:.7g} {y:.7g} {z:.7g}" for x, y, z in normals]
        lines += [" ".join(["f"] + [f"{k}/{k}/{k}" for k in range(offset + i + 1,
                                                                   offset + i + 4)])
                  for i in range(0, n, 3)]
        offset += n
    path.write_text("\n".join(lines) + "\n")
