"""Headless GLSL renders with MaterialX's own GlslRenderer (Xvfb + Mesa llvmpipe).

:func:`virtual_display` starts an Xvfb server for the process; :class:`GlslRender`
renders a material in texture space (the UV square fills the image) and
returns what the shader computed at every texel centre of a texture of a
given size, top row first like an EXR.

Known limit (measured, open in issue 5): MaterialX 1.39.5's GL texture handler
sets ``GL_TEXTURE_MAX_ANISOTROPY`` 16 on every texture, and Mesa llvmpipe's
anisotropic (filter-table) sampling then blurs every lookup with a fixed
texel-space kernel of about [0.11, 0.80, 0.11] per axis - a single bright
texel reads 0.643 at its centre and 0.089 at its four neighbours - whatever
the oversampling, the filter type or ``LP_PERF=no_mipmap``. Linear ramps are
unaffected and read back exactly at interior texels
(``tests/render/test_glsl.py``); textured maps are not yet within 1e-3 of
``staf eval``. Reading the middle of ``oversample`` pixels per texel keeps
the sample position itself exact.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from ..core.errors import StafError


@contextlib.contextmanager
def virtual_display():
    """An Xvfb display for this process (``DISPLAY`` set inside the block).

    Raises
    ------
    StafError
        When Xvfb is not installed or does not start.
    """
    if shutil.which("Xvfb") is None:
        raise StafError("Xvfb is not installed (Debian: xvfb; set-up installs it as root)")
    old = os.environ.get("DISPLAY")
    for number in range(90, 190):
        if os.path.exists(f"/tmp/.X11-unix/X{number}") or os.path.exists(f"/tmp/.X{number}-lock"):
            continue
        proc = subprocess.Popen(["Xvfb", f":{number}", "-screen", "0", "1024x768x24",
                                 "-nolisten", "tcp"], stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        for _ in range(200):
            if os.path.exists(f"/tmp/.X11-unix/X{number}") or proc.poll() is not None:
                break
            time.sleep(0.02)
        if proc.poll() is None:
            break
    else:
        raise StafError("could not start Xvfb on any display :90-:189")
    os.environ["DISPLAY"] = f":{number}"
    try:
        yield f":{number}"
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        if old is None:
            os.environ.pop("DISPLAY", None)
        else:
            os.environ["DISPLAY"] = old


def _oiio_loader():
    """A MaterialX image loader reading EXR (any OpenImageIO format) as float."""
    import MaterialX as mx
    import MaterialX.PyMaterialXRender as mr
    import OpenImageIO as oiio

    class OiioImageLoader(mr.ImageLoader):
        def supportedExtensions(self):
            return {"exr", "tif", "tiff", "hdr", "png"}

        def loadImage(self, path):
            inp = oiio.ImageInput.open(path.asString())
            if inp is None:
                return None
            spec = inp.spec()
            data = np.asarray(inp.read_image("float"), np.float32).reshape(
                spec.height, spec.width, spec.nchannels)
            inp.close()
            image = mr.Image.create(spec.width, spec.height, 4, mr.BaseType.FLOAT)
            image.createResourceBuffer()
            padded = np.zeros((spec.height, spec.width, 4), np.float32)
            padded[..., :min(4, spec.nchannels)] = data[..., :4]
            if spec.nchannels == 1:  # a single channel reads as grey, like GL's swizzle
                padded[..., 1] = padded[..., 2] = padded[..., 0]
            padded[..., 3] = 1.0 if spec.nchannels < 4 else padded[..., 3]
            for y in range(spec.height):
                for x in range(spec.width):
                    image.setTexelColor(x, y, mx.Color4(*map(float, padded[y, x])))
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

    def unlit(self, material) -> np.ndarray:
        """``(rows, cols, 3)`` emission of an unlit material at every texel centre.

        Row 0 is the top row (v near 1), column 0 the left (u near 0).
        """
        mx = self._mx
        shader = self.generator.generate(material.getName(), material, self.context)
        try:
            self.renderer.createProgram(shader)
            self.renderer.validateInputs()
            mu, mv = 1.0 / self.cols, 1.0 / self.rows
            self.renderer.renderTextureSpace(mx.Vector2(-mu, -mv), mx.Vector2(1 + mu, 1 + mv))
        except Exception as exc:
            log = getattr(exc, "errorLog", lambda: [])()
            raise StafError(f"GLSL render failed: {exc} {' '.join(log)[:500]}") from None
        image = self.renderer.captureImage(None)
        k = self.k
        out = np.empty((self.rows, self.cols, 3), np.float32)
        # Image x runs along u, y along v from the bottom (v = 0) up.
        for r in range(self.rows):
            for c in range(self.cols):
                x = (c + 1) * k + k // 2
                y = (self.rows - r) * k + k // 2
                color = image.getTexelColor(x, y)
                out[r, c] = (color[0], color[1], color[2])
        return out
