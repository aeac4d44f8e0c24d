"""``staf render``, ``staf view``, ``staf scatter`` and ``staf eval``: their arguments,
and the call of :mod:`pipeline.render.commands` each makes."""

from __future__ import annotations

from pathlib import Path

from ..core import sizes as S
from ..render import commands
from .common import common, int_in, json_option, real_in, show, size


def cmd_render(args) -> int:
    return show(args, commands.render_command(
        args.path, args.out, frames=args.frames, time=args.time, renderer=args.renderer,
        spp=args.spp, resolution=args.res, camera=args.camera, display=args.display,
        view=args.view, portable=args.portable, compare=args.compare, size=args.size,
        incidence_deg=args.incidence, overwrite=args.overwrite))


def cmd_view(args) -> int:
    return show(args, commands.view_command(args.asset, port=args.port, host=args.host,
                                            compare=args.compare, export=args.export))


def cmd_scatter(args) -> int:
    return show(args, commands.scatter_command(
        args.asset, args.out, count=args.count, rate_range=args.rate_range,
        offset_range=args.offset_range, seed=args.seed, frames=args.frames,
        prototype=args.on, overwrite=args.overwrite))


def cmd_eval(args) -> int:
    return show(args, commands.eval_command(args.model_dir, args.out, time=args.time,
                                            time_scale=args.time_scale,
                                            time_offset=args.time_offset,
                                            overwrite=args.overwrite))


def add_eval(sub) -> None:
    """``staf eval``."""
    p = common(sub.add_parser("eval", help="evaluate a STAF model (folder or published asset) "
                                           "at a global time"))
    p.add_argument("model_dir", type=Path, help="model folder, or a published asset's layer "
                                                 "or version folder")
    p.add_argument("--time", type=real_in(-S.MAX_TIME, S.MAX_TIME), required=True,
                   help="normalized global time (0 = start, 1 = end; outside extrapolates)")
    p.add_argument("--time-scale", type=real_in(-S.MAX_TIME, S.MAX_TIME), default=1.0,
                   help="as a prim's primvars:staf_timeScale (default 1): evaluates at "
                        "time-scale x time + time-offset")
    p.add_argument("--time-offset", type=real_in(-S.MAX_TIME, S.MAX_TIME), default=0.0,
                   help="as a prim's primvars:staf_timeOffset (default 0)")
    p.add_argument("--out", type=Path, required=True, help="EXR file to write")
    p.set_defaults(func=cmd_eval)


def add_render(sub) -> None:
    """``staf render``."""
    p = common(sub.add_parser(
        "render", help="render a USD shot, or a published asset in the lookdev scene",
        description="Render a USD shot (a stage with a camera) or a published asset "
                    "(entry layer or version folder: rendered in the built-in lookdev scene) "
                    "to EXR and display-referred PNG frames; for frame ranges also a contact "
                    "sheet and an animated GIF. An unpublished model folder renders the "
                    "MaterialX validation images (--renderer glsl)."))
    p.add_argument("path", type=Path, help="USD shot, published asset or model folder")
    when = p.add_mutually_exclusive_group()
    when.add_argument("--time", type=real_in(-S.MAX_TIME, S.MAX_TIME),
                      help="one time code (an asset: global time)")
    when.add_argument("--frames", metavar="A:B:STEP",
                      help="time codes A to B (included) in steps of STEP (default: a "
                           "shot's own frame range, one frame per time code; an asset: "
                           "0, 0.5, 1)")
    p.add_argument("--out", type=Path, required=True, help="folder for the frames")
    p.add_argument("--spp", type=int_in(1, S.MAX_SPP), default=64,
                   help="Mitsuba and Cycles samples per pixel (default 64)")
    p.add_argument("--res", metavar="WxH", type=size,
                   help="image size (default: render settings, else 512 wide)")
    p.add_argument("--renderer", choices=("mitsuba", "glsl", "storm", "cycles", "cycles-osl"),
                   help="default mitsuba (a model folder: glsl); cycles: Blender's USD "
                        "import (the UsdPreviewSurface fallback), cycles-osl: the portable "
                        "network through Cycles' OSL")
    p.add_argument("--portable", action="store_true",
                   help="storm, glsl: render as a renderer without this project's files "
                        "(the standard-library network; Storm with none of the project's "
                        "files on its paths)")
    p.add_argument("--camera", help="camera prim path (default: render settings, else first)")
    p.add_argument("--display", help="OCIO display for the PNGs (default: the config's)")
    p.add_argument("--view", help="OCIO view for the PNGs (default: the display's)")
    p.add_argument("--compare", action="store_true",
                   help="an asset: Mitsuba against Storm (library and portable networks) "
                        "and MaterialX GLSL on the lookdev sphere, with what the portable "
                        "lobe explains per pixel")
    p.add_argument("--size", type=int_in(1, S.MAX_SIDE), default=256,
                   help="model folder: lit image size (default 256)")
    p.add_argument("--incidence", type=real_in(0.0, 90.0), default=30.0,
                   help="model folder: light incidence, degrees (default 30)")
    p.set_defaults(func=cmd_render)


def add_view(sub) -> None:
    """``staf view``."""
    p = sub.add_parser(
        "view", help="lookdev in the browser: serve a page that scrubs a published asset's time",
        description="Serve a page on localhost that draws a published asset with the ESSL "
                    "MaterialX generates from its own network (WebGL2): time slider and "
                    "play, light, environment, exposure, per-parameter views, another "
                    "version side by side, the shot primvars' time scale and offset.")
    p.add_argument("asset", type=Path, help="a version's entry layer or folder")
    p.add_argument("--port", type=int_in(0, 65535), default=8022,
                   help="port (default 8022; 0: any free)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default "
                                                       "127.0.0.1: this machine only)")
    p.add_argument("--compare", type=Path, help="another version, drawn side by side")
    p.add_argument("--export", type=Path, metavar="DIR",
                   help="write the page as static files into DIR (a new folder) instead")
    json_option(p)
    p.set_defaults(func=cmd_view)


def add_scatter(sub) -> None:
    """``staf scatter``."""
    p = sub.add_parser("scatter", help="write a shot of many props from one asset, each "
                                       "weathering at its own rate and offset")
    json_option(p)
    p.add_argument("asset", type=Path,
                   help="a version's entry layer or folder, or the latest pointer NAME.usda")
    p.add_argument("--out", type=Path, required=True, help="the shot (.usda) to write")
    p.add_argument("--count", type=int_in(1, S.MAX_INSTANCES), required=True,
                   help="number of props (instances)")
    p.add_argument("--rate-range", default="1:1", metavar="A:B",
                   help="each prop's time scale, uniform in [A, B] (default 1:1)")
    p.add_argument("--offset-range", default="0:0", metavar="A:B",
                   help="each prop's time offset, uniform in [A, B] (default 0:0; a "
                        "negative A as --offset-range=-0.3:0.3)")
    p.add_argument("--seed", type=int_in(0, S.MAX_SEED), default=0)
    p.add_argument("--frames", type=int_in(1, S.MAX_FRAMES), default=24,
                   help="time codes 1..N; the global time runs from 0 to 1 over them")
    p.add_argument("--on", metavar="LAYER[:/PRIM]",
                   help="instance this prop (the layer's default prim or PRIM; its meshes "
                        "need st) instead of a card of the sample's aspect")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=cmd_scatter)
