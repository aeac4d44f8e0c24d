"""Colour through OpenColorIO: the config, and display-referred images of renders.

Renders are linear Rec.709 (``lin_rec709``, the colour space published
colour textures carry); :func:`display_image` takes them through the config's
display/view transform (by default its default display and view: for the
built-in CG config, ACES 2.0 SDR on an sRGB display).
"""

from __future__ import annotations

import os

import numpy as np

from .errors import InputError

RENDER_SPACE = "lin_rec709"
#: Colour spaces of the published textures: Kd's A and D are colour (linear Rec.709),
#: everything else is raw data.
COLOR_SPACES = {"colour": RENDER_SPACE, "data": "raw"}
#: Luminance of linear Rec.709 RGB (ITU-R BT.709's Y weights).
REC709_LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


def luminance(rgb: np.ndarray) -> np.ndarray:
    """``(...)`` luminance of ``(..., 3)`` linear Rec.709 values (any scale)."""
    return np.asarray(rgb, np.float64)[..., :3] @ REC709_LUMINANCE


def ocio_config():
    """``$OCIO`` when set (the studio's config), else OCIO's built-in CG config."""
    import PyOpenColorIO as ocio

    if os.environ.get("OCIO"):
        return ocio.Config.CreateFromEnv()
    return ocio.Config.CreateFromBuiltinConfig("cg-config-latest")


def display_view(config=None, display: str | None = None, view: str | None = None):
    """The ``(display, view)`` pair to use, checked against the config."""
    config = config or ocio_config()
    display = display or config.getDefaultDisplay()
    if display not in config.getDisplays():
        raise InputError(f"OCIO config has no display {display!r} "
                         f"(has {', '.join(config.getDisplays())})")
    view = view or config.getDefaultView(display)
    if view not in config.getViews(display):
        raise InputError(f"OCIO display {display!r} has no view {view!r} "
                         f"(has {', '.join(config.getViews(display))})")
    return display, view


def display_image(rgb: np.ndarray, *, config=None, display: str | None = None,
                  view: str | None = None, source: str = RENDER_SPACE) -> np.ndarray:
    """8-bit display-referred RGB of a scene-linear image.

    Parameters
    ----------
    rgb : (H, W, 3) array
        Scene-linear values in ``source`` (HDR allowed; NaN is an error).

    Returns
    -------
    (H, W, 3) uint8
        The display/view transform's output, quantized; values the transform
        puts outside [0, 1] (e.g. with the ``Raw`` view) saturate, as on a display.
    """
    import PyOpenColorIO as ocio

    rgb = np.asarray(rgb, np.float32)
    if rgb.ndim != 3 or rgb.shape[-1] != 3:
        raise InputError(f"display_image needs an (H, W, 3) image, got shape {rgb.shape}")
    if not np.isfinite(rgb).all():
        bad = np.argwhere(~np.isfinite(rgb).all(-1))[0]
        raise InputError(f"pixel (row {bad[0]}, column {bad[1]}) is NaN or Inf")
    config = config or ocio_config()
    display, view = display_view(config, display, view)
    transform = ocio.DisplayViewTransform(src=source, display=display, view=view)
    cpu = config.getProcessor(transform).getDefaultCPUProcessor()
    out = np.ascontiguousarray(rgb.copy())
    cpu.applyRGB(out)
    return np.round(np.clip(out, 0.0, 1.0) * 255.0).astype(np.uint8)


def read_image(path, *, linearize: bool = True) -> np.ndarray:
    """Any image OpenImageIO reads, as ``(H, W, C)`` float64, row 0 the top.

    ``linearize``: convert colour to linear Rec.709 through OpenColorIO, from
    the file's ``oiio:ColorSpace`` when it names a space of the config, else
    sRGB for integer formats (PNG, JPEG, 8/16-bit TIFF) and linear for float
    ones (EXR, HDR). Without it the values are taken as data (masks, maps):
    integers scaled to [0, 1].

    Raises
    ------
    InputError
        When the file is missing or unreadable.
    """
    from .interrupts import native

    oiio = native("OpenImageIO")

    from .exr import image_input

    with image_input(path) as inp:
        spec = inp.spec()
        pixels = inp.read_image(0, 0, 0, spec.nchannels, "float")
    if pixels is None:
        raise InputError(f"{path}: cannot read the image pixels")
    image = np.asarray(pixels, np.float32).reshape(spec.height, spec.width, spec.nchannels)
    if linearize and spec.nchannels >= 3:
        config = ocio_config()
        named = spec.get_string_attribute("oiio:ColorSpace", "")
        integer = spec.format.basetype not in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE)
        source = named if named and config.getColorSpace(named) is not None else (
            "srgb_tx" if integer else RENDER_SPACE)
        rgb = np.ascontiguousarray(image[..., :3])
        config.getProcessor(source, RENDER_SPACE).getDefaultCPUProcessor().applyRGB(rgb)
        image = np.concatenate([rgb, image[..., 3:]], -1)
    return image.astype(np.float64)
