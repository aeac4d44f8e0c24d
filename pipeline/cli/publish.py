"""``staf publish``, ``staf trim``, ``staf verify`` and ``staf package``: their arguments,
and the call of :mod:`pipeline.publish.commands` each makes.

That module is imported when a command runs, not here: importing the publishing
stage registers its USD schema (OpenUSD's modules, a tenth of a second), which
``staf --help`` must not wait for.
"""

from __future__ import annotations

from pathlib import Path

from ..core import sizes as S
from .common import int_in, json_option, real_in, show, times


def cmd_publish(args) -> int:
    from ..publish.commands import publish_command

    return show(args, publish_command(
        args.model_dir, args.name, args.root, for_scene=args.for_scene,
        resolution=args.resolution, usdz=args.usdz,
        preview_keyframes=args.preview_keyframes, preview_size=args.preview_size,
        display_budget=args.display_budget, lossy=not args.lossless))


def cmd_trim(args) -> int:
    from ..publish.commands import trim_command

    return show(args, trim_command(args.asset, args.scene, resolution=args.resolution))


def cmd_verify(args) -> int:
    from ..publish.commands import verify_command

    return show(args, verify_command(args.asset, repair=args.repair))


def cmd_package(args) -> int:
    from ..publish.commands import package_command

    return show(args, package_command(args.asset, args.out))


def add_publish(sub) -> None:
    """``staf publish``."""
    p = sub.add_parser("publish", help="publish a model folder as the next version of a USD "
                                       "asset")
    json_option(p)
    p.add_argument("model_dir", type=Path)
    p.add_argument("--name", required=True, help="asset name (letters, digits, _)")
    p.add_argument("--root", type=Path, required=True, help="asset root folder")
    p.add_argument("--for-scene", type=Path,
                   help="publish only what this shot (USD) drives the material through, into "
                        "ROOT/NAME/shots/SHOT (latest stays the full asset)")
    p.add_argument("--resolution", type=int_in(1, S.MAX_SIDE),
                   help="largest texture size the shot needs (coarser maps fitted; default "
                        "with a scene: what its cameras need, in texels per pixel)")
    p.add_argument("--usdz", action="store_true",
                   help="then package the new version as one .usdz (as staf package does)")
    p.add_argument("--preview-keyframes", metavar="T,T,...", type=times,
                   default="0,0.25,0.5,0.75,1",
                   help="global times of the UsdPreviewSurface fallback's baked maps (default "
                        "0,0.25,0.5,0.75,1; the preview time 0.5 is always among them)")
    p.add_argument("--preview-size", type=int_in(1, S.MAX_SIDE), default=256,
                   help="largest side of the fallback's maps, in texels (default 256)")
    p.add_argument("--display-budget", metavar="STEPS", type=real_in(0, 255, open_low=True),
                   default=0.5,
                   help="largest error the textures' encodings may cause in the image: 8-bit "
                        "display steps at the 99.9th percentile over texels, times, lights and "
                        "views (default 0.5)")
    p.add_argument("--lossless", action="store_true",
                   help="lossless textures only (half or rounded float, zip), chosen by the "
                        "error in the parameters alone")
    p.set_defaults(func=cmd_publish)


def add_trim(sub) -> None:
    """``staf trim``."""
    p = sub.add_parser("trim", help="trim a published version for a shot into "
                                    "ROOT/NAME/shots/SHOT (latest stays the full asset)")
    json_option(p)
    p.add_argument("asset", type=Path,
                   help="a version's entry layer or folder, or the asset (its folder ROOT/NAME or "
                        "latest pointer ROOT/NAME/NAME.usda: the latest version)")
    p.add_argument("--scene", type=Path, required=True,
                   help="the shot (USD) whose frames decide what is kept")
    p.add_argument("--resolution", type=int_in(1, S.MAX_SIDE),
                   help="largest texture size the shot needs (coarser maps fitted; default "
                        "with a scene: what its cameras need, in texels per pixel)")
    p.set_defaults(func=cmd_trim)


def add_verify(sub) -> None:
    """``staf verify``."""
    p = sub.add_parser("verify", help="re-check a published version against its manifest")
    json_option(p)
    p.add_argument("--repair", action="store_true",
                   help="an asset or shot stream whose latest pointer lags its highest "
                        "version (a publish killed between the two): point it there")
    p.add_argument("asset", type=Path,
                   help="a version folder or its entry layer; an asset or shot stream "
                        "folder or its latest pointer (its latest version, and the pointer "
                        "checked to be on the highest); a .usdz package")
    p.set_defaults(func=cmd_verify)


def add_package(sub) -> None:
    """``staf package``."""
    p = sub.add_parser("package", help="write a published version as one .usdz file, beside "
                                       "the versions (ROOT/NAME/packages/NAME_vNNN.usdz)")
    json_option(p)
    p.add_argument("asset", type=Path,
                   help="a version folder or its entry layer, or the asset folder or latest "
                        "pointer NAME.usda (its latest version)")
    p.add_argument("--out", type=Path, help="the package file (.usdz; never replaced)")
    p.set_defaults(func=cmd_package)
